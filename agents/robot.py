"""`swarm agent`: one robot as its own OS process.

It knows its own state, its pattern offset and gains (from the scenario), and what its current neighbours publish;
only an informed robot hears the reference. Its neighbour sets come epoch by epoch from the topology manager, and
it declares and undeclares zenoh subscribers to match. Each step it publishes its state, gathers its neighbours'
messages, and evaluates the simulator's own law body for itself (`swarm.law.law_step_one`: the same code as
`law_step`, on Python floats; the tests check that the two agree bit for bit). What it drives is its plant
(`agents.plant`): its own simulated unicycle, or a ROS 2 robot whose odometry gives the pose and whose cmd_vel
takes the command.

How a step waits for its inputs is chosen once, as an object: `Lockstep` (every step-k input, fetched again from
its sender if it went missing) or `Realtime` (the wall-clock rate, late data held). A robot is written to be
restarted: it resumes from where the launcher says the run stands (`swarm.messages.Resume`), re-reading from its
neighbours and the reference whatever it must to redo the steps it lost.

This module must stay light: no viewer, plotting or CLI imports (a robot process stays under 50 MB).
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import replace
from functools import partial

import zenoh

from agents.defaults import (CHECKPOINT_MAX_STEPS, KEEP_SAMPLES, PULL_AFTER_S, QUERY_TIMEOUT_S, RECEIVE_WINDOW,
                             REPULL_EVERY_S, keep_sent_steps)
from agents.plant import PlantSpec, make_plant
from agents.process import Context, Role, RunAborted, Start, replies, run_role
from swarm import messages as msg
from swarm.keys import Keys, range_selector, step_range
from swarm.law import N_EXCHANGED, THETA, X, Y, ZHAT1, ZHAT3, initial_state, law_step_one
from swarm.membership import SEEDED_ROWS, seed
from swarm.planner import Epoch

LOOKAHEAD_STEPS = 200  # subscribe to a coming neighbour this many steps before the switch
PREFETCH_STEPS = 500  # ask the topology manager for more plan this many steps before it runs out
AGE_BIN_S = 1e-4
RECENT_STEPS = 256  # realtime: messages kept per neighbour, so a robot that fell behind still finds step k
OWN_HISTORY_STEPS = 2000  # realtime: own zhat1 kept, for the zero-order-hold shift
AGE_BINS = 10_000
REFERENCE_PULL_STEPS = 500  # steps of reference asked for at once when some are missing


def peak_rss_mb() -> float:
    """Peak resident memory of this process image (VmHWM). Not getrusage's ru_maxrss: Linux carries that over
    from the parent across fork and exec, so a child of a big launcher would report the launcher's size."""
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


class Inbox:
    """The lock of what a robot receives (its neighbours' messages, the reference) and the wake-up of its step
    loop, the one thread that waits on it. While the loop waits for a step's inputs it names them (`until`): a
    message then wakes it only when they are all in, not once per message (each wake-up is a switch of threads,
    the largest cost of a step at 1 kHz). Without `until`, every message wakes it."""

    def __init__(self):
        self.cond = threading.Condition()
        self.until = None

    def __enter__(self):
        return self.cond.__enter__()

    def __exit__(self, *exc):
        return self.cond.__exit__(*exc)

    def arrived(self) -> None:
        """A message is in (caller holds the lock)."""
        if self.until is None or self.until():
            self.cond.notify_all()

    def wait(self, timeout: float | None, until=None) -> None:
        """Wait (caller holds the lock) up to `timeout`, woken early only once `until()` holds, if given."""
        self.until = until
        try:
            self.cond.wait(timeout)
        finally:
            self.until = None


