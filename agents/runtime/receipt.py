"""What a process does with what it receives, written once and pure (no zenoh): a message decoded or dropped, and
counted; the replies of a query sorted into the first valid one, the refusal of the one that answers, and the
malformed ones, which are counted and dropped (STYLE's principle 6, for replies as for messages).

`agents.runtime.waits` asks the queries over zenoh with a `Replies` per answer; a test feeds one by hand.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Generic, TypeVar

from agents.runtime.errors import NoAnswer, Refused
from swarm.wire import messages as msg
from swarm.wire.keys import robot_id_of
from swarm.wire.spec import MessageError

T = TypeVar("T")
REFUSAL_MAX_CHARS = 500  # an error reply longer than this is not a refusal a service of the run would write


class Drops:
    """How many malformed or foreign messages and replies a process has dropped (from any thread)."""

    def __init__(self):
        self._lock = threading.Lock()
        self._count = 0

    def __call__(self, n: int = 1) -> None:
        with self._lock:
            self._count += n

    @property
    def count(self) -> int:
        with self._lock:
            return self._count


def decoded(decode: Callable[[bytes], T], payload: bytes, drops: Drops | None = None) -> T | None:
    """`decode(payload)`, or None for a malformed or foreign message (counted in `drops` if given)."""
    try:
        return decode(payload)
    except MessageError:
        if drops is not None:
            drops()
        return None


def robot_sample(payload: bytes, key: str, robots, drops: Drops) -> msg.Sample | None:
    """A robot's checkpoint sample put on `key`, or None, counted in `drops`, for one that is malformed, of a
    robot not in `robots` (the run's ids), or not on its own robot's key."""
    s = decoded(msg.Sample.decode, payload, drops)
    if s is not None and (s.robot_id not in robots or robot_id_of(key) != s.robot_id):
        drops()
        return None
    return s


# the error reply zenoh itself gives a query whose queryable does not answer in time (its process cut off from the
# router, whose declaration lives on until its lease runs out): no answer, not the service's refusal
ZENOH_TIMEOUT = "Timeout"


def refusal_text(payload: bytes) -> str | None:
    """An error reply's words, if it reads as a service's refusal: one line of UTF-8 text (else None)."""
    try:
        text = payload.decode("utf-8")
    except UnicodeDecodeError:
        return None
    text = text.strip()
    if not text or len(text) > REFUSAL_MAX_CHARS or "\n" in text or not text.isprintable():
        return None
    return text


class Replies(Generic[T]):
    """The replies of one query: `ok(payload)` returns the decoded value for the first valid reply that
    `accept`s it (None otherwise: a malformed or foreign one is counted in `drops`); `err(payload)` keeps the first
    refusal if the service asked `refuses` (its error replies name why), and drops every other error reply.

    Once the query has ended, `outcome()` is the value, or raises Refused with the service's words when no valid
    reply came, or NoAnswer (naming what was dropped) when nothing usable came at all."""

    def __init__(self, decode: Callable[[bytes], T], *, drops: Drops, accept: Callable[[T], bool] | None = None,
                 refuses: bool = False):
        self.decode, self.drops, self.accept, self.refuses = decode, drops, accept, refuses
        self.value: T | None = None
        self.refusal: str | None = None
        self.dropped = 0
        self.last_problem = ""

    def _drop(self, why: str) -> None:
        self.dropped += 1
        self.last_problem = why
        self.drops()

    def ok(self, payload: bytes) -> T | None:
        if self.value is not None:
            return None  # taken already: what comes after is not read
        try:
            value = self.decode(payload)
        except MessageError as exc:
            self._drop(str(exc))
            return None
        if self.accept is not None and not self.accept(value):
            self._drop("a reply for another process")
            return None
        self.value = value
        return value

    def err(self, payload: bytes) -> None:
        text = refusal_text(payload)
        if text == ZENOH_TIMEOUT:  # zenoh's own: the queryable did not answer in time (its process is cut off)
            self.last_problem = "the query timed out"
            return
        if text is None or not self.refuses:
            self._drop("an error reply" if text is not None else "an error reply that is not a line of text")
        elif self.refusal is None:
            self.refusal = text

    def outcome(self) -> T:
        if self.value is not None:
            return self.value
        if self.refusal is not None:
            raise Refused(self.refusal)
        raise NoAnswer(self.dropped, self.last_problem)
