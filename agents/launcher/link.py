"""The launcher's own link to its router (a client of an external one)."""

from __future__ import annotations

import time

import zenoh


class RouterLost(RuntimeError):
    """The launcher's router has not answered for longer than the step timeout (the message names it)."""


class RouterLink:
    """Down longer than `timeout_s` ends the run with one line naming the endpoint; `ok_since` is when the link
    was last (re)established (None while it is down), which the supervisor's hang detection waits on."""

    def __init__(self, session: zenoh.Session, embedded: bool, endpoint: str, timeout_s: float):
        self.session, self.embedded, self.endpoint, self.timeout_s = session, embedded, endpoint, timeout_s
        self.ok_since: float | None = float("-inf") if embedded else time.monotonic()
        self.lost_at: float | None = None

    def check(self, now: float) -> None:
        if self.embedded:
            return
        if self.session.info.routers_zid():
            if self.ok_since is None:
                self.ok_since = now
            self.lost_at = None
            return
        self.ok_since = None
        self.lost_at = self.lost_at or now
        if now - self.lost_at > self.timeout_s:
            raise RouterLost(f"the zenoh router at {self.endpoint} has not answered for {self.timeout_s:g} s "
                             f"(--step-timeout); every process of the run was stopped")
