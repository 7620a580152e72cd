"""The skeleton every swarm process runs, written once: open a session, join, fetch the scenario, ask the launcher
where to resume, prepare, declare its presence, wait for the start, run, report, wait for the done signal.

A process is a `Role` (robot, reference, topology manager, viewer) that fills in prepare, run and report; the
waits between them are bounded here, by the named defaults of `agents.defaults`. A supervised process (robot,
reference, topology manager) is written to be restarted: it always asks the launcher where the run stands
(`Resume`), so a restart is the ordinary path, not a special one.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import sys
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from agents.defaults import (
    CONNECT_TIMEOUT_S,
    DONE_TIMEOUT_S,
    GIVE_UP_FACTOR,
    JOIN_TIMEOUT_S,
    LAUNCHER_GRACE_S,
    START_TIMEOUT_S,
    STEP_TIMEOUT_S,
)
from agents.runtime.errors import NoAnswer, Refused, RunAborted
from agents.runtime.presence import Presence, Start
from agents.runtime.receipt import Drops
from agents.runtime.waits import ask
from swarm.scenarios import Scenario, ScenarioError, parse_scenario_text
from swarm.wire import messages as msg
from swarm.wire.identity import TOPOLOGY, ProcessId
from swarm.wire.keys import Keys
from swarm.wire.spec import MessageError

__all__ = ["Context", "Presence", "Role", "RunAborted", "Start", "install_signal_handlers", "run_process", "run_role"]


def install_signal_handlers() -> None:
    """SIGTERM behaves like Ctrl-C, so `with zenoh.open(...)` blocks unwind and sessions close (no exit hang).
    SIGINT is installed too: a process started from a shell's background job inherits SIGINT ignored (POSIX), and
    Python keeps an inherited ignore, so Ctrl-C to the run's process group would not stop it.

    Once stopping, a SIGTERM is ignored while the process cleans up: Ctrl-C reaches the run's whole group and
    the launcher then SIGTERMs its children too, and a second KeyboardInterrupt raised inside the cleanup would
    cut it short (a ROS 2 robot's last zero Twist was lost so on a loaded machine). A second Ctrl-C still
    interrupts the cleanup: a person pressing it again means it. The launcher's SIGKILL after TERMINATE_GRACE_S
    ends a cleanup that hangs in a process it started."""

    def _raise(signum, frame):
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _raise)
    signal.signal(signal.SIGINT, _raise)


def peak_rss_mb() -> float:
    """Peak resident memory of this process image (VmHWM). Not getrusage's ru_maxrss: Linux carries that over
    from the parent across fork and exec, so a child of a big launcher would report the launcher's size."""
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def local_address(endpoint: str) -> str:
    """The address this host reaches `endpoint` (tcp/HOST:PORT, tls/...) from, or "" (no packet is sent: a UDP
    socket is only pointed at it)."""
    host, _, port = endpoint.split(",")[0].split("/", 1)[-1].rpartition(":")
    host = host.strip("[]")
    try:
        with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect((host, int(port)))
            return s.getsockname()[0]
    except (OSError, ValueError):
        return ""


def scenario_of(payload: bytes) -> Scenario:
    """The topology manager's answer on the scenario key, the resolved scenario as TOML text; MessageError if it
    is not the UTF-8 text of a valid scenario (a foreign reply)."""
    try:
        return parse_scenario_text(payload.decode("utf-8"), source="the scenario's reply")
    except (UnicodeDecodeError, ScenarioError) as exc:
        raise MessageError(f"not a scenario: {exc}") from None


def fetch_scenario(session: zenoh.Session, keys: Keys, presence: Presence, drops: Drops, timeout_s: float) -> Scenario:
    """The resolved scenario, as served by the topology manager."""
    presence.wait_for(lambda alive: keys.token(TOPOLOGY) in alive, timeout_s, "the topology manager")
    try:
        return ask(session, keys.scenario, scenario_of, timeout_s=timeout_s, drops=drops)
    except NoAnswer as exc:
        raise RunAborted(f"the topology manager did not answer on {keys.scenario} within {timeout_s:g} s"
                         f"{exc.note()}") from None


def ask_resume(session: zenoh.Session, keys: Keys, presence: Presence, process: ProcessId, drops: Drops,
               timeout_s: float, endpoint: str = "") -> msg.Resume:
    """Where this process starts: asked of the launcher, which answers every process of its run (a fresh start
    before the run begins, the step and state to resume from after)."""
    presence.wait_for(lambda alive: presence.launcher_present(), timeout_s, "the launcher")
    key = keys.resume(process)
    # the launcher tells its own children from others, and names this host's address if it cannot be reached
    me = msg.Asker(socket.gethostname(), os.getpid(), local_address(endpoint)).encode()
    try:
        return ask(session, key, msg.Resume.decode, timeout_s=timeout_s, drops=drops, payload=me, refuses=True)
    except Refused as exc:
        raise RunAborted(f"the launcher refused it on {key}: {exc.text}") from None
    except NoAnswer as exc:
        raise RunAborted(f"the launcher did not answer on {key} within {timeout_s:g} s{exc.note()}") from None


@dataclass
class Context:
    """What the skeleton hands to a role: the session, the run's keys and presence, the scenario, where to
    resume, and the count of what the process dropped (malformed or foreign messages and replies)."""

    session: zenoh.Session
    keys: Keys
    presence: Presence
    scn: Scenario
    resume: msg.Resume
    step_timeout_s: float
    drops: Drops

    @property
    def give_up_s(self) -> float:
        """How long this process waits for another (a neighbour, the reference, a plan) before it gives up by
        itself: longer than the launcher waits before it ends the run naming what is missing."""
        return GIVE_UP_FACTOR * self.step_timeout_s


class Role:
    """One kind of swarm process. `serves` roles (topology manager, reference) answer the others' queries until
    the done signal; the others wait for it at most DONE_TIMEOUT_S after their report. A role that sends no
    report of its own (`reports` False) tells the launcher what it dropped once the run is over."""

    serves: bool = False
    reports: bool = False

    def prepare(self) -> None:
        """Everything needed before the presence token: declarations, plan, subscriptions."""

    def run(self, start: Start) -> None:
        """The run itself."""

    def report(self) -> None:
        """What it tells the launcher at the end."""

    def close(self) -> None:
        """Last words, however the process ends (the viewer finishes its recording)."""


def run_role(make_role: Callable[[Context], Role], *, process: ProcessId, endpoint: str, namespace: str,
             scenario_text: str | None = None, step_timeout_s: float = STEP_TIMEOUT_S,
             zenoh_config: str | None = None, launcher_grace_s: float = LAUNCHER_GRACE_S) -> None:
    """The skeleton of `process` (a supervised one, robot, reference or topology manager, asks where to resume;
    the viewer does not). The topology manager passes the scenario it serves; every other process fetches it. A
    move to another router (several in `endpoint`) is told to the launcher (swarm.wire.outages)."""
    from agents.runtime.moves import watch_moves
    from swarm.wire.transport import open_client

    keys = Keys(namespace)
    drops = Drops()
    connect_ms = int(CONNECT_TIMEOUT_S * 1000)
    with open_client(endpoint, connect_timeout_ms=connect_ms, config_file=zenoh_config) as session:
        _moves = watch_moves(session, process,  # declared for the session's life
                             lambda m: session.put(keys.moved(process), m.encode()))
        presence = Presence(session, keys, router_timeout_s=step_timeout_s, launcher_grace_s=launcher_grace_s)
        scn = (parse_scenario_text(scenario_text) if scenario_text is not None
               else fetch_scenario(session, keys, presence, drops, JOIN_TIMEOUT_S))
        resume = (ask_resume(session, keys, presence, process, drops, JOIN_TIMEOUT_S, endpoint)
                  if process.supervised else msg.Resume(started=False))
        proc = make_role(Context(session, keys, presence, scn, resume, step_timeout_s, drops))
        try:
            proc.prepare()
            token = session.liveliness().declare_token(keys.token(process))
            try:
                start = presence.start(START_TIMEOUT_S)
                proc.run(start)
                proc.report()
                presence.wait_done(None if proc.serves else DONE_TIMEOUT_S)
                if not proc.reports:
                    session.put(keys.dropped(process), msg.Dropped(process, drops.count).encode(),
                                congestion_control=zenoh.CongestionControl.BLOCK)
            finally:
                token.undeclare()
        finally:
            proc.close()


def run_process(name: str, fn, **kwargs) -> int:
    """Run a swarm process's main function: exit code 0, 130 on Ctrl-C/SIGTERM, 2 for a configuration file it
    cannot use, or 1 with one line `error: <name>: <why>` when the run was aborted, the router could not be
    joined, zenoh failed or the scenario was refused."""
    from swarm.wire.transport import ConfigError, JoinError

    try:
        fn(**kwargs)
    except KeyboardInterrupt:
        return 130
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr, flush=True)
        return 2
    except (RunAborted, ScenarioError, JoinError) as exc:
        print(f"error: {name}: {exc}", file=sys.stderr, flush=True)
        return 1
    except zenoh.ZError as exc:
        print(f"error: {name}: {zenoh_error_line(exc)}", file=sys.stderr, flush=True)
        return 1
    return 0


RUST_LOCATION = re.compile(r"\s+at\s+\S+\.rs(?::\d+)*\.?")


def zenoh_error_line(exc: Exception) -> str:
    """zenoh's error text on one line, without the Rust source locations it appends (`... at /root/.cargo/...rs:12.`,
    or a relative `at src/net/runtime/orchestrator.rs:201:17`)."""
    lines = [ln.strip() for ln in str(exc).strip().splitlines() if ln.strip()]
    text = RUST_LOCATION.sub("", lines[0] if lines else type(exc).__name__).strip()
    return f"zenoh: {text}"
