"""How a robot's step waits for its inputs: one declared interface (`StepSync`), one object per mode.

A sync is given what it needs (`Inputs`: the stores, how to fetch a missing message again, how to tell the run is
over, how long to wait), never the agent, so a test drives it with stores it fills by hand and no zenoh session.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

from agents.defaults import (
    AGE_BIN_S,
    AGE_BINS,
    FREEZE_JUMP_S,
    FRESH_SEED_WAIT_S,
    OWN_HISTORY_STEPS,
    PULL_AFTER_S,
    REALTIME_POLL_S,
    REFERENCE_PULL_STEPS,
    REPULL_EVERY_S,
    STEP_POLL_S,
)
from agents.kinds import Mode
from agents.robot.inbox import Inbox, NeighbourStore, ReferenceStore
from agents.runtime.errors import RunAborted
from swarm.law import ZHAT1
from swarm.wire import messages as msg

Values = list[list[float]]


@dataclass
class Inputs:
    """What a step sync reads and may ask for: the robot's stores (`reference` None for an uninformed robot),
    `pull_neighbour(robot_id, lo, hi)` and `pull_reference(lo, hi)` to fetch steps [lo, hi) again, `check()`,
    which holds while no launcher leads (returning the seconds held) and raises RunAborted once the launcher is
    gone, and `give_up_s`, how long any one wait may last (the time held not counted)."""

    inbox: Inbox
    neighbours: NeighbourStore
    reference: ReferenceStore | None
    pull_neighbour: Callable[[int, int, int], None]
    pull_reference: Callable[[int, int], None]
    check: Callable[[], float]
    give_up_s: float


class StepSync(ABC):
    """The step loop calls, for each step k: `before(k, own_zhat1)`, then either `idle(k)` (out of the team) or
    `gather(k, ids, own_zhat1)` for its neighbours' inputs, then `after(k)`. A joiner reads its seed with
    `seed_values`. `late_steps`, `age_hist` and `pulls` are what the robot reports."""

    mode: Mode
    late_steps = 0
    pulls = 0

    def __init__(self, inputs: Inputs):
        self.inputs = inputs
        self.age_hist: list[int] = []

    def behind(self, k: int) -> int | None:
        """The step to jump to instead of step k, if the robot has fallen out of its mode's pace (None: step k)."""
        return None

    def rejoined(self, k: int, ids: list[int], *, after: int) -> int:
        """The robot jumped to step k, from step `after`, with estimates taken from neighbours `ids` (what it
        remembers of its own is void); returns the step to run now."""
        return k

    def before(self, k: int, own_zhat1: float) -> None:
        """Just before step k."""

    def after(self, k: int) -> None:
        """Just after step k."""

    def idle(self, k: int) -> None:
        """Step k, with the robot out of the team."""

    @abstractmethod
    def gather(self, k: int, ids: list[int], own_zhat1: float) -> tuple[Values, msg.ReferenceState | None]:
        """Step k's inputs from neighbours `ids` (in that order) and the reference (None if uninformed)."""

    def sense_window(self, k: int) -> float | None:
        """Realtime: how long from now step k's sensed poses may still be waited for ([communication]'s robots
        take their neighbours' values from them: the same receive window as `gather`'s); lockstep: None (they
        are waited for, all of them)."""
        return None

    def held(self, k: int, picked: list[tuple[int, list[float]]], own_zhat1: float) -> Values:
        """The values of step k's neighbours from (the step each was sent at, its values): as they are in
        lockstep (all of step k)."""
        return [q for _, q in picked]

    @abstractmethod
    def seed_values(self, k: int, ids: list[int], *, fresh: bool = False) -> Values:
        """What a robot joining at step k seeds its estimates from; `fresh`: messages of step k or later wanted
        (a robot coming back from a freeze, whose inbox holds what was sent before it)."""

    @abstractmethod
    def elapsed(self, first_step: int, started: float) -> float:
        """The loop's time so far, started at perf_counter() `started`."""


