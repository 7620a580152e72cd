"""`swarm agent`: one robot as its own OS process.

It knows its own state, its pattern offset and gains (from the scenario), and what its current neighbours publish;
only an informed robot hears the reference. Its neighbour sets come epoch by epoch from the topology manager, and
it declares and undeclares zenoh subscribers to match. Each step it publishes its state, gathers its neighbours'
messages, and calls exactly the law the simulator calls (`swarm.law.law_step`), for its own column.

This module must stay light: no viewer, plotting or CLI imports (a robot process stays under 50 MB).
"""

from __future__ import annotations

import os
import sys
import threading
import time
from functools import partial

import numpy as np
import zenoh

from agents.common import Presence, RunAborted, fetch_scenario
from swarm import messages as msg
from swarm.keys import Keys
from swarm.law import N_EXCHANGED, THETA, X, Y, initial_state, law_step_one
from swarm.scenario import Scenario

LOOKAHEAD_STEPS = 200  # subscribe to a coming neighbour this many steps before the switch
KEEP_SENT = 256  # own messages kept for neighbours that missed one
AGE_BIN_S = 1e-4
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
    """The zenoh subscribers of one robot and the messages they deliver, keyed by step."""

    def __init__(self, session: zenoh.Session, keys: Keys):
        self.session, self.keys = session, keys
        self.subs: dict[int, zenoh.Subscriber] = {}
        self.cond = threading.Condition()
        self.by_step: dict[int, dict[int, list[float]]] = {}
        self.latest: dict[int, tuple[int, list[float]]] = {}
        self.floor = 0  # messages of steps below this are no longer needed
        self.dropped = 0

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
        if m.step >= self.floor:
            self.by_step.setdefault(m.step, {})[m.robot_id] = m.exchanged
        last = self.latest.get(m.robot_id)
        if last is None or m.step > last[0]:
            self.latest[m.robot_id] = (m.step, m.exchanged)
        self.cond.notify_all()

    def sync(self, wanted: set[int]) -> None:
        """Declare subscribers for robots newly wanted, undeclare those no longer wanted."""
        for rid in list(self.subs.keys() - wanted):
            self.subs.pop(rid).undeclare()
            with self.cond:
                self.latest.pop(rid, None)
        for rid in sorted(wanted - self.subs.keys()):
            handler = zenoh.handlers.Callback(partial(self._on_state, rid), indirect=False)
            self.subs[rid] = self.session.declare_subscriber(self.keys.robot_state(rid), handler)

    def done_with(self, step: int) -> None:
        """Forget step `step` (lockstep): later duplicates of it are ignored."""
        with self.cond:
            self.floor = step + 1
            self.by_step.pop(step, None)


class ReferenceInbox:
    def __init__(self, session: zenoh.Session, keys: Keys):
        self.cond = threading.Condition()
        self.by_step: dict[int, msg.ReferenceState] = {}
        self.latest: msg.ReferenceState | None = None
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
            if self.latest is None or batch[-1].step > self.latest.step:
                self.latest = batch[-1]
            self.cond.notify_all()


class Plan:
    """The epochs this robot has been told, fetched from the topology manager ahead of need."""

    def __init__(self, session: zenoh.Session, keys: Keys, robot_id: int, steps: int, timeout_s: float):
        self.session, self.keys, self.robot_id, self.steps, self.timeout_s = session, keys, robot_id, steps, timeout_s
        self.epochs: list[msg.Epoch] = []
        self.until = 0

    def fetch(self, from_step: int) -> None:
        selector = f"{self.keys.topology_plan(self.robot_id)}?from={from_step}"
        for reply in self.session.get(selector, timeout=self.timeout_s):
            if reply.ok is not None:
                rid, epochs = msg.decode_plan(reply.ok.payload.to_bytes())
                if rid == self.robot_id and epochs:
                    keep = [e for e in self.epochs if e.end <= epochs[0].start]
                    self.epochs = keep + epochs
                    self.until = epochs[-1].end
                    return
            elif reply.err is not None:
                raise RunAborted(f"topology manager refused the plan: {reply.err.payload.to_string()}")
        raise RunAborted(f"no plan from the topology manager for step {from_step} within {self.timeout_s:g} s")

    def ensure(self, step: int) -> None:
        if self.until < self.steps and step + LOOKAHEAD_STEPS >= self.until:
            self.fetch(self.until)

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
        change = self.until - LOOKAHEAD_STEPS if self.until < self.steps else self.steps
        for e in self.epochs:
            if e.end > step and e.start <= horizon:
                ids.update(i for i, _ in e.neighbours)
                change = min(change, e.end)
            elif e.start > horizon:
                change = min(change, e.start - LOOKAHEAD_STEPS)
        return ids, max(change, step + 1)



