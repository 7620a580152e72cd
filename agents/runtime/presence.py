"""What a process sees of its run's liveliness tokens (`Presence`): the start and done signals, and whether a
launcher leads the run (the others hold while none does)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from agents.defaults import HOLD_POLL_S, LAUNCHER_GRACE_S, MOVE_GRACE_S, PRESENCE_POLL_S, STEP_TIMEOUT_S
from agents.runtime.errors import RunAborted
from swarm.wire.keys import Keys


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
                self.cond.wait(PRESENCE_POLL_S)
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
                self.cond.wait(min(left, PRESENCE_POLL_S))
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

    def done_seen(self) -> bool:
        """The done signal was given (its token may be gone again: the launcher ended)."""
        with self.cond:
            done = self.keys.alive("done")
            return done in self.alive or done in self.gone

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

    def absent_s(self) -> float:
        """How long no launcher has led the run, as this session sees it (0 while one does, while this session has
        no router, and before the first launcher)."""
        return self._absent_for(time.monotonic())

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
                self.cond.wait(HOLD_POLL_S)
        if on_release is not None:
            on_release(wall0, time.time())
        return time.monotonic() - t0
