"""`swarm agent`: one robot as its own OS process.

It knows its own state, its pattern offset and gains (from the scenario), and what its current neighbours publish;
only an informed robot hears the reference. Its neighbour sets come epoch by epoch from the topology manager, and
it declares and undeclares zenoh subscribers to match. Each step it publishes its state, gathers its neighbours'
messages, and evaluates the simulator's own law body for itself (`swarm.law.law_step_one`: the same code as
`law_step`, on Python floats; the tests check that the two agree bit for bit).

This module must stay light: no viewer, plotting or CLI imports (a robot process stays under 50 MB).
"""

from __future__ import annotations

import os
import threading
import time
from functools import partial

import zenoh

from agents.common import Presence, RunAborted, fetch_scenario
from agents.process_cli import DEFAULT_RECEIVE_WINDOW
from swarm import messages as msg
from swarm.keys import Keys
from swarm.law import N_EXCHANGED, THETA, X, Y, ZHAT1, initial_state, law_step_one
from swarm.scenario import Scenario

LOOKAHEAD_STEPS = 200  # subscribe to a coming neighbour this many steps before the switch
PREFETCH_STEPS = 500  # ask the topology manager for more plan this many steps before it runs out
KEEP_SENT = 256  # own messages kept for neighbours that missed one
AGE_BIN_S = 1e-4
RECENT_STEPS = 256  # realtime: messages kept per neighbour, so a robot that fell behind still finds step k
OWN_HISTORY_STEPS = 2000  # realtime: own zhat1 kept, for the zero-order-hold shift
AGE_BINS = 10_000


def peak_rss_mb() -> float:
    """Peak resident memory of this process image (VmHWM). Not getrusage's ru_maxrss: Linux carries that over
    from the parent across fork and exec, so a child of a big launcher would report the launcher's size."""
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


class Neighbours:
    """The zenoh subscribers of one robot and the messages they deliver: keyed by step (lockstep), and the last
    RECENT_STEPS of each neighbour (realtime)."""

    def __init__(self, session: zenoh.Session, keys: Keys, cond: threading.Condition, by_step: bool):
        self.session, self.keys = session, keys
        self.subs: dict[int, zenoh.Subscriber] = {}
        self.cond = cond
        self.keep_by_step = by_step
        self.by_step: dict[int, dict[int, list[float]]] = {}
        self.recent: dict[int, dict[int, list[float]]] = {}  # the last RECENT_STEPS messages of each neighbour
        self.floor = 0  # messages of steps below this are no longer needed
        self.dropped = 0
        self.received: dict[int, list[list[int]]] = {}  # robot id -> runs [first, last] of steps heard from it

    def _on_state(self, robot_id: int, sample: zenoh.Sample) -> None:
        try:
            m = msg.decode_state(sample.payload.to_bytes())
        except msg.MessageError:
            m = None
        with self.cond:
            if m is None or m.robot_id != robot_id:
                self.dropped += 1
                return
            self.store(m)

    def store(self, m: msg.RobotState) -> None:
        """Keep one message (caller holds the lock)."""
        runs = self.received.setdefault(m.robot_id, [])
        if runs and runs[-1][1] + 1 == m.step:
            runs[-1][1] = m.step
        elif not runs or m.step > runs[-1][1]:
            runs.append([m.step, m.step])
        if self.keep_by_step and m.step >= self.floor:
            self.by_step.setdefault(m.step, {})[m.robot_id] = m.exchanged
        recent = self.recent.setdefault(m.robot_id, {})  # realtime picks from these; cheap in both modes
        recent[m.step] = m.exchanged
        recent.pop(m.step - RECENT_STEPS, None)
        self.cond.notify_all()

    def sync(self, wanted: set[int]) -> None:
        """Declare subscribers for robots newly wanted, undeclare those no longer wanted."""
        for rid in list(self.subs.keys() - wanted):
            self.subs.pop(rid).undeclare()
            with self.cond:
                self.recent.pop(rid, None)
        for rid in sorted(wanted - self.subs.keys()):
            handler = zenoh.handlers.Callback(partial(self._on_state, rid), indirect=False)
            self.subs[rid] = self.session.declare_subscriber(self.keys.robot_state(rid), handler)


