"""`swarm agent`: one robot as its own OS process, the wiring of its parts and its step loop.

It knows its own state, its pattern offset and gains (from the scenario), and what its current neighbours publish;
only an informed robot hears the reference. Its neighbour sets come epoch by epoch from the topology manager
(`agents.robot.plan`), and it declares and undeclares zenoh subscribers to match; what they deliver goes into plain
stores (`agents.robot.inbox`). Each step it publishes its state, gathers its neighbours' messages through its step
sync (`agents.robot.sync`: lockstep or realtime), and evaluates the simulator's own law body for itself
(`swarm.law.law_step_one`: the same code as `law_step`, on Python floats; the tests check that the two agree bit
for bit). What it drives is its plant (`agents.robot.plant`): its own simulated unicycle, or a ROS 2 robot.

A robot is written to be restarted: it resumes from where the launcher says the run stands
(`swarm.wire.messages.Resume`), re-reading from its neighbours and the reference whatever it must to redo the
steps it lost.

This module must stay light: no viewer, plotting or CLI imports (a robot process stays under 50 MB).
"""

from __future__ import annotations

import os
import sys
import time
from functools import partial

import zenoh

from agents.defaults import (
    AGE_BIN_S,
    CHECKPOINT_MAX_STEPS,
    FREEZE_JUMP_S,
    KEEP_SAMPLES,
    LAUNCHER_GRACE_S,
    QUERY_TIMEOUT_S,
    RECEIVE_WINDOW,
    REFERENCE_PULL_STEPS,
    keep_sent_steps,
)
from agents.kinds import Mode, PlantKind, ProcessId
from agents.robot.cells import Sensing
from agents.robot.inbox import Inbox, NeighbourStore, ReferenceStore, TeamProgress
from agents.robot.plan import Plan, PlanRefused
from agents.robot.plant import PlantSpec, make_plant
from agents.robot.sync import Inputs, Lockstep, Realtime, StepSync
from agents.runtime.errors import NoAnswer, Refused
from agents.runtime.process import Context, Role, RunAborted, Start, peak_rss_mb, run_role
from agents.runtime.receipt import Replies, decoded
from agents.runtime.waits import ask, ask_in_background, newest_heard, replies
from swarm.law import N_EXCHANGED, RHO1, RHO2, THETA, ZHAT1, ZHAT3, X, Y, initial_state, law_step_one, rest_of
from swarm.membership import SEEDED_ROWS, seed
from swarm.planner import Epoch
from swarm.wire import messages as msg
from swarm.wire.keys import range_selector, step_range
from swarm.wire.outages import Hold