class RobotAgent:
    def __init__(self, session: zenoh.Session, keys: Keys, scn: Scenario, robot_id: int, *, mode: str,
                 step_timeout_s: float, presence: Presence):
        if robot_id not in scn.index_of:
            raise RunAborted(f"--robot-id: {robot_id} is not a robot of scenario {scn.name!r} (ids: "
                             f"{', '.join(map(str, scn.robot_ids[:20]))}{', ...' if len(scn.robots) > 20 else ''})")
        self.session, self.keys, self.scn, self.robot_id, self.mode = session, keys, scn, robot_id, mode
        self.step_timeout_s, self.presence = step_timeout_s, presence
        j = scn.index_of[robot_id]
        self.px, self.py = (float(p) for p in scn.offsets[:, j])
        self.informed = float(scn.informed[j])
        self.state: list[float] = initial_state(*scn.initial_poses[:, j : j + 1])[:, 0].tolist()
        self.steps = scn.steps
        self.record = set(scn.record_steps().tolist())
        self.neighbours = Neighbours(session, keys)
        self.reference = ReferenceInbox(session, keys) if self.informed > 0 else None
        self.plan = Plan(session, keys, robot_id, self.steps, timeout_s=step_timeout_s)
        self.sent: dict[int, bytes] = {}
        self.pulls = 0
        self.late_steps = 0
        self.age_hist = np.zeros(AGE_BINS, dtype=np.int64)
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

    def _wait_realtime(self, k: int, ids: list[int]) -> tuple[list[list[float]], msg.ReferenceState | None]:
        """The latest message of each neighbour (zero-order hold); waits only for a neighbour never heard yet."""
        started = time.monotonic()
        nb = self.neighbours
        while True:
            with nb.cond:
                missing = [i for i in ids if i not in nb.latest]
                ready_ref = self.reference is None or self.reference.latest is not None
                if not missing and ready_ref:
                    held = [nb.latest[i] for i in ids]
                    break
                nb.cond.wait(0.01)
            self._check_alive()
            if time.monotonic() - started > self.step_timeout_s:
                what = f"robot {', '.join(map(str, missing))}" if missing else "the reference"
                raise RunAborted(f"nothing from {what} within {self.step_timeout_s:g} s (step {k})")
        dt = self.scn.dt
        for step_i, _ in held:
            self.age_hist[min(AGE_BINS - 1, int(max(0, k - step_i) * dt / AGE_BIN_S))] += 1
        ref = None
        if self.reference is not None:
            with self.reference.cond:
                ref = self.reference.latest
            self.age_hist[min(AGE_BINS - 1, int(max(0, k - ref.step) * dt / AGE_BIN_S))] += 1
        return [v for _, v in held], ref

    def run(self, start_wall_s: float) -> float:
        """Steps 0..N-1; returns the wall time spent [s]."""
        gains, dt = self.scn.gains, self.scn.dt
        realtime = self.mode == "realtime"
        wait = self._wait_realtime if realtime else self._wait_lockstep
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
            if k >= self._sync_at:
                self.plan.ensure(k)
                wanted, self._sync_at = self.plan.wanted(k)
                self.neighbours.sync(wanted)
            if k >= epoch.end:
                epoch = self.plan.epoch_at(k)
                ids = [i for i, _ in epoch.neighbours]
                weights = [w for _, w in epoch.neighbours]
            self._publish(k)
            values, ref = wait(k, ids)
            if ref is None:
                theta0 = omega0 = z20 = 0.0
            else:
                theta0, omega0, z20 = ref.q0[2], ref.u0[1], ref.z20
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
            age_hist=self.age_hist.tolist() if self.mode == "realtime" else [], dropped=dropped, pulls=self.pulls,
            peak_rss_mb=peak_rss_mb(), wall_seconds=wall_s,
            pid=os.getpid(),
        )
        self.session.put(self.keys.robot_report(self.robot_id), msg.encode_report(r),
                         congestion_control=zenoh.CongestionControl.BLOCK)


def run_agent(*, endpoint: str, namespace: str, robot_id: int, mode: str, step_timeout_s: float = 10.0,
              join_timeout_s: float = 60.0) -> None:
    """The robot process: join, wait for the start, run every step, report, and leave when the run is done."""
    from swarm.transport import open_client

    keys = Keys(namespace)
    with open_client(endpoint) as session:
        presence = Presence(session, keys)
        scn = fetch_scenario(session, keys, presence, join_timeout_s)
        agent = RobotAgent(session, keys, scn, robot_id, mode=mode, step_timeout_s=step_timeout_s,
                           presence=presence)
        agent.prepare()
        token = session.liveliness().declare_token(keys.alive("robot", robot_id))
        start = presence.start_time(join_timeout_s)
        wall = agent.run(start)
        agent.report(wall)
        # stay until the launcher has everything: a neighbour may still ask for one of our last messages
        try:
            presence.wait_for(lambda alive: keys.alive("done") in alive or presence.launcher_gone(), 60.0,
                              "the launcher's done signal")
        finally:
            token.undeclare()


def main_cli(**kwargs) -> int:
    try:
        run_agent(**kwargs)
    except KeyboardInterrupt:
        return 130
    except RunAborted as exc:
        print(f"error: robot {kwargs['robot_id']}: {exc}", file=sys.stderr, flush=True)
        return 1
    except zenoh.ZError as exc:
        print(f"error: robot {kwargs['robot_id']}: zenoh: {exc}", file=sys.stderr, flush=True)
        return 1
    return 0
