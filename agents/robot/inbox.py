"""What a robot receives, held in plain stores with no zenoh session: its neighbours' step messages, the
reference's, and the team's progress. The agent's subscribers hand them payloads (`offer`); the step sync asks
them through their methods, each of which takes the inbox's lock itself, and waits on the inbox. A test fills them
by hand.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from agents.defaults import RECENT_STEPS, STEP_POLL_S
from agents.runtime.errors import RunAborted
from agents.runtime.receipt import Drops, decoded
from swarm.wire import messages as msg


class Inbox:
    """The lock of what a robot receives and the wake-up of its step loop, the one thread that waits on it.
    While the loop waits for a step's inputs it names them (`until`): a message then wakes it only when they are
    all in, not once per message (each wake-up is a switch of threads, the largest cost of a step at 1 kHz).
    Without `until`, every message wakes it. The lock is re-entrant: a store's method takes it, and so does the
    `until` its caller names, which asks the stores again."""

    def __init__(self):
        self.cond = threading.Condition(threading.RLock())
        self.until: Callable[[], bool] | None = None

    def __enter__(self):
        return self.cond.__enter__()

    def __exit__(self, *exc):
        return self.cond.__exit__(*exc)

    def arrived(self) -> None:
        """A message is in (caller holds the lock)."""
        if self.until is None or self.until():
            self.cond.notify_all()

    def wait(self, timeout: float | None, until: Callable[[], bool] | None = None) -> None:
        """Wait up to `timeout`, woken early only once `until()` holds, if given (at once if it holds already:
        it is asked under the lock, so no message is missed between the caller's look and the wait)."""
        with self.cond:
            if until is not None and until():
                return
            self.until = until
            try:
                self.cond.wait(timeout)
            finally:
                self.until = None


SENT = 5  # the index in a stored message's values of its sender's trigger flag


class NeighbourStore:
    """The neighbours' step messages: keyed by step (lockstep), the last RECENT_STEPS of each neighbour (realtime),
    and the newest payload of each (what a restarted neighbour asks back). Which neighbours it hears is the agent's
    business (its subscriptions); `forget` drops one it no longer hears. What is malformed or foreign is counted in
    `drops` and dropped. Every method takes the inbox's lock."""

    def __init__(self, inbox: Inbox, drops: Drops):
        self.inbox, self.drops = inbox, drops
        self._by_steps = True
        self._by_step: dict[int, dict[int, list[float]]] = {}
        self._recent: dict[int, dict[int, list[float]]] = {}
        self._newest: dict[int, tuple[int, bytes]] = {}  # robot id -> (step, payload)
        self._floor = 0  # messages of steps below this are no longer needed
        self._received: dict[int, list[list[int]]] = {}  # robot id -> runs [first, last] of steps heard from it

    def offer(self, payload: bytes, *, sender: int | None = None, steps: range | None = None) -> None:
        """One payload from the wire: kept if it decodes and comes from `sender` (its key's robot), counted as
        dropped otherwise; a fetched one outside `steps` is ignored."""
        m = decoded(msg.RobotState.decode, payload, self.drops)
        if m is None:
            return
        if sender is not None and m.robot_id != sender:
            self.drops()  # another robot's state on this robot's key
            return
        if steps is None or m.step in steps:
            self._store(m, payload)

    def _store(self, m: msg.RobotState, payload: bytes) -> None:
        with self.inbox:
            runs = self._received.setdefault(m.robot_id, [])
            if runs and runs[-1][1] + 1 == m.step:
                runs[-1][1] = m.step
            elif not runs or m.step > runs[-1][1]:
                runs.append([m.step, m.step])
            # what the law uses, zhat3 for a joiner's seed (SEEDED_ROWS), and at SENT whether the sender's
            # [network] trigger let it through (1.0) or held it back (0.0: lockstep puts it for the barrier only)
            values = [*m.exchanged, m.zhat3, 0.0 if m.quiet else 1.0]
            if self._by_steps and m.step >= self._floor:
                self._by_step.setdefault(m.step, {})[m.robot_id] = values
            recent = self._recent.setdefault(m.robot_id, {})  # realtime picks from these; cheap in both modes
            recent[m.step] = values
            if len(recent) > RECENT_STEPS:  # the first kept goes (by count: a trigger's steps are sparse)
                del recent[next(iter(recent))]
            if m.robot_id not in self._newest or m.step > self._newest[m.robot_id][0]:
                self._newest[m.robot_id] = (m.step, payload)
            self.inbox.arrived()

    def start_at(self, step: int) -> None:
        """Where the robot starts: messages of earlier steps are not needed."""
        with self.inbox:
            self._floor = step

    def keep_by_step(self, keep: bool) -> None:
        """Lockstep keeps every message by step until its step is taken; realtime only each neighbour's recent."""
        with self.inbox:
            self._by_steps = keep
            if not keep:
                self._by_step.clear()

    def forget(self, robot_id: int) -> None:
        """No longer a neighbour: its held messages go (what it sent by step stays until consumed)."""
        with self.inbox:
            self._recent.pop(robot_id, None)
            self._newest.pop(robot_id, None)

    # ---- lockstep: by step ------------------------------------------------------------------------------------
    def missing(self, k: int, ids: list[int]) -> list[int]:
        """Those of `ids` whose step-k message is not in."""
        with self.inbox:
            got = self._by_step.get(k, {})
            return [i for i in ids if i not in got]

    def complete(self, k: int, ids: list[int]) -> bool:
        with self.inbox:
            got = self._by_step.get(k)
            return got is not None and all(i in got for i in ids)

    def wait_step(self, k: int, ids: list[int], timeout: float, *, reference: ReferenceStore | None = None,
                  consume: bool = True):
        """Step k's messages of `ids` (and the reference's, if given) once they are all in, waiting up to
        `timeout` for them, under one hold of the lock (a message arriving meanwhile wakes the wait only once
        they are all in): (values, the reference's state or None), taken if `consume` (later duplicates of step
        k, and earlier steps, are ignored from then on); None if they are not all in by then."""
        def complete() -> bool:  # (no ids: a range-limited robot, whose neighbours come on the pose cells)
            got = self._by_step.get(k, {})
            return all(i in got for i in ids) and (reference is None or reference.has(k))

        with self.inbox:
            if not complete() and timeout > 0:
                deadline = time.monotonic() + timeout
                while not complete():
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    self.inbox.wait(left, until=complete)
            if not complete():
                return None
            got = self._by_step.get(k, {})
            values = [got[i] for i in ids]
            if not consume:
                return values, None
            self._by_step.pop(k, None)
            self._floor = k + 1
            return values, (reference.take(k) if reference is not None else None)

    # ---- realtime: the newest ---------------------------------------------------------------------------------
    def unheard(self, ids: list[int]) -> list[int]:
        """Those of `ids` never heard (or forgotten)."""
        with self.inbox:
            return [i for i in ids if not self._recent.get(i)]

    def newest_step(self, robot_id: int) -> int | None:
        with self.inbox:
            newest = self._newest.get(robot_id)
            return None if newest is None else newest[0]

    def fresh(self, k: int, ids: list[int]) -> bool:
        """Every step-k message of `ids` is in, or will not come (its sender has sent a later step already)."""
        with self.inbox:
            recent, newest = self._recent, self._newest
            return all(k in recent.get(i, ()) or newest.get(i, (-1,))[0] > k for i in ids)

    def look(self, k: int, ids: list[int]) -> tuple[list[int], bool, list[tuple[int, list[float]]] | None]:
        """In one look: those of `ids` never heard, whether every step-k message is in or will not come
        (`fresh`), and, if all were heard, each one's message of step k if in, else its newest earlier one, else its
        newest there is, with its step."""
        with self.inbox:
            recent, newest = self._recent, self._newest
            unheard = [i for i in ids if not recent.get(i)]
            fresh = all(k in recent.get(i, ()) or newest.get(i, (-1,))[0] > k for i in ids)
            return unheard, fresh, None if unheard else [self._pick(recent[i], k) for i in ids]

    @staticmethod
    def _pick(recent: dict[int, list[float]], k: int) -> tuple[int, list[float]]:
        if k in recent:
            return k, recent[k]
        for s in range(k - 1, k - RECENT_STEPS, -1):
            if s in recent:
                return s, recent[s]
        s = max(recent)
        return s, recent[s]

    def newest_values(self, robot_id: int) -> list[float] | None:
        """The newest message's values held from `robot_id`."""
        with self.inbox:
            recent = self._recent.get(robot_id)
            return recent[max(recent)] if recent else None

    def newest_payload(self, robot_id: int) -> bytes | None:
        with self.inbox:
            newest = self._newest.get(robot_id)
        return None if newest is None else newest[1]

    # ---- what the robot reports -------------------------------------------------------------------------------
    def received(self) -> dict[str, list[list[int]]]:
        """Neighbour id -> the runs [first, last] of steps heard from it (Report.received)."""
        with self.inbox:
            return {str(i): [list(r) for r in runs] for i, runs in self._received.items()}

    def held(self) -> int:
        """Steps still held by step (a leak shows here)."""
        with self.inbox:
            return len(self._by_step)


class ReferenceStore:
    """Reference messages (batches of consecutive steps) by step; every method takes the inbox's lock."""

    def __init__(self, inbox: Inbox, drops: Drops):
        self.inbox, self.drops = inbox, drops
        self._by_step: dict[int, msg.ReferenceState] = {}
        self._floor = 0

    def start_at(self, step: int) -> None:
        with self.inbox:
            self._floor = step

    def offer(self, payload: bytes) -> None:
        batch = decoded(msg.ReferenceBatch.decode, payload, self.drops)
        if batch is None:
            return
        with self.inbox:
            for m in batch.states():
                if m.step >= self._floor:
                    self._by_step[m.step] = m
            self.inbox.arrived()

    def has(self, step: int) -> bool:
        with self.inbox:
            return step in self._by_step

    def take(self, step: int) -> msg.ReferenceState:
        """Lockstep: the reference of `step`, which is in; earlier ones go."""
        with self.inbox:
            self._floor = step + 1
            return self._by_step.pop(step)

    def at(self, step: int) -> msg.ReferenceState | None:
        """Realtime: the reference for `step`, or the newest one before it (zero-order hold); older ones go."""
        with self.inbox:
            by_step = self._by_step
            m = by_step.get(step)
            if m is not None:
                while self._floor < step:
                    by_step.pop(self._floor, None)
                    self._floor += 1
                return m
            for s in range(step - 1, self._floor - 1, -1):
                if s in by_step:
                    return by_step[s]
            return None

    def held(self) -> int:
        with self.inbox:
            return len(self._by_step)


class TeamProgress:
    """The step the team has reached, as the launcher publishes it (a robot out of the team keeps pace)."""

    def __init__(self, drops: Drops):
        self.drops = drops
        self.cond = threading.Condition()
        self.step = -1

    def offer(self, payload: bytes) -> None:
        m = decoded(msg.TeamProgress.decode, payload, self.drops)
        if m is None:
            return
        step = m.step
        with self.cond:
            if step > self.step:
                self.step = step
                self.cond.notify_all()

    def wait_for(self, step: int, timeout_s: float, check: Callable[[], float]) -> None:
        """Until the team has reached `step`; RunAborted after `timeout_s` (not counting the seconds `check` held,
        outside the lock), or when `check` raises it."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self.cond:
                if self.step >= step:
                    return
                if time.monotonic() > deadline:
                    raise RunAborted(f"the team did not reach step {step} within {timeout_s:g} s")
                self.cond.wait(STEP_POLL_S)
                if self.step >= step:
                    return
            deadline += check()
