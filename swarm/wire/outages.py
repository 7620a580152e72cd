"""The messages of what a run survived without a restart: a process that moved from one router of a mesh to
another (`RouterMove`), and a process that held while no launcher led the run (`Hold`). Declared like every other
message (swarm.wire.messages), kept apart from the per-step messages; both go on `swarm/<ns>/moved/<process>`."""

from __future__ import annotations

from swarm.wire.fields import Float, Str
from swarm.wire.identity import ProcessId
from swarm.wire.messages import COUNT, STEP, Process
from swarm.wire.spec import Message, message, wire


@message("router_move")
class RouterMove(Message):
    """A process lost its router link and joined another router (metrics.json's `router_moves`)."""

    process: ProcessId = wire("p", Process(), "the process")
    from_endpoint: str = wire("from", Str(), "the router it had (as its link named it)")
    to_endpoint: str = wire("to", Str(), "the router it has now")
    at_wall_s: float = wire("at", Float(), "when it lost the first [s since the epoch]")
    away_s: float = wire("away", Float(lo=0.0), "how long it had no router [s]")


@message("hold")
class Hold(Message):
    """A process held (no new step) while no launcher led the run, from `from_wall_s` to `to_wall_s` (seconds
    since the epoch), at step `at_step`; `steps` the steps its wall clock went on meanwhile (realtime; 0 in
    lockstep, where the run's time does not go on while it holds)."""

    process: ProcessId = wire("p", Process(), "the process")
    from_wall_s: float = wire("from", Float(), "held from [s since the epoch]")
    to_wall_s: float = wire("to", Float(), "to [s since the epoch]")
    at_step: int = wire("k", STEP, "at this step")
    steps: int = wire("n", COUNT, "the steps its wall clock went on meanwhile")