class ReferenceInbox:
    """Reference messages (batches of consecutive steps) by step; the caller holds `cond` to read."""

    def __init__(self, session: zenoh.Session, keys: Keys, cond: threading.Condition):
        self.cond = cond
        self.by_step: dict[int, msg.ReferenceState] = {}
        self.floor = 0
        self.dropped = 0
        self.sub = session.declare_subscriber(
            keys.reference_state, zenoh.handlers.Callback(self._on, indirect=False)
        )

    def _on(self, sample: zenoh.Sample) -> None:
        try:
            batch = msg.decode_reference(sample.payload.to_bytes())
        except msg.MessageError:
            batch = None
        with self.cond:
            if not batch:
                self.dropped += 1
                return
            for m in batch:
                if m.step >= self.floor:
                    self.by_step[m.step] = m
            self.cond.notify_all()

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
    loop never waits for the manager unless the answer is late."""

    def __init__(self, session: zenoh.Session, keys: Keys, robot_id: int, steps: int, timeout_s: float):
        self.session, self.keys, self.robot_id, self.steps, self.timeout_s = session, keys, robot_id, steps, timeout_s
        self.epochs: list[msg.Epoch] = []
        self.until = 0
        self.next_check = 0
        self._lock = threading.Lock()
        self._arrived: list[msg.Epoch] | None = None
        self._error: str | None = None
        self._in_flight: threading.Event | None = None

    def _request(self, from_step: int) -> None:
        done = threading.Event()
        self._in_flight = done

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
        self.session.get(selector, zenoh.handlers.Callback(on_reply, done.set), timeout=self.timeout_s)

    def _merge(self) -> bool:
        with self._lock:
            epochs, self._arrived = self._arrived, None
            error = self._error
        if error:
            raise RunAborted(error)
        if not epochs:
            return False
        self.epochs = [e for e in self.epochs if e.end <= epochs[0].start] + epochs
        self.until = epochs[-1].end
        self._in_flight = None
        return True

    def fetch(self, from_step: int) -> None:
        """Blocking: the plan from `from_step` on."""
        self._request(from_step)
        self._wait()

    def _wait(self) -> None:
        if not self._in_flight.wait(self.timeout_s) or not self._merge():
            raise RunAborted(f"no plan from the topology manager for step {self.until} within {self.timeout_s:g} s")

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

    def epoch_at(self, step: int) -> msg.Epoch:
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



class RobotAgent:
    def __init__(self, session: zenoh.Session, keys: Keys, scn: Scenario, robot_id: int, *,
                 step_timeout_s: float, presence: Presence, receive_window: float = DEFAULT_RECEIVE_WINDOW):
        if robot_id not in scn.index_of:
            raise RunAborted(f"--robot-id: {robot_id} is not a robot of scenario {scn.name!r} (ids: "
                             f"{', '.join(map(str, scn.robot_ids[:20]))}{', ...' if len(scn.robots) > 20 else ''})")
        self.session, self.keys, self.scn, self.robot_id = session, keys, scn, robot_id
        self.mode = "lockstep"  # until the start signal says
        self.step_timeout_s, self.presence = step_timeout_s, presence
        j = scn.index_of[robot_id]
        self.px, self.py = (float(p) for p in scn.offsets[:, j])
        self.informed = float(scn.informed[j])
        self.state: list[float] = initial_state(*scn.initial_poses[:, j : j + 1])[:, 0].tolist()
        self.steps = scn.steps
        self.record = set(scn.record_steps().tolist())
        cond = threading.Condition()
        self.neighbours = Neighbours(session, keys, cond, by_step=True)
        self.reference = ReferenceInbox(session, keys, cond) if self.informed > 0 else None
        self.receive_window_s = receive_window * scn.dt
        self.plan = Plan(session, keys, robot_id, self.steps, timeout_s=step_timeout_s)
        self.sent: dict[int, bytes] = {}
        self.own_history: dict[int, float] = {}  # realtime: own zhat1 by step
        self.pulls = 0
        self.late_steps = 0
        self.age_hist = [0] * AGE_BINS
        cc = zenoh.CongestionControl.BLOCK
        self.pub_state = session.declare_publisher(keys.robot_state(robot_id), congestion_control=cc)
        self.pub_sample = session.declare_publisher(keys.robot_sample(robot_id), congestion_control=cc)
        self.queryable = session.declare_queryable(keys.robot_state(robot_id), self._on_query)

    # ---- a neighbour that missed one of our messages asks again -------------------------------------------
    def _on_query(self, query: zenoh.Query) -> None:
        with query:
            try:
                step = int(query.parameters.get("k"))
            except (TypeError, ValueError):
                query.reply_err("expected ?k=<step>")
                return
            payload = self.sent.get(step)
            if payload is not None:
                query.reply(self.keys.robot_state(self.robot_id), payload)

    def _pull(self, robot_id: int, step: int) -> None:
        self.pulls += 1
        for reply in self.session.get(f"{self.keys.robot_state(robot_id)}?k={step}", timeout=1.0):
            if reply.ok is not None:
                try:
                    m = msg.decode_state(reply.ok.payload.to_bytes())
                except msg.MessageError:
                    continue
                if m.robot_id == robot_id and m.step == step:
                    with self.neighbours.cond:
                        self.neighbours.store(m)

    def prepare(self) -> None:
        """Everything a robot must have before the start signal: its plan and its first subscriptions."""
        self.plan.fetch(0)
        wanted, self._sync_at = self.plan.wanted(0)
        self.neighbours.sync(wanted)

    # ---- one step -----------------------------------------------------------------------------------------
    def _publish(self, k: int) -> None:
        s = self.state
        payload = msg.encode_state(self.robot_id, k, s[:N_EXCHANGED], (s[X], s[Y], s[THETA]))
        self.sent[k] = payload
        self.sent.pop(k - KEEP_SENT, None)
        self.pub_state.put(payload)

    def _check_alive(self) -> None:
        if self.presence.launcher_gone():
            raise RunAborted("the launcher went away")

    def _wait_lockstep(self, k: int, ids: list[int]) -> tuple[list[list[float]], msg.ReferenceState | None]:
        """Block until the step-k messages of `ids` (and of the reference, if informed) are in."""
        started = time.monotonic()
        pulled = False
        nb = self.neighbours
        while True:
            with nb.cond:
                got = nb.by_step.get(k, {})
                missing = [i for i in ids if i not in got]
                if not missing:
                    values = [got[i] for i in ids]
                    nb.floor = k + 1  # later duplicates of step k are ignored
                    nb.by_step.pop(k, None)
                    break
                waited = time.monotonic() - started
                if waited < 0.25:
                    nb.cond.wait(0.25 - waited)
                    continue
            self._check_alive()
            if waited > self.step_timeout_s:
                raise RunAborted(f"no step-{k} message from robot {', '.join(map(str, missing))} within "
                                 f"{self.step_timeout_s:g} s")
            if not pulled or waited > 1.0:
                for i in missing:
                    self._pull(i, k)
                pulled = True
            with nb.cond:
                nb.cond.wait(0.2)
        ref = None
        if self.reference is not None:
            inbox = self.reference
            with inbox.cond:
                while k not in inbox.by_step:
                    if time.monotonic() - started > self.step_timeout_s:
                        raise RunAborted(f"no step-{k} reference message within {self.step_timeout_s:g} s")
                    inbox.cond.wait(0.2)
                    if self.presence.launcher_gone():
                        raise RunAborted("the launcher went away")
                ref = inbox.by_step.pop(k)
                inbox.floor = k + 1
        return values, ref

    def _wait_realtime(self, k: int, ids: list[int], tick_s: float) -> tuple[list[list[float]],
                                                                          msg.ReferenceState | None]:
        """The neighbours' data for step k at the wall-clock rate. Step k's messages get until `receive_window`
        of a step after the tick (or after now, if the step is late) to arrive; a neighbour whose step-k message
        is not in by then is used from its newest earlier message, step s (zero-order hold). Its zhat1, which
        ramps with the reference (zhat1 follows theta0 = omega0 t), is shifted by how much this robot's own zhat1
        moved since s, so that the law sees their disagreement at one instant instead of a ramp times the age
        (a uniform delay of 1 step left 0.14 m of centroid error in the paper scenario, 0.03 m with the shift).
        The sliding variables (zeta1, zhat2) are held as they are: shifting them too freezes their chattering
        and turns a stalled neighbour into a drift (a 20-step stall then cost 0.4 m instead of nothing). Blocks
        longer only for a neighbour (or the reference) never heard from yet."""
        # from the tick, or from now when this step is late (after a stall of the machine everyone catches up,
        # and the window keeps the catching up in step instead of racing ahead on old data)
        deadline = max(tick_s, time.time()) + self.receive_window_s
        nb, ref_inbox = self.neighbours, self.reference
        with nb.cond:
            while True:
                missing = [i for i in ids if not nb.recent.get(i)]
                ref = ref_inbox.at(k) if ref_inbox is not None else None
                if not missing and (ref_inbox is None or ref is not None):
                    fresh = all(k in nb.recent.get(i, ()) for i in ids) and (ref is None or ref.step == k)
                    left = deadline - time.time()
                    if fresh or left <= 0:
                        picked = [self._pick(nb, i, k) for i in ids]
                        break
                    nb.cond.wait(left)
                    continue
                if time.time() - tick_s > self.step_timeout_s:
                    what = f"robot {', '.join(map(str, missing))}" if missing else "the reference"
                    raise RunAborted(f"nothing from {what} within {self.step_timeout_s:g} s (step {k})")
                nb.cond.wait(0.05)
                if self.presence.launcher_gone():
                    raise RunAborted("the launcher went away")
        own_now = self.state[ZHAT1]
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

    def _count_age(self, steps: int) -> None:
        """One more datum used `steps` old, in the age histogram (simulated time)."""
        self.age_hist[min(AGE_BINS - 1, int(max(0, steps) * self.scn.dt / AGE_BIN_S))] += 1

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

    def run(self, start_wall_s: float, mode: str) -> float:
        """Steps 0..N-1 in `mode` ("lockstep" or "realtime"); returns the wall time spent [s]."""
        self.mode = mode
        if mode == "realtime":
            with self.neighbours.cond:
                self.neighbours.keep_by_step = False
                self.neighbours.by_step.clear()
        gains, dt = self.scn.gains, self.scn.dt
        realtime = self.mode == "realtime"
        if realtime:
            time.sleep(max(0.0, start_wall_s - time.time()))
        started = time.perf_counter()
        wall0 = time.time()
        epoch = self.plan.epoch_at(0)
        ids = [i for i, _ in epoch.neighbours]
        weights = [w for _, w in epoch.neighbours]
        for k in range(self.steps):
            if realtime:
                lag = wall0 + k * dt - time.time()
                if lag > 0:
                    time.sleep(lag)
            if self.plan.ensure(k) or k >= self._sync_at:
                wanted, self._sync_at = self.plan.wanted(k)
                self.neighbours.sync(wanted)
            if k >= epoch.end:
                epoch = self.plan.epoch_at(k)
                ids = [i for i, _ in epoch.neighbours]
                weights = [w for _, w in epoch.neighbours]
            self._publish(k)
            if realtime:
                self.own_history[k] = self.state[ZHAT1]
                self.own_history.pop(k - OWN_HISTORY_STEPS, None)
            values, ref = self._wait_realtime(k, ids, wall0 + k * dt) if realtime else self._wait_lockstep(k, ids)
            if ref is None:
                theta0 = omega0 = z20 = 0.0
            else:
                theta0, omega0, z20 = ref.q0[2], ref.u0[1], ref.z20
                if ref.step != k:  # realtime, the preview ran out: carry theta0 on with omega0
                    theta0 += (k - ref.step) * dt * omega0
            s = self.state
            pose = (s[X], s[Y], s[THETA])
            self.state, v, w = law_step_one(s, values, weights, self.informed, theta0, omega0, z20, self.px,
                                            self.py, gains, dt)
            if k in self.record:
                self.pub_sample.put(msg.encode_sample(self.robot_id, k, pose, (v, w)))
            if realtime and time.time() > wall0 + (k + 1) * dt:
                self.late_steps += 1
        s = self.state
        self.pub_sample.put(msg.encode_sample(self.robot_id, self.steps, (s[X], s[Y], s[THETA]), (0.0, 0.0)))
        return time.perf_counter() - started

    def report(self, wall_s: float) -> None:
        dropped = self.neighbours.dropped + (self.reference.dropped if self.reference else 0)
        r = msg.Report(
            robot_id=self.robot_id, steps=self.steps, late_steps=self.late_steps, age_bin_s=AGE_BIN_S,
            age_hist=self.age_hist if self.mode == "realtime" else [], dropped=dropped, pulls=self.pulls,
            peak_rss_mb=peak_rss_mb(), wall_seconds=wall_s, pid=os.getpid(),
            received={str(i): runs for i, runs in self.neighbours.received.items()},
            held=len(self.neighbours.by_step) + (len(self.reference.by_step) if self.reference else 0),
        )
        self.session.put(self.keys.robot_report(self.robot_id), msg.encode_report(r),
                         congestion_control=zenoh.CongestionControl.BLOCK)


def run_agent(*, endpoint: str, namespace: str, robot_id: int, step_timeout_s: float = 10.0,
              receive_window: float = DEFAULT_RECEIVE_WINDOW, join_timeout_s: float = 60.0) -> None:
    """The robot process: join, wait for the start, run every step, report, and leave when the run is done."""
    from swarm.transport import open_client

    keys = Keys(namespace)
    with open_client(endpoint) as session:
        presence = Presence(session, keys)
        scn = fetch_scenario(session, keys, presence, join_timeout_s)
        agent = RobotAgent(session, keys, scn, robot_id, step_timeout_s=step_timeout_s,
                           presence=presence, receive_window=receive_window)
        agent.prepare()
        token = session.liveliness().declare_token(keys.alive("robot", robot_id))
        start, mode = presence.start(join_timeout_s)
        wall = agent.run(start, mode)
        agent.report(wall)
        # stay until the launcher has everything: a neighbour may still ask for one of our last messages
        try:
            presence.wait_for(lambda alive: keys.alive("done") in alive or presence.launcher_gone(), 60.0,
                              "the launcher's done signal")
        finally:
            token.undeclare()