class RobotAgent(Role):
    reports = True  # its Report carries what it dropped

    def __init__(self, ctx: Context, robot_id: int, *, receive_window: float = RECEIVE_WINDOW,
                 plant: PlantSpec = PlantSpec()):
        scn, keys, session = ctx.scn, ctx.keys, ctx.session
        if robot_id not in scn.index_of:
            raise RunAborted(f"--robot-id: {robot_id} is not a robot of scenario {scn.name!r} (ids: "
                             f"{', '.join(map(str, scn.robot_ids[:20]))}{', ...' if len(scn.robots) > 20 else ''})")
        self.pid = ProcessId.robot(robot_id)
        self.session, self.keys, self.scn, self.robot_id = session, keys, scn, robot_id
        self.presence, self.give_up_s = ctx.presence, ctx.give_up_s  # how long it waits on others (Context)
        self.receive_window, self.drops = receive_window, ctx.drops
        j = scn.index_of[robot_id]
        self.offset = tuple(float(p) for p in scn.offsets[:, j])  # the scenario's; shifted with the team (Epoch)
        self.px, self.py = self.offset
        self.informed = float(scn.informed[j])
        self.steps, self.record_every = scn.steps, scn.record_every
        self._resume(ctx.resume, initial_state(*scn.initial_poses[:, j:j + 1], scn.gains)[:, 0].tolist())
        self.keep_sent = keep_sent_steps(len(scn.robots), min(self.record_every, CHECKPOINT_MAX_STEPS))
        self.inbox = Inbox()
        self.neighbours = NeighbourStore(self.inbox, ctx.drops)
        self.reference = ReferenceStore(self.inbox, ctx.drops) if self.informed > 0 else None
        self.plan = Plan(self._ask_plan, steps=self.steps, timeout_s=ctx.give_up_s, check=self.check_launcher)
        self.progress = TeamProgress(ctx.drops)
        self.sent: dict[int, bytes] = {}
        self.samples_sent: dict[int, bytes] = {}
        self.first_step = self.k0
        self.sync: StepSync | None = None
        self.k_now = 0  # the step it is at (a hold names it)
        self.wall_s = 0.0
        self.rejoins: list[list[int]] = []  # realtime: [from step, to step] of each jump to the wall clock
        self._report: bytes | None = None  # once it is sent, answered again on its key (the put may be lost)
        self.sensing = None if scn.safety is None else Sensing(session, keys, scn, robot_id, self.inbox)
        self.filter_acting = self.filter_infeasible = 0
        self._filtering = False  # whether the filter changed the command of the step just done
        self._declare(plant, scn.robots[j].initial, scn.dt)

    def _resume(self, resume: msg.Resume, initial: list[float]) -> None:
        """Where this incarnation starts: the launcher's checkpoint (a restart), or step 0."""
        self.resumed, self.incarnation, self.absent = resume.started, resume.incarnation, resume.absent
        self.checkpoint_step = resume.step if resume.started else 0  # the launcher's checkpoint we resume from
        self.k0 = self.checkpoint_step
        self.state: list[float] = (list(resume.state) if resume.started and resume.state is not None else initial)
        # the steps a restarted robot re-runs with inputs fetched at once: up to the furthest step any robot had
        # reported, plus what its neighbours may have published since (less than a checkpoint interval and one
        # step per robot of the graph ahead of that)
        self.catch_up_until = (resume.swarm_step + self.record_every + len(self.scn.robots) + 1
                               if resume.started else 0)

    def _declare(self, plant: PlantSpec, initial, dt: float) -> None:
        """Its publishers, queryables and subscribers (the neighbours' follow the plan: `_hear`), and its plant."""
        session, keys, rid = self.session, self.keys, self.robot_id
        cc = zenoh.CongestionControl.BLOCK
        self.subs: dict[int, zenoh.Subscriber] = {}
        self.pub_state = session.declare_publisher(keys.robot_state(rid), congestion_control=cc)
        self.pub_sample = session.declare_publisher(keys.robot_sample(rid), congestion_control=cc)
        self.pub_event = session.declare_publisher(keys.robot_event(rid), congestion_control=cc)
        self.declared = [
            session.declare_queryable(keys.robot_state(rid), partial(self._on_range, self.sent)),
            session.declare_queryable(keys.robot_sample(rid), partial(self._on_range, self.samples_sent)),
            session.declare_queryable(keys.heard_by(rid), self._on_heard),
            session.declare_queryable(keys.robot_report(rid), self._on_report_query),
            session.declare_subscriber(keys.topology_membership, self._on_membership),
            session.declare_subscriber(keys.supervisor_progress, lambda s: self.progress.offer(s.payload.to_bytes())),
        ]
        if self.reference is not None:
            self.declared.append(session.declare_subscriber(
                keys.reference_state, lambda s: self.reference.offer(s.payload.to_bytes())))
        self.plant = make_plant(session, plant, robot_id=rid, initial=initial, dt=dt, say=self._say)

    # ---- what the parts are given: the zenoh side of fetching and hearing --------------------------------------
    def _ask_plan(self, from_step: int, answer, done) -> None:
        """One plan request to the topology manager, answered on zenoh's callback thread (agents.robot.plan): the
        first valid plan for this robot; malformed and foreign replies are counted and dropped (the plan asks again
        if none was valid), and a refusal ends the run."""
        got = Replies(msg.TopologyPlan.decode, drops=self.drops, accept=lambda p: p.robot_id == self.robot_id,
                      refuses=True)

        def on_end() -> None:
            if got.value is None and got.refusal is not None:
                answer(PlanRefused(f"topology manager refused the plan: {got.refusal}"))
            done()

        selector = f"{self.keys.topology_plan(self.robot_id)}?from={from_step}"
        ask_in_background(self.session, selector, got, on_value=lambda p: answer(p.epochs), on_end=on_end,
                          timeout_s=QUERY_TIMEOUT_S)

    def _pull_neighbour(self, robot_id: int, lo: int, hi: int) -> None:
        """Ask robot `robot_id` again for its messages of steps [lo, hi) (those it still holds)."""
        for payload in replies(self.session, range_selector(self.keys.robot_state(robot_id), lo, hi), self.drops):
            self.neighbours.offer(payload, sender=robot_id, steps=range(lo, hi))

    def _pull_reference(self, lo: int, hi: int) -> None:
        for payload in replies(self.session, range_selector(self.keys.reference_state, lo, hi), self.drops):
            self.reference.offer(payload)

    def _hear(self, wanted: set[int]) -> None:
        """Subscribers for robots newly wanted; those no longer wanted undeclared and forgotten."""
        for rid in list(self.subs.keys() - wanted):
            self.subs.pop(rid).undeclare()
            self.neighbours.forget(rid)
        for rid in sorted(wanted - self.subs.keys()):
            handler = partial(lambda r, s: self.neighbours.offer(s.payload.to_bytes(), sender=r), rid)
            self.subs[rid] = self.session.declare_subscriber(self.keys.robot_state(rid), handler)

    def _say(self, step: int, text: str) -> None:
        """A plant's event: to the launcher (it prints it) and the viewer (its event log)."""
        self.pub_event.put(msg.RobotEvent(self.robot_id, step, text).encode())

    def _on_membership(self, sample: zenoh.Sample) -> None:
        change = decoded(msg.MembershipChange.decode, sample.payload.to_bytes(), self.drops)
        if change is not None:
            self.plan.revise(change.step)  # realtime: a loss reaches into the plan; looked at again next step

    # ---- what others ask of this robot ------------------------------------------------------------------------
    def _on_range(self, held: dict[int, bytes], query: zenoh.Query) -> None:
        """Messages again, for `?from=;to=`: a neighbour that missed some, or the launcher missing samples."""
        with query:
            rng = step_range(query.parameters)
            if rng is None:
                self.drops()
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
            payload = self.neighbours.newest_payload(rid)
            if payload is not None:
                query.reply(self.keys.heard_of(rid, self.robot_id), payload)

    def _on_report_query(self, query: zenoh.Query) -> None:
        """The report again, for a launcher that missed the put (the session was down when it was sent)."""
        with query:
            if self._report is not None:
                query.reply(self.keys.robot_report(self.robot_id), self._report)

    def check_launcher(self) -> float:
        """Hold while no launcher leads the run (its plant stands still: a ROS 2 robot gets a zero Twist), until a
        launcher is back (`swarm run --resume`) or --launcher-grace has passed (RunAborted); the seconds held."""
        if not self.presence.leaderless():
            return 0.0
        self.plant.hold()
        print(f"robot {self.robot_id}: holding at step {self.k_now}: no launcher leads the run (for at most "
              f"{self.presence.launcher_grace_s:g} s, --launcher-grace)", file=sys.stderr, flush=True)
        return self.presence.hold(on_release=self._held)

    def _held(self, from_wall_s: float, to_wall_s: float) -> None:
        """Tell the launcher that led the run again how long this robot held, and at which step."""
        steps = int((to_wall_s - from_wall_s) / self.scn.dt) if self.sync is not None and \
            self.sync.mode == Mode.REALTIME else 0
        self.session.put(self.keys.moved(self.pid), Hold(self.pid, from_wall_s, to_wall_s, self.k_now, steps).encode())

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
        if self.sensing is not None:
            if self.k0 > 0:
                self.sensing.resumed(self.k0, self.state)
            else:
                self.sensing.follow(self.state)
        self.plant.wait_ready(self.give_up_s)

    def _follow_plan_from(self, k: int, now: int | None = None) -> None:
        """The plan from step k on, and the subscriptions it asks for at step `now` (default k)."""
        self.plan.fetch(k)
        wanted, self._sync_at = self.plan.wanted(k if now is None else now)
        self._hear(wanted)

    def _ask_to_join(self) -> int:
        key = self.keys.topology_membership
        try:
            ack = ask(self.session, key, msg.MemberAck.decode, timeout_s=self.give_up_s, drops=self.drops,
                      payload=msg.MembershipRequest(join=self.robot_id).encode(), refuses=True,
                      accept=lambda a: a.robot == self.robot_id and a.change == "joined")
        except Refused as exc:
            raise RunAborted(f"cannot join: {exc.text}") from None
        except NoAnswer as exc:
            raise RunAborted(f"no topology manager answered on {key}{exc.note()}") from None
        return ack.from_step

    def _make_sync(self, start: Start) -> StepSync:
        inputs = Inputs(self.inbox, self.neighbours, self.reference, self._pull_neighbour, self._pull_reference,
                        self.check_launcher, self.give_up_s)
        if start.mode == Mode.LOCKSTEP:
            wait_team = partial(self.progress.wait_for, timeout_s=self.give_up_s, check=self.check_launcher)
            return Lockstep(inputs, catch_up_until=self.catch_up_until, keep_sent=self.keep_sent,
                            idle_lag_steps=2 * self.record_every, wait_team=wait_team)
        return Realtime(inputs, start_wall_s=start.wall_s, dt=self.scn.dt, receive_window=self.receive_window,
                        resumed=self.resumed)

    def _rejoin_state(self) -> None:
        """Realtime restart: take the newest state any neighbour heard from this robot, if it is newer than the
        launcher's checkpoint (the neighbours have been holding that message meanwhile)."""
        best = newest_heard(self.session, self.keys, self.robot_id, self.drops, after_step=self.k0)
        if best is not None:
            self.k0, self.state = best.step, best.full_state()

    def run(self, start: Start) -> None:
        """Steps from where this robot starts (0, or where it resumes) to the end, in the launcher's mode."""
        if start.mode == Mode.LOCKSTEP and self.plant.kind != PlantKind.SIM:
            raise RunAborted(f"--plant {self.plant.kind}: a real robot runs in real time, and this run is in "
                             f"lockstep (start it with swarm run --mode realtime)")
        self.sync = sync = self._make_sync(start)
        if self.resumed and not self.absent and start.mode == Mode.REALTIME:
            self._rejoin_state()
        self._epoch = None
        started = time.perf_counter()
        k, stepped = self.k0, False
        while k < self.steps:
            self.k_now = k
            self.check_launcher()  # no launcher: hold here (realtime: the wall clock's step is jumped to after)
            jump = sync.behind(k)
            if jump is not None:  # realtime, frozen or restarted: on to the wall clock's step
                # the samples it owes: after its last step, or after the checkpoint it resumed from
                after = k - 1 if stepped else self.checkpoint_step if self.resumed else -1
                k = self._jump(k, jump, sync, after)
                if k >= self.steps:
                    break
            if not stepped:
                self.first_step, stepped = k, True
            self._step(k, sync)
            k += 1
        self.plant.stop()
        self._publish_sample(self.steps, self.state, (0.0, 0.0))
        self.wall_s = sync.elapsed(self.first_step, started)

    def _jump(self, k: int, to: int, sync: StepSync, after: int) -> int:
        """Realtime: the robot stood still from step k (it was frozen, or down while it restarted) and the wall
        clock is at step `to`. It does not replay the steps it missed: its samples say where it stood, its plan,
        subscriptions and reference are brought to the step it rejoins at, and after a gap of more than
        FREEZE_JUMP_S its estimates are taken from its neighbours' newest messages, as a joiner's are (its own are
        as old as its freeze: they would pull the team back). It rejoins at the wall clock's step once that is
        done, or where its neighbours are if they are behind it (a machine too slow for the rate): never ahead of
        the team. `after`: the last step whose sample it has sent. Returns the step to run."""
        if to >= self.steps:
            self._publish_gap_samples(after, to)
            return to
        self._plan_for(to)
        epoch = self._epoch_at(to)
        if epoch.active and self._ids and (to - k) * self.scn.dt > FREEZE_JUMP_S:  # a short gap's are still good
            self.state[:SEEDED_ROWS] = seed(sync.seed_values(to, self._ids, fresh=True))
        self.plant.hold()
        now = min(self.steps, sync.rejoined(to, self._ids if epoch.active else [], after=k))
        if now != to and now < self.steps:
            self._plan_for(now)
        if self.reference is not None and now < self.steps:
            self._pull_reference(now, now + REFERENCE_PULL_STEPS)
        self._publish_gap_samples(after, now)
        self.rejoins.append([k, now])
        return now

    def _plan_for(self, k: int) -> None:
        """The plan covering step k (fetched if it does not), and the subscriptions it asks for there."""
        if self.plan.covers(k):
            wanted, self._sync_at = self.plan.wanted(k)
            self._hear(wanted)
        else:
            self._follow_plan_from(k)
        self._epoch = None

    def _step(self, k: int, sync: StepSync) -> None:
        """One step: the plan kept ahead, then either idle (out of the team) or publish, gather, law, command."""
        sync.before(k, self.state[ZHAT1])
        revised = self.plan.take_revision()
        if revised is not None and revised < self.plan.until:  # realtime: a loss reached into the plan
            self._follow_plan_from(max(k, revised), k)
            self._epoch = None
        if self.plan.ensure(k) or k >= self._sync_at:
            wanted, self._sync_at = self.plan.wanted(k)
            self._hear(wanted)
        epoch = self._epoch_at(k)
        if not epoch.active:  # out of the team: frozen where it left, no messages
            self.plant.hold()
            sync.idle(k)
            if self._is_checkpoint(k):
                self._publish_sample(k, self.state, (0.0, 0.0), active=False)
            return
        if epoch.seed is not None and k == epoch.start:  # it joins: estimates from its neighbours'
            self.state[:SEEDED_ROWS] = seed(sync.seed_values(k, list(epoch.seed)) if epoch.seed else [])
        fresh = self.plant.measure(self.state, k)  # a ROS 2 robot's pose replaces the integrated one
        self._publish_state(k)
        values, ref = sync.gather(k, self._ids, self.state[ZHAT1])
        if ref is None:
            theta0 = omega0 = z20 = 0.0
        else:
            theta0, omega0, z20 = ref.q0[2], ref.u0[1], ref.z20
            if ref.step != k:  # realtime, the preview ran out: carry theta0 on with omega0
                theta0 += (k - ref.step) * self.scn.dt * omega0
        before = self.state
        sensed = None if self.sensing is None else self._sensed(k, sync)
        self.state, v, w = law_step_one(before, values, self._weights, self.informed, theta0, omega0, z20,
                                        self.px, self.py, self.scn.gains, self.scn.dt, self.scn.limits,
                                        self.scn.safety, sensed)
        self._filtering = sensed is not None and bool(sensed.acting[0])
        if sensed is not None:
            self.filter_acting += int(sensed.acting[0])
            self.filter_infeasible += int(sensed.infeasible[0])
            self.sensing.follow(self.state)
        if fresh:
            self.plant.command(v, w)
        else:  # stale pose: the robot stands still where it was last seen
            self.plant.hold()
            v = w = 0.0
            self.state[X:THETA + 1] = before[X:THETA + 1]
        if self._is_checkpoint(k):
            self._publish_sample(k, before, (v, w))
        sync.after(k)

    def _sensed(self, k: int, sync: StepSync):
        """What the safety filter senses at step k (agents.robot.sensing)."""
        return self.sensing.sensed(k, self.state, lockstep=sync.mode == Mode.LOCKSTEP, check=self.check_launcher,
                                   give_up_s=self.give_up_s)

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
        payload = msg.RobotState.pack(self.robot_id, k, s[:N_EXCHANGED], (s[X], s[Y], s[THETA]), s[ZHAT3],
                                      (s[RHO1], s[RHO2]))
        self.sent[k] = payload
        self.sent.pop(k - self.keep_sent, None)
        self.pub_state.put(payload)
        if self.sensing is not None:
            self.sensing.publish(s, payload)

    def _publish_sample(self, k: int, state: list[float], command, active: bool = True) -> None:
        payload = msg.Sample.pack(self.robot_id, k, (state[X], state[Y], state[THETA]), command,
                                  rest_of(state), self.incarnation, active, active and self._filtering)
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
        dropped = (self.drops.count + self.plant.dropped  # a ROS 2 robot's malformed odometry too
                   + (self.sensing.drops.count if self.sensing is not None else 0))
        r = msg.Report(
            robot_id=self.robot_id, steps=self.steps - self.first_step, first_step=self.first_step,
            incarnation=self.incarnation, late_steps=sync.late_steps, age_bin_s=AGE_BIN_S,
            age_hist=sync.age_hist, dropped=dropped, pulls=sync.pulls,
            peak_rss_mb=peak_rss_mb(), wall_seconds=self.wall_s, pid=os.getpid(),
            received={str(i): runs for i, runs in self.neighbours.received.items()},
            held=len(self.neighbours.by_step) + (len(self.reference.by_step) if self.reference else 0),
            plant=self.plant.kind, stale_steps=self.plant.stale_steps, rejoins=self.rejoins,
            safety=None if self.sensing is None else self.sensing.figures(self.filter_acting,
                                                                          self.filter_infeasible),
        )
        self._report = r.encode()
        self.session.put(self.keys.robot_report(self.robot_id), self._report,
                         congestion_control=zenoh.CongestionControl.BLOCK)

    def close(self) -> None:
        """However the process ends (the run's end, an abort, Ctrl-C, SIGTERM): a ROS 2 robot gets a zero Twist."""
        self.plant.close()


def run_agent(*, endpoint: str, namespace: str, robot_id: int, step_timeout_s: float,
              receive_window: float = RECEIVE_WINDOW, zenoh_config: str | None = None,
              plant: PlantSpec = PlantSpec(), launcher_grace_s: float = LAUNCHER_GRACE_S) -> None:
    """The robot process: the skeleton of agents.runtime.process with a RobotAgent."""
    run_role(lambda ctx: RobotAgent(ctx, robot_id, receive_window=receive_window, plant=plant),
             process=ProcessId.robot(robot_id), endpoint=endpoint, namespace=namespace, step_timeout_s=step_timeout_s,
             zenoh_config=zenoh_config, launcher_grace_s=launcher_grace_s)
