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
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from agents.defaults import (
    CONNECT_TIMEOUT_S,
    DONE_TIMEOUT_S,
    GIVE_UP_FACTOR,
    JOIN_TIMEOUT_S,
    LAUNCHER_GRACE_S,
    MOVE_GRACE_S,
    START_TIMEOUT_S,
    STEP_TIMEOUT_S,
)
from agents.runtime.waits import replies_until
from swarm.scenario import Scenario, ScenarioError, parse_scenario_text
from swarm.wire import messages as msg
from swarm.wire.keys import ROLES, Keys


class RunAborted(RuntimeError):
    """The run ended under this process: the launcher went away, or a deadline passed (message says which)."""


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


@dataclass(frozen=True)
class Start:
    wall_s: float  # when step 0 starts (realtime), wall-clock seconds since the epoch
    mode: str  # "lockstep" or "realtime": the launcher's to choose


class Presence:
    """Liveliness tokens under `alive/` seen by this session (history included): the start and done signals, and
    whether a launcher leads the run.

    A token can vanish without its process dying: when this session's router restarts or goes (a move to another
    router of a mesh), every token goes and comes back once the session has reconnected. So the launcher counts
    as absent (`leaderless`: the others hold) only once its token has been gone MOVE_GRACE_S while this session
    has a router, and as gone for good (`launcher_gone`: the others end) once it has been absent `launcher_grace_s`
    (a launcher resumed meanwhile, `swarm run --resume`, ends the hold), or the routers have all been unreachable
    for `router_timeout_s`."""

    def __init__(self, session: zenoh.Session, keys: Keys, *, router_timeout_s: float = STEP_TIMEOUT_S,
                 launcher_grace_s: float = LAUNCHER_GRACE_S):
        self.session, self.keys = session, keys
        self.router_timeout_s, self.launcher_grace_s = router_timeout_s, launcher_grace_s
        self.alive: set[str] = set()
        self.gone: set[str] = set()
        self.cond = threading.Condition()
        self.launchers: set[str] = set()  # the launcher tokens alive (one, but during a resume's hand-over)
        self.launcher_seen = False  # a launcher token was seen (before that, nobody has led the run yet)
        self._router_lost_at: float | None = None
        self._launcher_absent_at: float | None = None
        self._sub = session.liveliness().declare_subscriber(keys.alive_all, self._on, history=True)

    def _on(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self.cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(key)
                self.gone.discard(key)
                if self.keys.parse_launcher(key) is not None:
                    self.launcher_seen = True
                    self.launchers.add(key)
            else:
                self.alive.discard(key)
                self.gone.add(key)
                self.launchers.discard(key)
            self.cond.notify_all()

    def wait_for(self, predicate, timeout_s: float | None, what: str, *, check_launcher: bool = False):
        """Wait until predicate(alive set) is truthy; return its value. Raises RunAborted after timeout_s (None:
        no deadline), or, with check_launcher, as soon as the launcher is gone."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            with self.cond:
                value = predicate(self.alive)
                if value:
                    return value
                self.cond.wait(0.25)
            if check_launcher and self.launcher_gone():
                raise RunAborted(f"the launcher went away while waiting for {what}")
            if deadline is not None and time.monotonic() > deadline:
                raise RunAborted(f"timed out after {timeout_s:g} s waiting for {what}")

    def wait_until(self, predicate, timeout_s: float) -> bool:
        """Whether predicate(alive set) came to hold within timeout_s (no error: the caller says what it means)."""
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while not predicate(self.alive):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.cond.wait(min(left, 0.1))
        return True

    def start(self, timeout_s: float) -> Start:
        """Wait for the launcher's start token; at once if the run is already under way (a restart)."""

        def found(alive):
            for key in alive:
                parsed = self.keys.parse_start(key)
                if parsed is not None:
                    return Start(wall_s=parsed[1], mode=parsed[0])
            return None

        return self.wait_for(found, timeout_s, "the launcher's start signal", check_launcher=True)

    def done(self) -> bool:
        with self.cond:
            return self.keys.alive("done") in self.alive

    def wait_done(self, timeout_s: float | None) -> None:
        """Until the done signal, or the launcher is gone; at most timeout_s (None: while the launcher lives)."""
        try:
            self.wait_for(lambda alive: self.keys.alive("done") in alive, timeout_s, "the launcher's done signal",
                          check_launcher=True)
        except RunAborted:
            if timeout_s is not None and not self.launcher_gone():
                raise
            # the launcher is gone: nobody will collect anything more, so this process is finished

    def launcher_present(self) -> bool:
        return bool(self.launchers)

    def _absent_for(self, now: float) -> float:
        """How long no launcher has led the run as this session sees it (0 while one does, or before the first)."""
        if self.launchers:  # the common case, once per step: no call into zenoh
            self._launcher_absent_at = self._router_lost_at = None
            return 0.0
        if not self.session.info.routers_zid():
            self._launcher_absent_at = None
            self._router_lost_at = self._router_lost_at or now
            return 0.0
        self._router_lost_at = None
        if not self.launcher_seen:
            return 0.0
        self._launcher_absent_at = self._launcher_absent_at or now
        return now - self._launcher_absent_at

    def leaderless(self) -> bool:
        """No launcher leads the run (its token gone MOVE_GRACE_S): the process holds until one does."""
        return self._absent_for(time.monotonic()) > MOVE_GRACE_S

    def launcher_gone(self) -> bool:
        """The launcher is gone for good (see the class docstring): nobody will collect this run any more."""
        now = time.monotonic()
        absent = self._absent_for(now)
        if self._router_lost_at is not None:
            return now - self._router_lost_at > self.router_timeout_s
        return absent > self.launcher_grace_s

    def hold(self, on_release: Callable[[float, float], None] | None = None) -> float:
        """While no launcher leads the run, wait (for `swarm run --resume`), at most `launcher_grace_s`: RunAborted
        then. Returns the seconds held (0 if a launcher leads); `on_release(from wall s, to wall s)` after a hold."""
        if not self.leaderless():
            return 0.0
        t0, wall0 = time.monotonic(), time.time()
        while self.leaderless():
            if self.launcher_gone():
                raise RunAborted(f"no launcher led the run for {self.launcher_grace_s:g} s (--launcher-grace); "
                                 f"resume it with: swarm run --resume RUN_DIR")
            with self.cond:
                self.cond.wait(0.1)
        if on_release is not None:
            on_release(wall0, time.time())
        return time.monotonic() - t0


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


def fetch_scenario(session: zenoh.Session, keys: Keys, presence: Presence, timeout_s: float) -> Scenario:
    """The resolved scenario, as served by the topology manager."""
    presence.wait_for(lambda alive: keys.alive("topology") in alive, timeout_s, "the topology manager")
    for payload in replies_until(session, keys.scenario, timeout_s):
        return parse_scenario_text(payload.decode("utf-8"), source=keys.scenario)
    raise RunAborted(f"the topology manager did not answer on {keys.scenario}")


def ask_resume(session: zenoh.Session, keys: Keys, presence: Presence, role: str, robot_id: int | None,
               timeout_s: float, endpoint: str = "") -> msg.Resume:
    """Where this process starts: asked of the launcher, which answers every process of its run (a fresh start
    before the run begins, the step and state to resume from after)."""
    presence.wait_for(lambda alive: presence.launcher_present(), timeout_s, "the launcher")
    key = keys.resume(role, robot_id)
    # the launcher tells its own children from others, and names this host's address if it cannot be reached
    me = msg.encode_asker(socket.gethostname(), os.getpid(), local_address(endpoint))
    for payload in replies_until(session, key, timeout_s, payload=me):
        try:
            return msg.decode_resume(payload)
        except msg.MessageError as exc:
            raise RunAborted(f"malformed answer on {key}: {exc}") from None
    raise RunAborted(f"the launcher did not answer on {key} within {timeout_s:g} s")


@dataclass
class Context:
    """What the skeleton hands to a role: the session, the run's keys and presence, the scenario, and where to
    resume."""

    session: zenoh.Session
    keys: Keys
    presence: Presence
    scn: Scenario
    resume: msg.Resume
    step_timeout_s: float

    @property
    def give_up_s(self) -> float:
        """How long this process waits for another (a neighbour, the reference, a plan) before it gives up by
        itself: longer than the launcher waits before it ends the run naming what is missing."""
        return GIVE_UP_FACTOR * self.step_timeout_s


class Role:
    """One kind of swarm process. `serves` roles (topology manager, reference) answer the others' queries until
    the done signal; the others wait for it at most DONE_TIMEOUT_S after their report."""

    name: str = "process"
    token_key: str = ""
    serves: bool = False

    def prepare(self) -> None:
        """Everything needed before the presence token: declarations, plan, subscriptions."""

    def run(self, start: Start) -> None:
        """The run itself."""

    def report(self) -> None:
        """What it tells the launcher at the end."""

    def close(self) -> None:
        """Last words, however the process ends (the viewer finishes its recording)."""


def run_role(make_role: Callable[[Context], Role], *, endpoint: str, namespace: str, role: str,
             robot_id: int | None = None, scenario_text: str | None = None,
             step_timeout_s: float = STEP_TIMEOUT_S, zenoh_config: str | None = None,
             launcher_grace_s: float = LAUNCHER_GRACE_S) -> None:
    """The skeleton. `role` is the supervised role this process plays ("robot", "reference", "topology") or
    another name (the viewer, which is not supervised and does not resume). The topology manager passes the
    scenario it serves; every other process fetches it. A move to another router (several in `endpoint`) is told
    to the launcher (swarm.wire.outages)."""
    from agents.runtime.moves import watch_moves
    from swarm.wire.outages import encode_router_move
    from swarm.wire.transport import open_client

    keys = Keys(namespace)
    connect_ms = int(CONNECT_TIMEOUT_S * 1000)
    slug = role if robot_id is None else f"{role}-{robot_id}"
    with open_client(endpoint, connect_timeout_ms=connect_ms, config_file=zenoh_config) as session:
        _moves = watch_moves(session, slug.replace("-", " "),  # declared for the session's life
                             lambda m: session.put(keys.moved(slug), encode_router_move(m)))
        presence = Presence(session, keys, router_timeout_s=step_timeout_s, launcher_grace_s=launcher_grace_s)
        scn = (parse_scenario_text(scenario_text) if scenario_text is not None
               else fetch_scenario(session, keys, presence, JOIN_TIMEOUT_S))
        resume = (ask_resume(session, keys, presence, role, robot_id, JOIN_TIMEOUT_S, endpoint) if role in ROLES
                  else msg.Resume(started=False))
        proc = make_role(Context(session, keys, presence, scn, resume, step_timeout_s))
        try:
            proc.prepare()
            token = session.liveliness().declare_token(proc.token_key)
            try:
                start = presence.start(START_TIMEOUT_S)
                proc.run(start)
                proc.report()
                presence.wait_done(None if proc.serves else DONE_TIMEOUT_S)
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
