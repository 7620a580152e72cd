"""A process's router link, watched: with several routers (`--connect EP1,EP2`), zenoh moves a client whose
router went to the next that answers; this tells when it did, so that the move is recorded (metrics.json's
`router_moves`) and not taken for a failure. `RouterLinks` is pure (a test feeds it link events); `watch_moves`
is its zenoh side."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import zenoh

from swarm.wire.identity import ProcessId
from swarm.wire.outages import RouterMove


class RouterLinks:
    """Link events in, moves out: a router link removed, then another added. A link back to the same router (it
    restarted, or the network came back) is a reconnection, not a move."""

    def __init__(self, process: ProcessId, current: str | None):
        self.process = process
        self.current = current  # the router's endpoint while linked
        self.lost: tuple[str, float, float] | None = None  # (endpoint, wall time, monotonic) while unlinked
        self.moves: list[RouterMove] = []

    def removed(self, endpoint: str, wall_s: float, mono_s: float) -> None:
        if endpoint == self.current:
            self.lost, self.current = (endpoint, wall_s, mono_s), None

    def added(self, endpoint: str, mono_s: float) -> RouterMove | None:
        lost, self.lost, self.current = self.lost, None, endpoint
        if lost is None or lost[0] == endpoint:
            return None
        move = RouterMove(self.process, lost[0], endpoint, lost[1], max(0.0, mono_s - lost[2]))
        self.moves.append(move)
        return move


def router_endpoint(link) -> str:
    """The endpoint a client's link reaches its router at (its destination)."""
    return str(link.dst)


def watch_moves(session: zenoh.Session, process: ProcessId, on_move: Callable[[RouterMove], None]):
    """Declare a link-events listener on `session` that calls `on_move` (on a thread of its own: it may put) for
    every move; returns (the listener, its RouterLinks)."""
    links = session.info.links()
    state = RouterLinks(process, router_endpoint(links[0]) if links else None)
    lock = threading.Lock()

    def on_event(event) -> None:
        with lock:
            if event.kind == zenoh.SampleKind.DELETE:
                state.removed(router_endpoint(event.link), time.time(), time.monotonic())
                return
            move = state.added(router_endpoint(event.link), time.monotonic())
        if move is not None:
            threading.Thread(target=on_move, args=(move,), daemon=True).start()

    return session.info.declare_link_events_listener(on_event), state
