"""Injected faults (`swarm run --fault ACTION:PROCESS@T`): parsed at the boundary into a `Fault`, sent by the
launcher when the swarm reaches T simulated seconds."""

from __future__ import annotations

import math
import signal
from dataclasses import dataclass

from agents.kinds import REFERENCE, TOPOLOGY, ProcessId

FAULT_SIGNALS = {"kill": signal.SIGKILL, "stop": signal.SIGSTOP, "term": signal.SIGTERM, "cont": signal.SIGCONT}


@dataclass(frozen=True)
class Fault:
    """`--fault ACTION:PROCESS@T`: send ACTION's signal to PROCESS when the swarm reaches T simulated seconds."""

    action: str  # kill | stop (a freeze) | term | cont (the end of a freeze)
    process: ProcessId  # robot N, the reference or the topology manager
    at_s: float

    @property
    def signal(self) -> signal.Signals:
        return FAULT_SIGNALS[self.action]


def parse_fault(text: str, robot_ids, duration_s: float) -> Fault:
    """ACTION:PROCESS@T -> Fault; raises ValueError with a one-line message naming the part that is wrong."""
    form = f"--fault: {text!r} is not ACTION:PROCESS@T (e.g. kill:robot-3@20)"
    action, sep, rest = text.partition(":")
    process, sep2, at = rest.partition("@")
    if not (sep and sep2):
        raise ValueError(form)
    if action not in FAULT_SIGNALS:
        raise ValueError(f"--fault: {text!r}: action {action!r} is not one of {', '.join(FAULT_SIGNALS)}")
    ids = list(robot_ids)
    shown = ", ".join(map(str, ids[:10])) + (", ..." if len(ids) > 10 else "")
    try:
        name = ProcessId.parse(process) if "-" in process or process in ("reference", "topology") else None
    except ValueError:
        name = None
    if name is not None and not (name in (REFERENCE, TOPOLOGY) or (name.is_robot and name.robot_id in ids)):
        name = None
    if name is None:
        raise ValueError(f"--fault: {text!r}: process {process!r} is not robot-N (N one of {shown}), reference or "
                         f"topology")
    try:
        at_s = float(at)
    except ValueError:
        at_s = math.nan
    if not (math.isfinite(at_s) and 0.0 <= at_s < duration_s):
        raise ValueError(f"--fault: {text!r}: time {at!r} is not a number of simulated seconds in [0, "
                         f"{duration_s:g})")
    return Fault(action, name, at_s)
