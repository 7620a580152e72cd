"""The queries every swarm process asks, written once over zenoh (agents.runtime.receipt sorts their replies):

* `ask`: asked again until a deadline; the first valid reply is kept, malformed and foreign ones are counted and
  dropped, and the wait goes on to its deadline for a valid one; a service's refusal ends it (Refused);
* `ask_in_background`: the same for one query answered on zenoh's callback thread (a robot's plan);
* `replies`: every reply of one query (a range of steps comes back as many), for stores that decode and count;
* `newest_heard`: the newest state of a robot that any of its neighbours heard.

Every query gets every reply (consolidation NONE): zenoh would otherwise keep one reply per key, and a foreign
process's malformed reply on the same key could take the place of the valid one.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

import zenoh

from agents.defaults import ASK_AGAIN_S, QUERY_TIMEOUT_S
from agents.runtime.errors import NoAnswer
from agents.runtime.receipt import Drops, Replies, decoded
from swarm.wire import messages as msg
from swarm.wire.keys import Keys

T = TypeVar("T")
ALL_REPLIES = zenoh.ConsolidationMode.NONE


def _get(session: zenoh.Session, selector: str, timeout_s: float, payload: bytes | None, handler=None):
    kwargs = {} if payload is None else {"payload": payload}
    if handler is not None:
        return session.get(selector, handler, timeout=timeout_s, consolidation=ALL_REPLIES, **kwargs)
    return session.get(selector, timeout=timeout_s, consolidation=ALL_REPLIES, **kwargs)


def ask(session: zenoh.Session, selector: str, decode: Callable[[bytes], T], *, timeout_s: float, drops: Drops,
        payload: bytes | None = None, accept: Callable[[T], bool] | None = None, refuses: bool = False,
        check: Callable[[], float] | None = None, every_s: float = QUERY_TIMEOUT_S) -> T:
    """The first valid reply to `selector` (decoded, and `accept`ed if given), asked again every `every_s`
    until `timeout_s` has passed (not counting the seconds `check()` held, if given); a request that must not be
    made twice (a live change) gives every_s = timeout_s. Raises Refused when a query
    ended with a refusal and no valid reply (only if the service `refuses`: else its error replies are foreign),
    NoAnswer at the deadline."""
    deadline = time.monotonic() + timeout_s
    dropped, problem = 0, ""
    while True:
        asked_at = time.monotonic()
        got = Replies(decode, drops=drops, accept=accept, refuses=refuses)
        for reply in _get(session, selector, min(every_s, max(0.01, deadline - asked_at)), payload):
            if reply.ok is not None:
                if got.ok(reply.ok.payload.to_bytes()) is not None:
                    return got.value
            else:
                got.err(reply.err.payload.to_bytes())
        try:
            return got.outcome()
        except NoAnswer:
            dropped, problem = dropped + got.dropped, got.last_problem or problem
        if check is not None:
            deadline += check()
        if time.monotonic() >= deadline:
            raise NoAnswer(dropped, problem)
        # a query nobody answered ends at once: ask again shortly, not in a busy loop
        time.sleep(max(0.0, min(ASK_AGAIN_S - (time.monotonic() - asked_at), deadline - time.monotonic())))  # ok-sleep


def ask_in_background(session: zenoh.Session, selector: str, got: Replies, *, on_value: Callable[[object], None],
                      on_end: Callable[[], None], timeout_s: float = QUERY_TIMEOUT_S) -> None:
    """One query whose replies `got` sorts on zenoh's callback thread: `on_value(value)` for the first valid one,
    then `on_end()` once the query has ended (read `got.refusal` there)."""

    def on_reply(reply: zenoh.Reply) -> None:
        if reply.ok is not None:
            value = got.ok(reply.ok.payload.to_bytes())
            if value is not None:
                on_value(value)
        else:
            got.err(reply.err.payload.to_bytes())

    _get(session, selector, timeout_s, None, zenoh.handlers.Callback(on_reply, on_end))


def replies(session: zenoh.Session, selector: str, drops: Drops, timeout_s: float = QUERY_TIMEOUT_S) -> list[bytes]:
    """The payloads of every reply to one get (its caller decodes and counts them); error replies are counted
    and dropped (those who answer these queries never refuse them)."""
    out = []
    for r in _get(session, selector, timeout_s, None):
        if r.ok is not None:
            out.append(r.ok.payload.to_bytes())
        else:
            drops()
    return out


def newest_heard(session: zenoh.Session, keys: Keys, robot_id: int, drops: Drops, *,
                 after_step: int = -1) -> msg.RobotState | None:
    """The newest state message of `robot_id` that any robot holds (its neighbours keep the last one they heard),
    if it is of a step after `after_step`."""
    best = None
    for payload in replies(session, keys.heard_of(robot_id), drops):
        m = decoded(msg.RobotState.decode, payload, drops)
        if m is not None and m.robot_id != robot_id:
            drops()  # another robot's state on this robot's key
        elif m is not None and m.step > after_step and (best is None or m.step > best.step):
            best = m
    return best