class Lockstep(StepSync):
    """Step k + 1 starts only when the step-k messages of every step-k neighbour (and the reference, for an
    informed robot) are in. A message still missing after PULL_AFTER_S is fetched from its sender's queryable
    (a put right after a remote declare can be lost), and at once while a restarted robot re-runs steps the swarm
    has already done (before `catch_up_until`, fetching up to `keep_sent` steps at once). Out of the team, a robot
    keeps pace with it (`wait_team(step)`). The result is `swarm simulate`'s, bit for bit."""

    mode = Mode.LOCKSTEP

    def __init__(self, inputs: Inputs, *, catch_up_until: int, keep_sent: int, idle_lag_steps: int,
                 wait_team: Callable[[int], None]):
        super().__init__(inputs)
        self.catch_up_until, self.keep_sent = catch_up_until, keep_sent
        self.idle_lag_steps, self.wait_team = idle_lag_steps, wait_team
        inputs.neighbours.keep_by_step(True)

    def idle(self, k: int) -> None:
        """Out of the team, a robot keeps pace with it instead of running ahead (its plan requests would push
        live changes and joins far into the future)."""
        self.wait_team(k - self.idle_lag_steps)

    def seed_values(self, k: int, ids: list[int], *, fresh: bool = False) -> Values:
        return self._wait(k, ids, consume=False, reference=False)[0]

    def gather(self, k: int, ids: list[int], own_zhat1: float = 0.0) -> tuple[Values, msg.ReferenceState | None]:
        return self._wait(k, ids, consume=True, reference=True)

    def elapsed(self, first_step: int, started: float) -> float:
        return time.perf_counter() - started

    def _wait(self, k: int, ids: list[int], *, consume: bool,
              reference: bool) -> tuple[Values, msg.ReferenceState | None]:
        """The step-k messages of `ids` (and the reference's, if informed and asked); with consume=False they
        stay for the step's own gather (a joiner first reads its seed). In lockstep no membership change reaches
        into a plan already handed out (agents.launcher.absent), so what a step waits for does not change under
        it. Fetches what is missing (see the class), and ends the run after `give_up_s`: a loop of waits and
        fetches, so longer than a screen."""
        inp = self.inputs
        nb, inbox = inp.neighbours, inp.inbox
        ref = inp.reference if reference else None
        started = time.monotonic()
        pulled_at = None
        catching_up = k < self.catch_up_until
        while True:
            waited = time.monotonic() - started
            first = PULL_AFTER_S - waited if waited < PULL_AFTER_S and not catching_up else 0.0
            got = nb.wait_step(k, ids, first, reference=ref, consume=consume)
            if got is not None:
                return got
            if first > 0:
                continue  # the first wait is over: fetch what is missing
            if waited > inp.give_up_s:
                missing = nb.missing(k, ids)
                what = [f"robot {', '.join(map(str, missing))}"] if missing else []
                what += ["the reference"] if ref is not None and not ref.has(k) else []
                raise RunAborted(f"no step-{k} message from {' and '.join(what)} within {inp.give_up_s:g} s")
            started += inp.check()  # the time held (no launcher) does not count
            if pulled_at is None or time.monotonic() - pulled_at > REPULL_EVERY_S:
                hi = max(k + 1, min(self.catch_up_until + 1, k + self.keep_sent)) if catching_up else k + 1
                for i in nb.missing(k, ids):
                    self.pulls += 1
                    inp.pull_neighbour(i, k, hi)
                if ref is not None and not ref.has(k):
                    inp.pull_reference(k, k + REFERENCE_PULL_STEPS)
                pulled_at = time.monotonic()
                catching_up = False  # what could be fetched in one go has been: wait for the rest as usual
                continue
            inbox.wait(STEP_POLL_S)


