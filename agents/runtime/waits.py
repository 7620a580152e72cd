"""The waits and reads every swarm process does, written once: a query asked again until a deadline, a payload
decoded or dropped, the newest state of a robot that any of its neighbours heard."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import TypeVar

import zenoh

from agents.defaults import QUERY_TIMEOUT_S
from swarm.wire import messages as msg
from swarm.wire.keys import Keys

T = TypeVar("T")


def replies(session: zenoh.Session, selector: str, timeout_s: float = QUERY_TIMEOUT_S, payload=None) -> list[bytes]:
    """The payloads of the successful replies to one get, every one of them (zenoh would otherwise keep only the
    latest reply per key: a range of steps comes back as many replies on one key)."""
    kwargs = {} if payload is None else {"payload": payload}
    return [r.ok.payload.to_bytes()
            for r in session.get(selector, timeout=timeout_s, consolidation=zenoh.ConsolidationMode.NONE, **kwargs)
            if r.ok is not None]


def replies_until(session: zenoh.Session, selector: str, timeout_s: float, *, payload: bytes | None = None):
    """The payloads of every successful reply to `selector` (see `replies`), asked again until `timeout_s` has
    passed: a caller takes the first it can use and stops; one that runs out has had no answer in time."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        yield from replies(session, selector, payload=payload)


def decoded(decode: Callable[[bytes], T], payload: bytes) -> T | None:
    """`decode(payload)`, or None for a malformed or foreign message (which the caller drops, or counts)."""
    try:
        return decode(payload)
    except msg.MessageError:
        return None


def query_until(session: zenoh.Session, selector: str, timeout_s: float, *, payload: bytes | None = None,
                every_s: float = QUERY_TIMEOUT_S) -> Iterator[zenoh.Reply]:
    """The replies to `selector`, asked again every `every_s` until `timeout_s` has passed: a caller takes the
    first reply it can use and stops; one that runs out of replies has had no answer in time."""
    kwargs = {} if payload is None else {"payload": payload}
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        yield from session.get(selector, timeout=every_s, **kwargs)


def newest_heard(session: zenoh.Session, keys: Keys, robot_id: int, *, after_step: int = -1) -> msg.RobotState | None:
    """The newest state message of `robot_id` that any robot holds (its neighbours keep the last one they heard),
    if it is of a step after `after_step`."""
    best = None
    for payload in replies(session, keys.heard_of(robot_id)):
        m = decoded(msg.decode_state, payload)
        if m is not None and m.robot_id == robot_id and m.step > after_step and (best is None or m.step > best.step):
            best = m
    return best
