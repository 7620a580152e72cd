"""What every swarm process shares: signals that unwind `with zenoh.open()`, waiting on liveliness, fetching
the scenario from the topology manager, and the run's start and done signals."""

from __future__ import annotations

import signal
import sys
import threading
import time

import zenoh

from swarm.keys import Keys
from swarm.scenario import Scenario, parse_scenario_text


class RunAborted(RuntimeError):
    """The run ended under this process: the launcher went away, or a deadline passed (message says which)."""


def install_signal_handlers() -> None:
    """SIGTERM behaves like Ctrl-C, so `with zenoh.open(...)` blocks unwind and sessions close (no exit hang)."""

    def _raise(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _raise)


class Presence:
    """Liveliness tokens under `alive/` seen by this session (history included), and the events of the launcher."""

    ROUTER_GRACE_S = 3.0

    def __init__(self, session: zenoh.Session, keys: Keys):
        self.session, self.keys = session, keys
        self._router_lost_at: float | None = None
        self.alive: set[str] = set()
        self.gone: set[str] = set()
        self.cond = threading.Condition()
        self._sub = session.liveliness().declare_subscriber(keys.alive_all, self._on, history=True)

    def _on(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self.cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(key)
                self.gone.discard(key)
            else:
                self.alive.discard(key)
                self.gone.add(key)
            self.cond.notify_all()

    def wait_for(self, predicate, timeout_s: float, what: str):
        """Wait until predicate(alive set) is truthy; return its value. Raises RunAborted after timeout_s."""
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while True:
                value = predicate(self.alive)
                if value:
                    return value
                left = deadline - time.monotonic()
                if left <= 0:
                    raise RunAborted(f"timed out after {timeout_s:g} s waiting for {what}")
                self.cond.wait(min(left, 0.5))

    def start(self, timeout_s: float) -> tuple[float, str]:
        """Wait for the launcher's start token `alive/start/<mode>/<wall time in microseconds>`; return
        (that time [s], the mode: "lockstep" or "realtime"). The mode is the launcher's to choose."""
        prefix = self.keys.alive("start") + "/"

        def found(alive):
            for key in alive:
                if key.startswith(prefix):
                    mode, _, micros = key[len(prefix):].partition("/")
                    if mode in ("lockstep", "realtime") and micros.isdigit():
                        return int(micros) / 1e6, mode
            return None

        return self.wait_for(found, timeout_s, "the launcher's start signal")

    def launcher_gone(self) -> bool:
        """The launcher's token went away, or (a client whose router was the launcher) the router has been
        unreachable for ROUTER_GRACE_S: either way nobody will collect this run any more."""
        with self.cond:
            if self.keys.alive("launcher") in self.gone:
                return True
        if self.session.info.routers_zid():
            self._router_lost_at = None
            return False
        now = time.monotonic()
        if self._router_lost_at is None:
            self._router_lost_at = now
        return now - self._router_lost_at > self.ROUTER_GRACE_S


def run_process(name: str, fn, **kwargs) -> int:
    """Run a swarm process's main function: exit code 0, 130 on Ctrl-C/SIGTERM, or 1 with one line
    `error: <name>: <why>` when the run was aborted, zenoh failed or the scenario was refused."""
    from swarm.scenario import ScenarioError

    try:
        fn(**kwargs)
    except KeyboardInterrupt:
        return 130
    except (RunAborted, ScenarioError) as exc:
        print(f"error: {name}: {exc}", file=sys.stderr, flush=True)
        return 1
    except zenoh.ZError as exc:
        print(f"error: {name}: zenoh: {exc}", file=sys.stderr, flush=True)
        return 1
    return 0


def fetch_scenario(session: zenoh.Session, keys: Keys, presence: Presence, timeout_s: float) -> Scenario:
    """The resolved scenario, as served by the topology manager."""
    presence.wait_for(lambda alive: keys.alive("topology") in alive, timeout_s, "the topology manager")
    for reply in session.get(keys.scenario, timeout=timeout_s):
        if reply.ok is not None:
            return parse_scenario_text(reply.ok.payload.to_string(), source=keys.scenario)
    raise RunAborted(f"the topology manager did not answer on {keys.scenario}")