class Neighbours:
    """The zenoh subscribers of one robot and the messages they deliver: keyed by step (lockstep), the last
    RECENT_STEPS of each neighbour (realtime), and the newest message of each (what a restarted neighbour asks
    back).

    Every subscriber of the robot's processes is a plain callable, so zenoh-python runs it on a Python thread of
    the subscriber's own, fed from zenoh's network thread through a channel. Run directly on the network thread
    (`Callback(..., indirect=False)`), each message costs that thread a Python thread state and the GIL: a bare
    5-process exchange took 175 us of CPU per process-step that way and 130 us with callback threads
    (`python -m swarm.benchmarks.exchange --delivery both`), and a lockstep swarm went from 0.79-0.82 of the
    direct-callback exchange to 0.93-0.97 (`swarm.benchmarks.lockstep_speed`)."""

    def __init__(self, session: zenoh.Session, keys: Keys, cond: Inbox):
        self.session, self.keys = session, keys
        self.subs: dict[int, zenoh.Subscriber] = {}
        self.cond = cond
        self.keep_by_step = True
        self.by_step: dict[int, dict[int, list[float]]] = {}
        self.recent: dict[int, dict[int, list[float]]] = {}
        self.newest: dict[int, tuple[int, bytes]] = {}  # robot id -> (step, payload)
        self.floor = 0  # messages of steps below this are no longer needed
        self.dropped = 0
        self.received: dict[int, list[list[int]]] = {}  # robot id -> runs [first, last] of steps heard from it

    def _on_state(self, robot_id: int, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        try:
            m = msg.decode_state(payload)
        except msg.MessageError:
            m = None
        with self.cond:
            if m is None or m.robot_id != robot_id:
                self.dropped += 1
                return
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
        self.cond.arrived()

    def pull(self, robot_id: int, lo: int, hi: int) -> None:
        """Ask robot `robot_id` again for its messages of steps [lo, hi) (those it still holds)."""
        for payload in replies(self.session, range_selector(self.keys.robot_state(robot_id), lo, hi)):
            try:
                m = msg.decode_state(payload)
            except msg.MessageError:
                continue
            if m.robot_id == robot_id and lo <= m.step < hi:
                with self.cond:
                    self.store(m, payload)

    def sync(self, wanted: set[int]) -> None:
        """Declare subscribers for robots newly wanted, undeclare those no longer wanted."""
        for rid in list(self.subs.keys() - wanted):
            self.subs.pop(rid).undeclare()
            with self.cond:
                self.recent.pop(rid, None)
                self.newest.pop(rid, None)
        for rid in sorted(wanted - self.subs.keys()):
            handler = partial(self._on_state, rid)
            self.subs[rid] = self.session.declare_subscriber(self.keys.robot_state(rid), handler)


class ReferenceInbox:
    """Reference messages (batches of consecutive steps) by step; the caller holds `cond` to read."""

    def __init__(self, session: zenoh.Session, keys: Keys, cond: Inbox):
        self.session, self.keys = session, keys
        self.cond = cond
        self.by_step: dict[int, msg.ReferenceState] = {}
        self.floor = 0
        self.dropped = 0
        self.sub = session.declare_subscriber(keys.reference_state, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        self._store(sample.payload.to_bytes())

    def _store(self, payload: bytes) -> None:
        try:
            batch = msg.decode_reference(payload)
        except msg.MessageError:
            batch = None
        with self.cond:
            if not batch:
                self.dropped += 1
                return
            for m in batch:
                if m.step >= self.floor:
                    self.by_step[m.step] = m
            self.cond.arrived()

    def pull(self, lo: int, hi: int) -> None:
        """Ask the reference again for steps [lo, hi)."""
        for payload in replies(self.session, range_selector(self.keys.reference_state, lo, hi)):
            self._store(payload)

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


class Plan:
    """The epochs this robot has been told, fetched from the topology manager ahead of need. The request for the
    next part goes out PREFETCH_STEPS before the known plan ends and is answered in the background, so the step
    loop never waits for the manager unless the answer is late; an answer that does not come (the manager is
    restarting, the router is back from a restart) is asked for again until `timeout_s`."""

    def __init__(self, session: zenoh.Session, keys: Keys, robot_id: int, steps: int, timeout_s: float,
                 check=lambda: None):
        self.session, self.keys, self.robot_id, self.steps, self.timeout_s = session, keys, robot_id, steps, timeout_s
        self.check = check  # raises RunAborted when the run is over under this robot (the launcher went away)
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

    def _request(self, from_step: int) -> None:
        done = threading.Event()
        self._in_flight, self._asked_from = done, from_step

        def on_reply(reply: zenoh.Reply) -> None:
            with self._lock:
                if reply.ok is not None:
                    try:
                        rid, epochs = msg.decode_plan(reply.ok.payload.to_bytes())
                    except msg.MessageError as exc:
                        self._error = f"malformed plan: {exc}"
                        return
                    if rid == self.robot_id and epochs:
                        self._arrived = epochs
                elif reply.err is not None:
                    self._error = f"topology manager refused the plan: {reply.err.payload.to_string()}"

        selector = f"{self.keys.topology_plan(self.robot_id)}?from={from_step}"
        self.session.get(selector, zenoh.handlers.Callback(on_reply, done.set), timeout=QUERY_TIMEOUT_S)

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
                return
            self.check()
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


class TeamProgress:
    """The step the team has reached, as the launcher publishes it (a robot out of the team keeps pace)."""

    def __init__(self, session: zenoh.Session, keys: Keys):
        self.cond = threading.Condition()
        self.step = -1
        self.sub = session.declare_subscriber(keys.supervisor_progress, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        try:
            step = msg.decode_progress(sample.payload.to_bytes())
        except msg.MessageError:
            return
        with self.cond:
            if step > self.step:
                self.step = step
                self.cond.notify_all()

    def wait_for(self, step: int, agent: RobotAgent) -> None:
        deadline = time.monotonic() + agent.give_up_s
        with self.cond:
            while self.step < step:
                if time.monotonic() > deadline:
                    raise RunAborted(f"the team did not reach step {step} within {agent.give_up_s:g} s")
                self.cond.wait(0.2)
                if agent.presence.launcher_gone():
                    raise RunAborted("the launcher went away")


# ---- how a step waits for its inputs: one object per mode ------------------------------------------------------


class Lockstep:
    """Step k + 1 starts only when the step-k messages of every step-k neighbour (and the reference, for an
    informed robot) are in. A message still missing after PULL_AFTER_S is fetched from its sender's queryable
    (a put right after a remote declare can be lost), and at once while a restarted robot re-runs steps the swarm
    has already done (`agent.catch_up_until`). The result is `swarm simulate`'s, bit for bit."""

    mode = "lockstep"

    def __init__(self, agent: RobotAgent):
        self.agent = agent
        agent.neighbours.keep_by_step = True

    def first_step(self, resume_step: int) -> int:
        return resume_step

    def before(self, k: int) -> None:
        pass

    def idle(self, k: int) -> None:
        """Out of the team, a robot keeps pace with it instead of running ahead (its plan requests would push
        live changes and joins far into the future)."""
        self.agent.progress.wait_for(k - 2 * self.agent.record_every, self.agent)

    def after(self, k: int) -> None:
        pass

    def seed_values(self, k: int, ids: list[int]) -> list[list[float]]:
        return self.gather(k, ids, consume=False, reference=False)[0]

    @staticmethod
    def elapsed(first_step: int, started: float) -> float:
        """The loop's time so far: from its start."""
        return time.perf_counter() - started

    def _complete(self, k: int, ids: list[int], ref: ReferenceInbox | None) -> bool:
        """Step k's inputs are all in (caller holds the lock)."""
        got = self.agent.neighbours.by_step.get(k)
        return (got is not None and all(i in got for i in ids)) and (ref is None or k in ref.by_step)

    def gather(self, k: int, ids: list[int], *, consume: bool = True,
               reference: bool = True) -> tuple[list[list[float]], msg.ReferenceState | None]:
        """The step-k messages of `ids` (and the reference's, if informed and asked); with consume=False they
        stay for the step's own gather (a joiner first reads its seed). In lockstep no membership change reaches
        into a plan already handed out (agents.absent), so what a step waits for does not change under it."""
        a = self.agent
        nb = a.neighbours
        ref = a.reference if reference else None
        started = time.monotonic()
        pulled_at = None
        catching_up = k < a.catch_up_until
        while True:
            with nb.cond:
                got = nb.by_step.get(k, {})
                missing = [i for i in ids if i not in got]
                ref_missing = ref is not None and k not in ref.by_step
                if not missing and not ref_missing:
                    values = [got[i] for i in ids]
                    if not consume:
                        return values, None
                    nb.floor = k + 1  # later duplicates of step k are ignored
                    nb.by_step.pop(k, None)
                    return values, (ref.take(k) if ref is not None else None)
                waited = time.monotonic() - started
                if waited < PULL_AFTER_S and not catching_up:
                    nb.cond.wait(PULL_AFTER_S - waited, until=partial(self._complete, k, ids, ref))
                    continue
            if waited > a.give_up_s:
                what = [f"robot {', '.join(map(str, missing))}"] if missing else []
                what += ["the reference"] if ref_missing else []
                raise RunAborted(f"no step-{k} message from {' and '.join(what)} within {a.give_up_s:g} s")
            a.check_launcher()
            if pulled_at is None or time.monotonic() - pulled_at > REPULL_EVERY_S:
                hi = max(k + 1, min(a.catch_up_until + 1, k + a.keep_sent)) if catching_up else k + 1
                for i in missing:
                    a.pulls += 1
                    nb.pull(i, k, hi)
                if ref_missing:
                    ref.pull(k, k + REFERENCE_PULL_STEPS)
                pulled_at = time.monotonic()
                catching_up = False  # what could be fetched in one go has been: wait for the rest as usual
                continue
            with nb.cond:
                nb.cond.wait(0.2)


class Realtime:
    """Each robot steps at the wall-clock rate 1/dt, with the latest data of each neighbour (zero-order hold).

    Step k's messages get until `receive_window` of a step after the tick (or after now, if the step is late) to
    arrive; a neighbour whose step-k message is not in by then is used from its newest earlier message, step s.
    Its zhat1, which ramps with the reference (zhat1 follows theta0 = omega0 t), is shifted by how much this
    robot's own zhat1 moved since s, so that the law sees their disagreement at one instant instead of a ramp
    times the age (a uniform delay of 1 step left 0.14 m of centroid error in the paper scenario, 0.03 m with the
    shift). The sliding variables (zeta1, zhat2) are held as they are: shifting them too freezes their chattering
    and turns a stalled neighbour into a drift (a 20-step stall then cost 0.4 m instead of nothing). Blocks
    longer only for a neighbour (or the reference) never heard from yet."""

    mode = "realtime"

    def __init__(self, agent: RobotAgent, start_wall_s: float, receive_window: float):
        self.agent = agent
        self.wall0 = start_wall_s
        self.dt = agent.scn.dt
        self.window_s = receive_window * agent.scn.dt
        self.own_history: dict[int, float] = {}  # own zhat1 by step
        self.late_steps = 0
        self.age_hist = [0] * AGE_BINS
        with agent.neighbours.cond:
            agent.neighbours.keep_by_step = False
            agent.neighbours.by_step.clear()

    def first_step(self, resume_step: int) -> int:
        """A restarted robot rejoins at the current wall-clock step (the run went on without it)."""
        if not self.agent.resumed:
            return resume_step
        return max(resume_step, int((time.time() - self.wall0) / self.dt) + 1)

    def before(self, k: int) -> None:
        lag = self.wall0 + k * self.dt - time.time()
        if lag > 0:
            time.sleep(lag)
        self.own_history[k] = self.agent.state[ZHAT1]
        self.own_history.pop(k - OWN_HISTORY_STEPS, None)

    def after(self, k: int) -> None:
        if time.time() > self.wall0 + (k + 1) * self.dt:
            self.late_steps += 1

    def idle(self, k: int) -> None:
        pass  # the wall clock paces it

    def elapsed(self, first_step: int, started: float) -> float:
        """The loop's time so far: from the tick of its first step (the start's lead time is not stepping)."""
        return time.time() - (self.wall0 + first_step * self.dt)

    def seed_values(self, k: int, ids: list[int]) -> list[list[float]]:
        """A joiner's seed in realtime: its neighbours' newest messages (it does not wait for step k's)."""
        nb = self.agent.neighbours
        deadline = time.time() + self.agent.give_up_s
        with nb.cond:
            while any(not nb.recent.get(i) for i in ids):
                if time.time() > deadline:
                    raise RunAborted(f"nothing from robot {', '.join(map(str, ids))} to join with")
                nb.cond.wait(0.05)
            return [nb.recent[i][max(nb.recent[i])] for i in ids]

    def gather(self, k: int, ids: list[int]) -> tuple[list[list[float]], msg.ReferenceState | None]:
        a = self.agent
        tick_s = self.wall0 + k * self.dt
        # from the tick, or from now when this step is late (after a stall of the machine everyone catches up,
        # and the window keeps the catching up in step instead of racing ahead on old data)
        deadline = max(tick_s, time.time()) + self.window_s
        nb, ref_inbox = a.neighbours, a.reference
        with nb.cond:
            while True:
                missing = [i for i in ids if not nb.recent.get(i)]
                ref = ref_inbox.at(k) if ref_inbox is not None else None
                if not missing and (ref_inbox is None or ref is not None):
                    fresh = self._fresh(k, ids)
                    left = deadline - time.time()
                    if fresh or left <= 0:
                        picked = [self._pick(nb, i, k) for i in ids]
                        break
                    nb.cond.wait(left, until=partial(self._fresh, k, ids))
                    continue
                if time.time() - tick_s > a.give_up_s:
                    what = f"robot {', '.join(map(str, missing))}" if missing else "the reference"
                    raise RunAborted(f"nothing from {what} within {a.give_up_s:g} s (step {k})")
                nb.cond.wait(0.05)
                if a.presence.launcher_gone():
                    raise RunAborted("the launcher went away")
        own_now = a.state[ZHAT1]
        values = []
        for step_i, q in picked:
            self._count_age(k - step_i)
            own_then = self.own_history.get(step_i) if step_i < k else None
            if own_then is not None:
                q = list(q)
                q[ZHAT1] += own_now - own_then
            values.append(q)
        if ref is not None:
            self._count_age(k - ref.step)
        return values, ref

    def _fresh(self, k: int, ids: list[int]) -> bool:
        """Every step-k message is in, and the reference of step k for an informed robot (caller holds the lock)."""
        recent, ref = self.agent.neighbours.recent, self.agent.reference
        return all(k in recent.get(i, ()) for i in ids) and (ref is None or k in ref.by_step)

    def _count_age(self, steps: int) -> None:
        """One more datum used `steps` old, in the age histogram (simulated time)."""
        self.age_hist[min(AGE_BINS - 1, int(max(0, steps) * self.dt / AGE_BIN_S))] += 1

    @staticmethod
    def _pick(nb: Neighbours, robot_id: int, k: int) -> tuple[int, list[float]]:
        """The message of step k if in, else the newest earlier one, else the newest there is (caller holds the
        lock)."""
        recent = nb.recent[robot_id]
        if k in recent:
            return k, recent[k]
        for s in range(k - 1, k - RECENT_STEPS, -1):
            if s in recent:
                return s, recent[s]
        s = max(recent)
        return s, recent[s]


# ---- the robot -------------------------------------------------------------------------------------------------


class RobotAgent(Role):
    def __init__(self, ctx: Context, robot_id: int, *, receive_window: float = RECEIVE_WINDOW,
                 plant: PlantSpec = PlantSpec()):
        scn, keys, session = ctx.scn, ctx.keys, ctx.session
        if robot_id not in scn.index_of:
            raise RunAborted(f"--robot-id: {robot_id} is not a robot of scenario {scn.name!r} (ids: "
                             f"{', '.join(map(str, scn.robot_ids[:20]))}{', ...' if len(scn.robots) > 20 else ''})")
        self.name, self.token_key = f"robot {robot_id}", keys.alive("robot", robot_id)
        self.session, self.keys, self.scn, self.robot_id = session, keys, scn, robot_id
        self.presence, self.give_up_s = ctx.presence, ctx.give_up_s  # how long it waits on others (Context)
        self.receive_window = receive_window
        j = scn.index_of[robot_id]
        self.offset = tuple(float(p) for p in scn.offsets[:, j])  # the scenario's; shifted with the team (Epoch)
        self.px, self.py = self.offset
        self.informed = float(scn.informed[j])
        self.steps = scn.steps
        self.record_every = scn.record_every
        resume = ctx.resume
        self.resumed = resume.started
        self.incarnation = resume.incarnation
        self.checkpoint_step = resume.step if resume.started else 0  # the launcher's checkpoint we resume from
        self.k0 = self.checkpoint_step
        self.state: list[float] = (list(resume.state) if resume.started and resume.state is not None
                                   else initial_state(*scn.initial_poses[:, j:j + 1])[:, 0].tolist())
        # the steps a restarted robot re-runs with inputs fetched at once: up to the furthest step any robot had
        # reported, plus what its neighbours may have published since (less than a checkpoint interval and one
        # step per robot of the graph ahead of that)
        self.catch_up_until = (resume.swarm_step + self.record_every + len(scn.robots) + 1) if resume.started else 0
        self.keep_sent = keep_sent_steps(len(scn.robots), min(self.record_every, CHECKPOINT_MAX_STEPS))
        cond = Inbox()
        self.neighbours = Neighbours(session, keys, cond)
        self.reference = ReferenceInbox(session, keys, cond) if self.informed > 0 else None
        self.plan = Plan(session, keys, robot_id, self.steps, timeout_s=ctx.give_up_s,
                         check=self.check_launcher)
        self.progress = TeamProgress(session, keys)
        self.absent = resume.absent
        self.sent: dict[int, bytes] = {}
        self.samples_sent: dict[int, bytes] = {}
        self.pulls = 0
        self.first_step = self.k0
        self.sync: Lockstep | Realtime | None = None
        self._report: bytes | None = None  # once it is sent, answered again on its key (the put may be lost)
        cc = zenoh.CongestionControl.BLOCK
        self.pub_state = session.declare_publisher(keys.robot_state(robot_id), congestion_control=cc)
        self.pub_sample = session.declare_publisher(keys.robot_sample(robot_id), congestion_control=cc)
        self.queryables = [
            session.declare_queryable(keys.robot_state(robot_id), partial(self._on_range, self.sent)),
            session.declare_queryable(keys.robot_sample(robot_id), partial(self._on_range, self.samples_sent)),
            session.declare_queryable(keys.heard_by(robot_id), self._on_heard),
            session.declare_queryable(keys.robot_report(robot_id), self._on_report_query),
        ]
        self.membership = session.declare_subscriber(keys.topology_membership, self._on_membership)
        self.pub_event = session.declare_publisher(keys.robot_event(robot_id), congestion_control=cc)
        self.plant = make_plant(session, plant, robot_id=robot_id, initial=scn.robots[j].initial, dt=scn.dt,
                                say=self._say)

    def _say(self, step: int, text: str) -> None:
        """A plant's event: to the launcher (it prints it) and the viewer (its event log)."""
        self.pub_event.put(msg.encode_robot_event(self.robot_id, step, text))

    def _on_membership(self, sample: zenoh.Sample) -> None:
        try:
            change = msg.decode_membership(sample.payload.to_bytes())
        except msg.MessageError:
            return
        self.plan.revise(change.step)  # realtime: a loss reaches into the plan; looked at again next step

    # ---- what others ask of this robot ------------------------------------------------------------------------
    def _on_range(self, held: dict[int, bytes], query: zenoh.Query) -> None:
        """Messages again, for `?from=;to=`: a neighbour that missed some, or the launcher missing samples."""
        with query:
            rng = step_range(query.parameters)
            if rng is None:
                query.reply_err("expected ?from=<step>;to=<step>")
                return
            key = str(query.key_expr)
            for step in range(*rng):
                payload = held.get(step)
                if payload is not None:
                    query.reply(key, payload)

    def _on_heard(self, query: zenoh.Query) -> None:
        """The newest message this robot holds from robot <j> (a restarted robot takes its state back)."""
        with query:
            rid = self.keys.heard_robot_id(str(query.key_expr))
            with self.neighbours.cond:
                newest = self.neighbours.newest.get(rid)
            if newest is not None:
                query.reply(self.keys.heard_of(rid, self.robot_id), newest[1])

    def check_launcher(self) -> None:
        if self.presence.launcher_gone():
            raise RunAborted("the launcher went away")

    # ---- the skeleton's steps ---------------------------------------------------------------------------------
    def prepare(self) -> None:
        """Everything a robot must have before its presence token: its plan and its first subscriptions. A
        robot out of the team for good (lost) first asks the topology manager to join it again."""
        if self.absent:
            self.k0 = self.checkpoint_step = self._ask_to_join()
            self.catch_up_until = 0
        self.neighbours.floor = self.k0
        if self.reference is not None:
            self.reference.floor = self.k0
        self._follow_plan_from(self.k0)
        self.plant.wait_ready(self.give_up_s)

    def _follow_plan_from(self, k: int, now: int | None = None) -> None:
        """The plan from step k on, and the subscriptions it asks for at step `now` (default k)."""
        self.plan.fetch(k)
        wanted, self._sync_at = self.plan.wanted(k if now is None else now)
        self.neighbours.sync(wanted)

    def _ask_to_join(self) -> int:
        deadline = time.monotonic() + self.give_up_s
        while time.monotonic() < deadline:
            for reply in self.session.get(self.keys.topology_membership, timeout=QUERY_TIMEOUT_S,
                                          payload=msg.encode_membership_request(join=self.robot_id)):
                if reply.ok is not None:
                    return msg.decode_ack(reply.ok.payload.to_bytes())["from_step"]
                if reply.err is not None:
                    raise RunAborted(f"cannot join: {reply.err.payload.to_string()}")
        raise RunAborted(f"no topology manager answered on {self.keys.topology_membership}")

    def _rejoin_state(self) -> None:
        """Realtime restart: take the newest state any neighbour heard from this robot, if it is newer than the
        launcher's checkpoint (the neighbours have been holding that message meanwhile)."""
        best = None
        for payload in replies(self.session, self.keys.heard_of(self.robot_id)):
            try:
                m = msg.decode_state(payload)
            except msg.MessageError:
                continue
            if m.robot_id == self.robot_id and m.step > self.k0 and (best is None or m.step > best.step):
                best = m
        if best is not None:
            self.k0, self.state = best.step, best.full_state()

    def run(self, start: Start) -> None:
        """Steps from where this robot starts (0, or where it resumes) to the end, in the launcher's mode."""
        if start.mode == "lockstep" and self.plant.kind != "sim":
            raise RunAborted(f"--plant {self.plant.kind}: a real robot runs in real time, and this run is in "
                             f"lockstep (start it with swarm run --mode realtime)")
        self.sync = sync = (Lockstep(self) if start.mode == "lockstep"
                            else Realtime(self, start.wall_s, self.receive_window))
        if self.resumed and not self.absent and start.mode == "realtime":
            self._rejoin_state()
        k = self.first_step = sync.first_step(self.k0)
        if k > self.k0:  # realtime rejoin: the robot stood still while it was down
            self._publish_gap_samples(self.checkpoint_step, k)
            self._follow_plan_from(k)
            if self.reference is not None:
                self.reference.pull(k, k + REFERENCE_PULL_STEPS)
        gains, dt = self.scn.gains, self.scn.dt
        self._epoch = None
        self._started = time.perf_counter()
        for k in range(k, self.steps):
            sync.before(k)
            revised = self.plan.take_revision()
            if revised is not None and revised < self.plan.until:  # realtime: a loss reached into the plan
                self._follow_plan_from(max(k, revised), k)
                self._epoch = None
            if self.plan.ensure(k) or k >= self._sync_at:
                wanted, self._sync_at = self.plan.wanted(k)
                self.neighbours.sync(wanted)
            epoch = self._epoch_at(k)
            if not epoch.active:  # out of the team: frozen where it left, no messages
                self.plant.hold()
                sync.idle(k)
                if self._is_checkpoint(k):
                    self._publish_sample(k, self.state, (0.0, 0.0), active=False)
                continue
            if epoch.seed is not None and k == epoch.start:  # it joins: estimates from its neighbours'
                self.state[:SEEDED_ROWS] = seed(sync.seed_values(k, list(epoch.seed)) if epoch.seed else [])
            fresh = self.plant.measure(self.state, k)  # a ROS 2 robot's pose replaces the integrated one
            self._publish_state(k)
            values, ref = sync.gather(k, self._ids)
            if ref is None:
                theta0 = omega0 = z20 = 0.0
            else:
                theta0, omega0, z20 = ref.q0[2], ref.u0[1], ref.z20
                if ref.step != k:  # realtime, the preview ran out: carry theta0 on with omega0
                    theta0 += (k - ref.step) * dt * omega0
            before = self.state
            self.state, v, w = law_step_one(before, values, self._weights, self.informed, theta0, omega0, z20,
                                            self.px, self.py, gains, dt, self.scn.limits)
            if fresh:
                self.plant.command(v, w)
            else:  # stale pose: the robot stands still where it was last seen
                self.plant.hold()
                v = w = 0.0
                self.state[X:THETA + 1] = before[X:THETA + 1]
            if self._is_checkpoint(k):
                self._publish_sample(k, before, (v, w))
            sync.after(k)
        self.plant.stop()
        self._publish_sample(self.steps, self.state, (0.0, 0.0))
        self.wall_s = sync.elapsed(self.first_step, self._started)

    def _epoch_at(self, k: int) -> Epoch:
        """This robot's part at step k (cached for the epoch): neighbours, weights, pattern offset in use."""
        e = self._epoch
        if e is None or not e.start <= k < e.end:
            e = self._epoch = self.plan.epoch_at(k)
            self._ids = [i for i, _ in e.neighbours]
            self._weights = [w for _, w in e.neighbours]
            self.px, self.py = self.offset[0] - e.shift[0], self.offset[1] - e.shift[1]
        return e

    def _is_checkpoint(self, k: int) -> bool:
        return k % self.record_every == 0 or k % CHECKPOINT_MAX_STEPS == 0

    def _publish_state(self, k: int) -> None:
        s = self.state
        payload = msg.encode_state(self.robot_id, k, s[:N_EXCHANGED], (s[X], s[Y], s[THETA]), s[ZHAT3])
        self.sent[k] = payload
        self.sent.pop(k - self.keep_sent, None)
        self.pub_state.put(payload)

    def _publish_sample(self, k: int, state: list[float], command, active: bool = True) -> None:
        payload = msg.encode_sample(self.robot_id, k, (state[X], state[Y], state[THETA]), command,
                                    state[:ZHAT3 + 1], self.incarnation, active)
        self.samples_sent[k] = payload
        if len(self.samples_sent) > KEEP_SAMPLES:
            del self.samples_sent[next(iter(self.samples_sent))]
        self.pub_sample.put(payload)

    def _publish_gap_samples(self, after_step: int, until_step: int) -> None:
        """Checkpoint samples for the steps the robot missed while it was down: it stood where it is now."""
        for k in range(after_step + 1, min(until_step, self.steps + 1)):
            if self._is_checkpoint(k):
                self._publish_sample(k, self.state, (0.0, 0.0), active=False)

    def report(self) -> None:
        sync = self.sync
        realtime = isinstance(sync, Realtime)
        dropped = (self.neighbours.dropped + (self.reference.dropped if self.reference else 0)
                   + self.plant.dropped)  # a ROS 2 robot's malformed odometry too
        r = msg.Report(
            robot_id=self.robot_id, steps=self.steps - self.first_step, first_step=self.first_step,
            incarnation=self.incarnation, late_steps=sync.late_steps if realtime else 0, age_bin_s=AGE_BIN_S,
            age_hist=sync.age_hist if realtime else [], dropped=dropped, pulls=self.pulls,
            peak_rss_mb=peak_rss_mb(), wall_seconds=getattr(self, "wall_s", 0.0), pid=os.getpid(),
            received={str(i): runs for i, runs in self.neighbours.received.items()},
            held=len(self.neighbours.by_step) + (len(self.reference.by_step) if self.reference else 0),
            plant=self.plant.kind, stale_steps=self.plant.stale_steps,
        )
        self._report = msg.encode_report(r)
        self.session.put(self.keys.robot_report(self.robot_id), self._report,
                         congestion_control=zenoh.CongestionControl.BLOCK)

    def close(self) -> None:
        """However the process ends (the run's end, an abort, Ctrl-C, SIGTERM): a ROS 2 robot gets a zero Twist."""
        self.plant.close()

    def _on_report_query(self, query: zenoh.Query) -> None:
        """The report again, for a launcher that missed the put (the session was down when it was sent)."""
        with query:
            if self._report is not None:
                query.reply(self.keys.robot_report(self.robot_id), self._report)


def run_agent(*, endpoint: str, namespace: str, robot_id: int, step_timeout_s: float,
              receive_window: float = RECEIVE_WINDOW, zenoh_config: str | None = None,
              plant: PlantSpec = PlantSpec()) -> None:
    """The robot process: the skeleton of agents.process with a RobotAgent."""
    run_role(lambda ctx: RobotAgent(ctx, robot_id, receive_window=receive_window, plant=plant), endpoint=endpoint,
             namespace=namespace, role="robot", robot_id=robot_id, step_timeout_s=step_timeout_s,
             zenoh_config=zenoh_config)
