"""`swarm router`: a zenoh router, alone or one of a mesh (`--peer`: the routers it links to). With `--for-run NS`
it is the router `swarm run` starts for its own run (a process of its own, so that it outlives a launcher that
dies): it declares the run's router token, and ends by itself once that run is over and has no launcher, or has
had none for `--launcher-grace` (the others have ended by then)."""

from __future__ import annotations

import threading
import time

import zenoh

from agents.defaults import ROUTER_LINGER_S
from swarm.wire.keys import Keys


class RunWatch:
    """The run's launcher and done tokens as the router's own session sees them: `over(now)` once the run is done
    and no launcher leads it (ROUTER_LINGER_S later), or no launcher has led it for `grace_s`. Pure but for the
    liveliness subscriber that feeds it."""

    def __init__(self, keys: Keys, grace_s: float):
        self.keys, self.grace_s = keys, grace_s
        self.launchers: set[str] = set()
        self.seen = self.done = False
        self.absent_at: float | None = None
        self.cond = threading.Condition()

    def on_token(self, key: str, put: bool, now: float) -> None:
        with self.cond:
            if key == self.keys.alive("done"):
                self.done = self.done or put
            elif self.keys.parse_launcher(key) is not None:
                (self.launchers.add if put else self.launchers.discard)(key)
                self.seen = True
            self.absent_at = None if self.launchers else (self.absent_at or now)
            self.cond.notify_all()

    def over(self, now: float) -> bool:
        with self.cond:
            if not self.seen or self.launchers:
                return False
            waited = now - (self.absent_at or now)
            return waited > (ROUTER_LINGER_S if self.done else self.grace_s + ROUTER_LINGER_S)


def run_router(*, listen: list[str] | None, peers: list[str] | None, zenoh_config: str | None,
               for_run: str | None, launcher_grace_s: float, announce) -> None:
    """Serve until SIGTERM/Ctrl-C or, `for_run`, until that run is over (see the module)."""
    from swarm.wire.transport import open_router

    with open_router(listen, config_file=zenoh_config, peers=peers) as session:
        announce()
        if for_run is None:
            threading.Event().wait()
            return
        keys = Keys(for_run)
        watch = RunWatch(keys, launcher_grace_s)

        def on(sample: zenoh.Sample) -> None:
            watch.on_token(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT, time.monotonic())

        _sub = session.liveliness().declare_subscriber(keys.alive_all, on, history=True)
        _token = session.liveliness().declare_token(keys.alive("router"))
        while not watch.over(time.monotonic()):
            with watch.cond:
                watch.cond.wait(0.5)
