"""`swarm router`: a zenoh router, alone or one of a mesh (`--peer`: the routers it links to). With `--for-run NS`
it is the router `swarm run` starts for its own run (a process of its own, so that it outlives a launcher that
dies): it declares the run's router token, and ends by itself once every process of that run has ended (the run
is over, or no launcher came back within their --launcher-grace)."""

from __future__ import annotations

import threading
import time

import zenoh

from agents.defaults import ROUTER_LINGER_S, ROUTER_POLL_S
from swarm.wire.keys import Keys


class RunWatch:
    """The run's liveliness tokens as the router's own session sees them: `over(now)` once the run has had a
    process and has had none for ROUTER_LINGER_S (its processes all ended: the run is over, or they held for
    --launcher-grace and no launcher came). Pure but for the liveliness subscriber that feeds it."""

    def __init__(self, keys: Keys):
        self.own = keys.alive("router")
        self.tokens: set[str] = set()
        self.seen = False
        self.empty_at: float | None = None
        self.cond = threading.Condition()

    def on_token(self, key: str, put: bool, now: float) -> None:
        if key == self.own:
            return
        with self.cond:
            (self.tokens.add if put else self.tokens.discard)(key)
            self.seen = self.seen or put
            self.empty_at = None if self.tokens else (self.empty_at or now)
            self.cond.notify_all()

    def over(self, now: float) -> bool:
        with self.cond:
            return self.seen and not self.tokens and now - (self.empty_at or now) > ROUTER_LINGER_S


def run_router(*, listen: list[str] | None, peers: list[str] | None, zenoh_config: str | None,
               for_run: str | None, announce) -> None:
    """Serve until SIGTERM/Ctrl-C or, `for_run`, until that run is over (see the module)."""
    from swarm.wire.transport import open_router

    with open_router(listen, config_file=zenoh_config, peers=peers) as session:
        announce()
        if for_run is None:
            threading.Event().wait()
            return
        keys = Keys(for_run)
        watch = RunWatch(keys)

        def on(sample: zenoh.Sample) -> None:
            watch.on_token(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT, time.monotonic())

        _sub = session.liveliness().declare_subscriber(keys.alive_all, on, history=True)
        _token = session.liveliness().declare_token(keys.alive("router"))
        while not watch.over(time.monotonic()):
            with watch.cond:
                watch.cond.wait(ROUTER_POLL_S)
