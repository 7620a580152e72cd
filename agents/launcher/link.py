"""The launcher's own link to its router (a client of the run's own router, or of one router of a mesh)."""

from __future__ import annotations

import time

import zenoh


class RouterLost(RuntimeError):
    """The launcher's routers have not answered for longer than the step timeout (the message names them)."""


class RouterLink:
    """Down longer than `timeout_s` ends the run with one line naming the endpoints; `ok_since` is when the link
    was last (re)established (None while it is down), which the supervisor's hang detection waits on: after a
    reconnection, or a move to another router of a mesh, the others' tokens take a moment to come back."""

    def __init__(self, session: zenoh.Session, endpoint: str, timeout_s: float):
        self.session, self.endpoint, self.timeout_s = session, endpoint, timeout_s
        self.ok_since: float | None = time.monotonic()
        self.lost_at: float | None = None
        self.router = self._router()

    def _router(self):
        zids = self.session.info.routers_zid()
        return str(zids[0]) if zids else None

    def check(self, now: float) -> None:
        router = self._router()
        if router is not None:
            if self.ok_since is None or router != self.router:  # back, or on another router of the mesh
                self.ok_since, self.router = now, router
            self.lost_at = None
            return
        self.ok_since = None
        self.lost_at = self.lost_at or now
        if now - self.lost_at > self.timeout_s:
            several = "routers" if "," in self.endpoint else "router"
            raise RouterLost(f"the zenoh {several} at {self.endpoint} {'have' if ',' in self.endpoint else 'has'} "
                             f"not answered for {self.timeout_s:g} s (--step-timeout); every process of the run "
                             f"was stopped")