class Realtime(StepSync):
    """Each robot steps at the wall-clock rate 1/dt, with the latest data of each neighbour (zero-order hold).

    Step k's messages get until `receive_window` of a step after the tick (or after now, if the step is late) to
    arrive; a neighbour whose step-k message is not in by then is used from its newest earlier message, step s.
    Its zhat1, which ramps with the reference (zhat1 follows theta0 = omega0 t), is shifted by how much this
    robot's own zhat1 moved since s, so that the law sees their disagreement at one instant instead of a ramp
    times the age (a uniform delay of 1 step left 0.14 m of centroid error in the paper scenario, 0.03 m with the
    shift). The sliding variables (zeta1, zhat2) are held as they are: shifting them too freezes their chattering
    and turns a stalled neighbour into a drift (a 20-step stall then cost 0.4 m instead of nothing). Blocks
    longer only for a neighbour (or the reference) never heard from yet.

    `clock` is the wall clock (seconds since the epoch, as `start_wall_s`), `sleep` its wait; a test may give
    its own."""

    mode = Mode.REALTIME

    def __init__(self, inputs: Inputs, *, start_wall_s: float, dt: float, receive_window: float, resumed: bool = False,
                 clock: Callable[[], float] = time.time, sleep: Callable[[float], None] = time.sleep):
        super().__init__(inputs)
        self.wall0, self.dt, self.resumed = start_wall_s, dt, resumed
        self.window_s = receive_window * dt
        self.clock, self.sleep = clock, sleep
        self.own_history: dict[int, float] = {}  # own zhat1 by step
        self._last_look: float | None = None  # when the loop last asked `behind`, at the start of a step
        self.age_hist = [0] * AGE_BINS
        inputs.neighbours.keep_by_step(False)

    def tick(self, k: int) -> float:
        """The wall-clock time at which step k starts."""
        return self.wall0 + k * self.dt

    def now_step(self) -> int:
        """The step whose tick the wall clock has passed last."""
        return int((self.clock() - self.wall0) / self.dt + 1e-9)  # a tick just reached counts, whatever the rounding

    def behind(self, k: int) -> int | None:
        """The current step, which the robot jumps to, when it is behind step k's tick: by a period or more at a
        restarted robot's first step (the run went on without it); by more than FREEZE_JUMP_S after a pause of
        that long (its process was frozen). Shorter pauses (a machine's stall) are caught up step by step, and so
        is a robot that falls behind little by little on a machine too slow for the rate: it keeps stepping, as
        it always has."""
        now, last = self.clock(), self._last_look
        self._last_look = now
        if last is None and self.resumed:
            limit = self.dt
        elif last is None or now - last > FREEZE_JUMP_S + self.dt:  # a step lasts a period at most: a pause
            limit = FREEZE_JUMP_S
        else:
            return None
        if now - self.tick(k) < limit:
            return None
        return max(k + 1, self.now_step())

    def rejoined(self, k: int, ids: list[int], *, after: int) -> int:
        """Its own zhat1 history is void. The step to run: the wall clock's (the jump's work took time), or, if
        its neighbours are behind that (a machine too slow for the rate), the one after their newest; never back
        to or before `after`, the step it stood still from."""
        self.own_history.clear()
        self._last_look = self.clock()  # the jump's own work is no pause
        step = self.now_step()
        nb = self.inputs.neighbours
        heard = [s for s in map(nb.newest_step, ids) if s is not None]
        if heard:
            step = min(step, max(heard) + 1)
        return max(after + 1, step)

    def before(self, k: int, own_zhat1: float) -> None:
        lag = self.tick(k) - self.clock()
        if lag > 0:
            self.sleep(lag)
        self.own_history[k] = own_zhat1
        self.own_history.pop(k - OWN_HISTORY_STEPS, None)

    def after(self, k: int) -> None:
        if self.clock() > self.tick(k + 1):
            self.late_steps += 1

    def elapsed(self, first_step: int, started: float) -> float:
        """From the tick of its first step (the start's lead time is not stepping)."""
        return self.clock() - self.tick(first_step)

    def seed_values(self, k: int, ids: list[int], *, fresh: bool = False) -> Values:
        """A joiner's seed in realtime: its neighbours' newest messages (it does not wait for step k's). `fresh`:
        for up to FRESH_SEED_WAIT_S, each neighbour's newest must be within FREEZE_JUMP_S of step k, so that a
        robot that thaws does not seed from what it received before its freeze."""
        inp = self.inputs
        nb = inp.neighbours
        deadline = time.monotonic() + inp.give_up_s
        fresh_until = time.monotonic() + (FRESH_SEED_WAIT_S if fresh else 0.0)
        recent_steps = int(FREEZE_JUMP_S / self.dt)

        def ready() -> bool:
            if nb.unheard(ids):
                return False
            return time.monotonic() > fresh_until or all(nb.newest_step(i) >= k - recent_steps for i in ids)

        while not ready():
            if time.monotonic() > deadline:
                raise RunAborted(f"nothing from robot {', '.join(map(str, ids))} to join with")
            inp.inbox.wait(REALTIME_POLL_S)
        return [nb.newest_values(i) for i in ids]

    def gather(self, k: int, ids: list[int], own_zhat1: float) -> tuple[Values, msg.ReferenceState | None]:
        picked, ref = self._wait(k, ids)
        values = self.held(k, picked, own_zhat1)
        if ref is not None:
            self._count_age(k - ref.step)
        return values, ref

    def sense_window(self, k: int) -> float:
        return max(self.tick(k), self.clock()) + self.window_s - self.clock()

    def held(self, k: int, picked: list[tuple[int, list[float]]], own_zhat1: float) -> Values:
        """Each neighbour's values, counted by age; one older than step k with its zhat1 shifted by how much this
        robot's own moved since (see the class)."""
        values = []
        for step_i, q in picked:
            self._count_age(k - step_i)
            own_then = self.own_history.get(step_i) if step_i < k else None
            if own_then is not None:
                q = list(q)
                q[ZHAT1] += own_zhat1 - own_then
            values.append(q)
        return values

    def _wait(self, k: int, ids: list[int]) -> tuple[list[tuple[int, list[float]]], msg.ReferenceState | None]:
        """Until step k's inputs are in or the receive window is over, from the tick (or from now when this step
        is late: after a stall of the machine everyone catches up, and the window keeps the catching up in step
        instead of racing ahead on old data)."""
        inp = self.inputs
        tick_s = self.tick(k)
        deadline = max(tick_s, self.clock()) + self.window_s
        nb, ref_store = inp.neighbours, inp.reference
        fresh = partial(self._fresh, k, ids)
        while True:
            missing, all_in, picked = nb.look(k, ids)
            ref = ref_store.at(k) if ref_store is not None else None
            if not missing and (ref_store is None or ref is not None):
                left = deadline - self.clock()
                if left <= 0 or (all_in and (ref_store is None or ref_store.has(k))):
                    return picked, ref
                inp.inbox.wait(left, until=fresh)
                continue
            if self.clock() - tick_s > inp.give_up_s:
                what = f"robot {', '.join(map(str, missing))}" if missing else "the reference"
                raise RunAborted(f"nothing from {what} within {inp.give_up_s:g} s (step {k})")
            inp.inbox.wait(REALTIME_POLL_S, until=partial(self._heard, k, ids))
            tick_s += inp.check()  # the time held (no launcher) does not count

    def _heard(self, k: int, ids: list[int]) -> bool:
        """Every one of `ids` has been heard, and the reference for step k (or before it), for an informed robot."""
        ref = self.inputs.reference
        return not self.inputs.neighbours.unheard(ids) and (ref is None or ref.at(k) is not None)

    def _fresh(self, k: int, ids: list[int]) -> bool:
        """Every step-k message is in, or will not come (its sender has sent a later step already: a robot running
        behind, or restarted, does not wait for what was sent before it subscribed), and the reference of step k
        for an informed robot."""
        ref = self.inputs.reference
        return self.inputs.neighbours.fresh(k, ids) and (ref is None or ref.has(k))

    def _count_age(self, steps: int) -> None:
        """One more datum used `steps` old, in the age histogram (simulated time)."""
        self.age_hist[min(AGE_BINS - 1, int(max(0, steps) * self.dt / AGE_BIN_S))] += 1
