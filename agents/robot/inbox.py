"""What a robot receives, held in plain stores with no zenoh session: its neighbours' step messages, the
reference's, and the team's progress. The agent's subscribers hand them payloads (`offer`); the step sync reads
them under the inbox's lock. A test fills them by hand.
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
    Without `until`, every message wakes it."""

    def __init__(self):
        self.cond = threading.Condition()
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
        """Wait (caller holds the lock) up to `timeout`, woken early only once `until()` holds, if given."""
        self.until = until
        try:
            self.cond.wait(timeout)
        finally:
            self.until = None


class NeighbourStore:
    """The neighbours' step messages: keyed by step (lockstep), the last RECENT_STEPS of each neighbour (realtime),
    and the newest payload of each (what a restarted neighbour asks back). Which neighbours it hears is the agent's
    business (its subscriptions); `forget` drops one it no longer hears. What is malformed or foreign is counted in
    `drops` and dropped."""

    def __init__(self, inbox: Inbox, drops: Drops):
        self.inbox, self.drops = inbox, drops
        self.keep_by_step = True
        self.by_step: dict[int, dict[int, list[float]]] = {}
        self.recent: dict[int, dict[int, list[float]]] = {}
        self.newest: dict[int, tuple[int, bytes]] = {}  # robot id -> (step, payload)
        self.floor = 0  # messages of steps below this are no longer needed
        self.received: dict[int, list[list[int]]] = {}  # robot id -> runs [first, last] of steps heard from it

    def offer(self, payload: bytes, *, sender: int | None = None, steps: range | None = None) -> None:
        """One payload from the wire: kept if it decodes and comes from `sender` (its key's robot), counted as
        dropped otherwise; a fetched one outside `steps` is ignored."""
        m = decoded(msg.RobotState.decode, payload, self.drops)
        if m is None:
            return
        if sender is not None and m.robot_id != sender:
            self.drops()  # another robot's state on this robot's key
            return
        with self.inbox:
            if steps is None or m.step in steps:
                self.store(m, payload)

    def store(self, m: msg.RobotState, payload: bytes) -> None:
        """Keep one message (caller holds the lock)."""
        runs = self.received.setdefault(m.robot_id, [])
        if runs and runs[-1][1] + 1 == m.step:
            runs[-1][1] = m.step
        elif not runs or m.step > runs[-1][1]:
            runs.append([m.step, m.step])
        values = [*m.exchanged, m.zhat3]  # what the law uses, and zhat3 for a joiner's seed (SEEDED_ROWS)
        if self.keep_by_step and m.step >= self.floor:
            self.by_step.setdefault(m.step, {})[m.robot_id] = values
        recent = self.recent.setdefault(m.robot_id, {})  # realtime picks from these; cheap in both modes
        recent[m.step] = values
        recent.pop(m.step - RECENT_STEPS, None)
        if m.robot_id not in self.newest or m.step > self.newest[m.robot_id][0]:
            self.newest[m.robot_id] = (m.step, payload)
        self.inbox.arrived()

    def forget(self, robot_id: int) -> None:
        """No longer a neighbour: its held messages go (what it sent by step stays until consumed)."""
        with self.inbox:
            self.recent.pop(robot_id, None)
            self.newest.pop(robot_id, None)

    def newest_payload(self, robot_id: int) -> bytes | None:
        with self.inbox:
            newest = self.newest.get(robot_id)
        return None if newest is None else newest[1]

    def newest_values(self, robot_id: int) -> list[float] | None:
        """The newest message's values held from `robot_id` (caller holds the lock)."""
        recent = self.recent.get(robot_id)
        return recent[max(recent)] if recent else None


class ReferenceStore:
    """Reference messages (batches of consecutive steps) by step; the caller holds the inbox's lock to read."""

    def __init__(self, inbox: Inbox, drops: Drops):
        self.inbox, self.drops = inbox, drops
        self.by_step: dict[int, msg.ReferenceState] = {}
        self.floor = 0

    def offer(self, payload: bytes) -> None:
        batch = decoded(msg.ReferenceBatch.decode, payload, self.drops)
        if batch is None:
            return
        with self.inbox:
            for m in batch.states():
                if m.step >= self.floor:
                    self.by_step[m.step] = m
            self.inbox.arrived()

    def take(self, step: int) -> msg.ReferenceState:
        """Lockstep: the reference of `step`, which is in; earlier ones go (caller holds the lock)."""
        self.floor = step + 1
        return self.by_step.pop(step)

    def at(self, step: int) -> msg.ReferenceState | None:
        """Realtime: the reference for `step`, or the newest one before it (zero-order hold); older ones go."""
        by_step = self.by_step
        m = by_step.get(step)
        if m is not None:
            while self.floor < step:
                by_step.pop(self.floor, None)
                self.floor += 1
            return m
        for s in range(step - 1, self.floor - 1, -1):
            if s in by_step:
                return by_step[s]
        return None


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
