"""A robot's plan: the epochs (neighbours, weights, pattern shift) it has been told, fetched ahead of need.

The plan knows nothing of zenoh: it is given `ask(from_step, answer, done)`, which sends one request to the
topology manager and later calls `answer(epochs)` (or `answer(PlanRefused(why))`) and then `done()`, from any
thread. The agent's `ask` is a zenoh get on the robot's plan key; a test's is a function that answers when told.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

from agents.defaults import LOOKAHEAD_STEPS, PREFETCH_STEPS, QUERY_TIMEOUT_S
from agents.runtime.errors import RunAborted
from swarm.planner import Epoch


@dataclass(frozen=True)
class PlanRefused:
    """The topology manager's answer was an error, or could not be read: the run cannot go on for this robot."""

    why: str


Answer = list[Epoch] | PlanRefused
Ask = Callable[[int, Callable[[Answer], None], Callable[[], None]], None]


class Plan:
    """The request for the next part goes out PREFETCH_STEPS before the known plan ends and is answered in the
    background, so the step loop never waits for the manager unless the answer is late; an answer that does not
    come (the manager is restarting, the router is back from a restart) is asked for again until `timeout_s`."""

    def __init__(self, ask: Ask, *, steps: int, timeout_s: float, check: Callable[[], float] = lambda: 0.0):
        self.ask, self.steps, self.timeout_s = ask, steps, timeout_s
        self.check = check  # holds while no launcher leads (returns the seconds held); RunAborted once it is gone
        self.epochs: list[Epoch] = []
        self.until = 0
        self.next_check = 0
        self._lock = threading.Lock()
        self._arrived: list[Epoch] | None = None
        self._error: str | None = None
        self._in_flight: threading.Event | None = None
        self._asked_from = 0
        self._revised_from: int | None = None  # a runtime membership change reaches into the plan from here

    def revise(self, step: int) -> None:
        """The plan may have changed from `step` on (called from the membership subscriber)."""
        with self._lock:
            self._revised_from = step if self._revised_from is None else min(self._revised_from, step)

    def take_revision(self) -> int | None:
        with self._lock:
            step, self._revised_from = self._revised_from, None
        return step

    def _on_answer(self, answer: Answer) -> None:
        with self._lock:
            if isinstance(answer, PlanRefused):
                self._error = answer.why
            elif answer:
                self._arrived = answer

    def _request(self, from_step: int) -> None:
        done = threading.Event()
        self._in_flight, self._asked_from = done, from_step
        self.ask(from_step, self._on_answer, done.set)

    def _merge(self) -> bool:
        """Take an answer that came in; True if there was one. A request that ended unanswered is forgotten, so
        that it is made again."""
        with self._lock:
            epochs, self._arrived = self._arrived, None
            error = self._error
        if error:
            raise RunAborted(error)
        if not epochs:
            if self._in_flight is not None and self._in_flight.is_set():
                self._in_flight = None
            return False
        first = epochs[0].start  # what came before it stays as it was (an epoch running into it is cut there)
        self.epochs = [e if e.end <= first else replace(e, end=first) for e in self.epochs if e.start < first] + epochs
        self.until = epochs[-1].end
        self._in_flight = None
        return True

    def fetch(self, from_step: int) -> None:
        """Blocking: the plan from `from_step` on."""
        self._request(from_step)
        self._wait()

    def _wait(self) -> None:
        deadline = time.monotonic() + self.timeout_s
        while True:
            if self._in_flight is None:
                self._request(self._asked_from)
            self._in_flight.wait(max(0.0, min(2 * QUERY_TIMEOUT_S, deadline - time.monotonic())))
            if self._merge():
                if self.covers(self._asked_from) or self._asked_from >= self.steps:
                    return
                # a late answer to an earlier request (one sent before a topology manager was cut off, answered
                # by its successor): merged, and this one asked again
                self._in_flight = None
            deadline += self.check()  # the time held (no launcher) does not count
            if time.monotonic() > deadline:
                raise RunAborted(f"no plan from the topology manager for step {self._asked_from} within "
                                 f"{self.timeout_s:g} s")

    def ensure(self, step: int) -> bool:
        """Keep the plan ahead of `step`; True if it changed (the caller then re-syncs its subscriptions)."""
        if step < self.next_check:
            return False
        changed = self._merge()
        if self.until >= self.steps:
            self.next_check = self.steps
            return changed
        if self._in_flight is None and step + PREFETCH_STEPS >= self.until:
            self._request(self.until)
        if step + LOOKAHEAD_STEPS >= self.until:
            self._wait()
            changed = True
        self.next_check = step + 1 if self._in_flight is not None else self.until - PREFETCH_STEPS
        return changed

    def out_until(self, step: int) -> int:
        """The end of the stretch of steps out of the team that `step` is in, as far as the plan holds it (plans
        handed out are not changed in lockstep: every robot may count on it)."""
        end = self.epoch_at(step).end
        for e in sorted(self.epochs, key=lambda e: e.start):
            if e.start == end and not e.active:
                end = e.end
        return end

    def covers(self, step: int) -> bool:
        return any(e.start <= step < e.end for e in self.epochs)

    def epoch_at(self, step: int) -> Epoch:
        for e in self.epochs:
            if e.start <= step < e.end:
                return e
        raise RunAborted(f"no topology plan covers step {step}")

    def wanted(self, step: int) -> tuple[set[int], int]:
        """Neighbours of the epochs that touch [step, step + LOOKAHEAD_STEPS], and the next step at which that
        set can change."""
        horizon = step + LOOKAHEAD_STEPS
        ids: set[int] = set()
        change = self.until if self.until < self.steps else self.steps
        for e in self.epochs:
            if e.end > step and e.start <= horizon:
                ids.update(i for i, _ in e.neighbours)
                change = min(change, e.end)
            elif e.start > horizon:
                change = min(change, e.start - LOOKAHEAD_STEPS)
        return ids, max(change, step + 1)
