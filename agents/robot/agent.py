"""`swarm agent`: one robot as its own OS process, the wiring of its parts and its step loop.

It knows its own state, its pattern offset and gains (from the scenario), and what its current neighbours publish;
only an informed robot hears the reference. Its neighbour sets come epoch by epoch from the topology manager
(`agents.robot.plan`), and its zenoh wiring (`agents.robot.link`) declares and undeclares subscribers to match;
what they deliver goes into plain stores (`agents.robot.inbox`). Where it starts, and its part of the graph at a
step, are values (`agents.robot.start`). Each step it publishes its state, gathers its neighbours' messages through its step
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
from dataclasses import dataclass, field
from functools import partial

from agents.defaults import (
    AGE_BIN_S,
    CHECKPOINT_MAX_STEPS,
    FREEZE_JUMP_S,
    FRESH_SEED_WAIT_S,
    LAUNCHER_GRACE_S,
    RECEIVE_WINDOW,
    REFERENCE_PULL_STEPS,
    keep_sent_steps,
)
from agents.kinds import Mode, PlantKind
from agents.robot.cells import Sensing
from agents.robot.inbox import SENT, Inbox, NeighbourStore, ReferenceStore, TeamProgress
from agents.robot.link import RobotLink
from agents.robot.plan import Plan
from agents.robot.plant import PlantSpec, make_plant
from agents.robot.sensing import tracks
from agents.robot.start import Part, StartPoint
from agents.robot.sync import Inputs, Lockstep, Realtime, StepSync
from agents.runtime.process import Context, Role, RunAborted, Start, peak_rss_mb, run_role
from swarm.law import N_EXCHANGED, RHO1, RHO2, THETA, ZHAT1, ZHAT3, X, Y, initial_state, law_step_one, rest_of
from swarm.membership import SEEDED_ROWS, seed
from swarm.network_one import RobotNetwork
from swarm.wire import messages as msg
from swarm.wire.identity import ProcessId
from swarm.wire.outages import Hold
from swarm.wire.report import Report


@dataclass
class Tally:
    """What the robot reports of its run, kept as it goes."""

    first_step: int = 0  # the first step this incarnation ran
    at_step: int = 0  # the step it is at (a hold names it)
    wall_s: float = 0.0
    rejoins: list[list[int]] = field(default_factory=list)  # realtime: [from, to] of each jump to the wall clock
    filter_acting: int = 0  # with [safety]: steps the filter changed the command
    filter_infeasible: int = 0
    filtering: bool = False  # ... the step just done


class RobotAgent(Role):
    reports = True  # its Report carries what it dropped

    def __init__(self, ctx: Context, robot_id: int, *, receive_window: float | None = None,
                 plant: PlantSpec = PlantSpec()):
        scn = ctx.scn
        if robot_id not in scn.index_of:
            raise RunAborted(f"--robot-id: {robot_id} is not a robot of scenario {scn.name!r} (ids: "
                             f"{', '.join(map(str, scn.robot_ids[:20]))}{', ...' if len(scn.robots) > 20 else ''})")
        self.scn, self.robot_id, self.receive_window = scn, robot_id, receive_window
        self.presence, self.give_up_s = ctx.presence, ctx.give_up_s  # how long it waits on others (Context)
        j = scn.index_of[robot_id]
        self.offset = (float(scn.offsets[0, j]), float(scn.offsets[1, j]))  # the scenario's; shifted with the team
        self.informed = float(scn.informed[j])
        initial = initial_state(*scn.initial_poses[:, j:j + 1], scn.gains)[:, 0].tolist()
        self.start = StartPoint.of(ctx.resume, initial, ahead_steps=scn.record_every + len(scn.robots) + 1)
        self.state = list(self.start.state)
        self.tally = Tally(first_step=self.start.step)
        if ctx.resume.counters is not None:  # a restart goes on counting from its checkpoint's
            self.tally.filter_acting, self.tally.filter_infeasible = ctx.resume.counters
        self.inbox = Inbox()
        self.neighbours = NeighbourStore(self.inbox, ctx.drops)
        self.reference = ReferenceStore(self.inbox, ctx.drops) if self.informed > 0 else None
        self.progress = TeamProgress(ctx.drops)
        # the plan asks through the link only from prepare() on, once both are there
        self.plan = Plan(lambda *a: self.link.ask_plan(*a), steps=scn.steps, timeout_s=ctx.give_up_s,
                         check=self.check_launcher)
        self.link = RobotLink(ctx.session, ctx.keys, robot_id, ctx.drops, neighbours=self.neighbours,
                              reference=self.reference, progress=self.progress, on_change=self.plan.revise,
                              keep_sent=keep_sent_steps(len(scn.robots), min(scn.record_every, CHECKPOINT_MAX_STEPS)))
        self.sensing = Sensing(ctx.session, ctx.keys, scn, robot_id, self.inbox) if tracks(scn) else None
        # with [communication]: its edges from what it senses (agents.robot.radio), not from the plan's graph
        self.radio = None if self.sensing is None else self.sensing.radio
        if self.radio is not None:
            self.radio.restore(ctx.resume.links, ctx.resume.link_counts)
        self.plant = make_plant(ctx.session, plant, robot_id=robot_id, initial=scn.robots[j].initial, dt=scn.dt,
                                say=self.link.say)
        # with [network]: its trigger (lockstep and realtime) and, in lockstep, its end of the modelled network
        self.network = None if scn.network is None else RobotNetwork.for_robot(scn, robot_id)
        if self.network is not None and ctx.resume.network is not None:
            self.network.restore(ctx.resume.network)
        self.modelled = False  # lockstep with [network]: the model decides what it reads (set in run)
        self.sync: StepSync | None = None
        self._part: Part | None = None  # its part of the graph at the step being run (for the epoch)
        self._sync_at = 0  # the step at which the subscriptions the plan asks for may change next
        self._out_since: int | None = None  # out of the team since this step (its pose frozen there), or None

    def check_launcher(self) -> float:
        """Hold while no launcher leads the run (its plant stands still: a ROS 2 robot gets a zero Twist), until a
        launcher is back (`swarm run --resume`) or --launcher-grace has passed (RunAborted); the seconds held."""
        if not self.presence.leaderless():
            return 0.0
        self.plant.hold()
        print(f"robot {self.robot_id}: holding at step {self.tally.at_step}: no launcher leads the run (for at "
              f"most {self.presence.launcher_grace_s:g} s, --launcher-grace)", file=sys.stderr, flush=True)
        return self.presence.hold(on_release=self._held)

    def _held(self, from_wall_s: float, to_wall_s: float) -> None:
        """Tell the launcher that led the run again how long this robot held, and at which step."""
        realtime = self.sync is not None and self.sync.mode == Mode.REALTIME
        steps = int((to_wall_s - from_wall_s) / self.scn.dt) if realtime else 0
        self.link.held(Hold(ProcessId.robot(self.robot_id), from_wall_s, to_wall_s, self.tally.at_step, steps))

    # ---- the skeleton's steps ---------------------------------------------------------------------------------
    def prepare(self) -> None:
        """Everything a robot must have before its presence token: its plan and its first subscriptions. A
        robot out of the team for good (lost) first asks the topology manager to join it again."""
        if self.start.absent:
            self.start = self.start.joined(self.link.ask_to_join(self.give_up_s))
        k0 = self.start.step
        self.neighbours.start_at(k0)
        if self.reference is not None:
            self.reference.start_at(k0)
        self._follow_plan_from(k0)
        if self.sensing is not None:
            if k0 > 0:
                self.sensing.resumed(k0, self.state)
            else:
                self.sensing.follow(self.state)
        self.plant.wait_ready(self.give_up_s)

    def _follow_plan_from(self, k: int, now: int | None = None) -> None:
        """The plan from step k on, and the subscriptions it asks for at step `now` (default k)."""
        self.plan.fetch(k)
        wanted, self._sync_at = self.plan.wanted(k if now is None else now)
        self._hear(wanted)

    def _hear(self, wanted: list[int]) -> None:
        """Subscribe to the plan's neighbours (a range-limited robot hears its neighbours on the pose cells)."""
        self.link.hear([] if self.radio is not None else wanted)

    def _plan_ids(self, part: Part) -> list[int]:
        """Whom it gathers from through its subscriptions: the plan's neighbours (none when range-limited)."""
        return [] if self.radio is not None else part.ids

    def _make_sync(self, start: Start) -> StepSync:
        inputs = Inputs(self.inbox, self.neighbours, self.reference, self.link.pull_neighbour,
                        self.link.pull_reference, self.check_launcher, self.give_up_s)
        if start.mode == Mode.LOCKSTEP:
            wait_team = partial(self.progress.wait_for, timeout_s=self.give_up_s, check=self.check_launcher)
            return Lockstep(inputs, catch_up_until=self.start.catch_up_until, keep_sent=self.link.keep_sent,
                            idle_lag_steps=2 * self.scn.record_every, wait_team=wait_team)
        window = self.receive_window
        if window is None:  # with the trigger a step-k message may never come: the robot does not wait for one
            window = 0.0 if self.network is not None and self.network.triggered else RECEIVE_WINDOW
        return Realtime(inputs, start_wall_s=start.wall_s, dt=self.scn.dt, receive_window=window,
                        resumed=self.start.resumed)

    def run(self, start: Start) -> None:
        """Steps from where this robot starts (0, or where it resumes) to the end, in the launcher's mode."""
        if start.mode == Mode.LOCKSTEP and self.plant.kind != PlantKind.SIM:
            raise RunAborted(f"--plant {self.plant.kind}: a real robot runs in real time, and this run is in "
                             f"lockstep (start it with swarm run --mode realtime)")
        self.sync = sync = self._make_sync(start)
        self.modelled = self.network is not None and start.mode == Mode.LOCKSTEP
        if self.start.resumed and not self.start.absent and start.mode == Mode.REALTIME:
            # a realtime restart: the newest state any neighbour heard from it, if newer than the checkpoint (the
            # neighbours have been holding that message meanwhile)
            best = self.link.newest_heard(after_step=self.start.step)
            if best is not None:
                self.start = self.start.rejoined(best.step, best.full_state())
                self.state = list(self.start.state)
        self._part = None
        started = time.perf_counter()
        k, stepped, steps = self.start.step, False, self.scn.steps
        while k < steps:
            self.tally.at_step = k
            self.check_launcher()  # no launcher: hold here (realtime: the wall clock's step is jumped to after)
            jump = sync.behind(k)
            if jump is not None:  # realtime, frozen or restarted: on to the wall clock's step
                # the samples it owes: after its last step, or after the checkpoint it resumed from
                after = k - 1 if stepped else self.start.checkpoint if self.start.resumed else -1
                k = self._jump(k, jump, sync, after)
                if k >= steps:
                    break
            if not stepped:
                self.tally.first_step, stepped = k, True
            self._step(k, sync)
            k += 1
        self.plant.stop()
        self._publish_sample(steps, self.state, (0.0, 0.0), links=self._links())  # the last step's links
        self.tally.wall_s = sync.elapsed(self.tally.first_step, started)

    def _jump(self, k: int, to: int, sync: StepSync, after: int) -> int:
        """Realtime: the robot stood still from step k (it was frozen, or down while it restarted) and the wall
        clock is at step `to`. It does not replay the steps it missed: its samples say where it stood, its plan,
        subscriptions and reference are brought to the step it rejoins at, and after a gap of more than
        FREEZE_JUMP_S its estimates are taken from its neighbours' newest messages, as a joiner's are (its own are
        as old as its freeze: they would pull the team back); with [communication], from those it is linked with
        and still in range of. It rejoins at the wall clock's step once that is
        done, or where its neighbours are if they are behind it (a machine too slow for the rate): never ahead of
        the team. `after`: the last step whose sample it has sent. Returns the step to run."""
        steps = self.scn.steps
        if to >= steps:
            self._publish_gap_samples(after, to)
            return to
        self._plan_for(to)
        part = self._part_at(to)
        active = part.epoch.active
        ids = self._plan_ids(part)
        if active and (to - k) * self.scn.dt > FREEZE_JUMP_S:  # a short gap's are still good
            if ids:
                self.state[:SEEDED_ROWS] = seed(sync.seed_values(to, ids, fresh=True))
            elif self.radio is not None and self.radio.linked:  # [communication]: those linked, still in range
                rows = self.sensing.proximity.seed_rows(to, self.state[X], self.state[Y], self.radio.linked,
                                                        recent_steps=int(FREEZE_JUMP_S / self.scn.dt),
                                                        wait_s=FRESH_SEED_WAIT_S)
                if rows:
                    self.state[:SEEDED_ROWS] = seed(rows)
        self.plant.hold()
        now = min(steps, sync.rejoined(to, ids if active else [], after=k))
        if now != to and now < steps:
            self._plan_for(now)
        if self.reference is not None and now < steps:
            self.link.pull_reference(now, now + REFERENCE_PULL_STEPS)
        self._publish_gap_samples(after, now)
        self.tally.rejoins.append([k, now])
        return now

    def _plan_for(self, k: int) -> None:
        """The plan covering step k (fetched if it does not), and the subscriptions it asks for there."""
        if self.plan.covers(k):
            wanted, self._sync_at = self.plan.wanted(k)
            self._hear(wanted)
        else:
            self._follow_plan_from(k)
        self._part = None

    def _step(self, k: int, sync: StepSync) -> None:
        """One step: the plan kept ahead, then either idle (out of the team) or publish, gather, law, command."""
        sync.before(k, self.state[ZHAT1])
        revised = self.plan.take_revision()
        if revised is not None and revised < self.plan.until:  # realtime: a loss reached into the plan
            self._follow_plan_from(max(k, revised), k)
            self._part = None
        if self.plan.ensure(k) or k >= self._sync_at:
            wanted, self._sync_at = self.plan.wanted(k)
            self._hear(wanted)
        part = self._part_at(k)
        epoch = part.epoch
        checkpoint = self._is_checkpoint(k)
        net = self.network
        held = net.snapshot() if checkpoint and net is not None else None  # its network before step k
        counted = self._counters() if checkpoint else None  # and its filter's counts
        links = self._links() if checkpoint else None  # and its links of the step before
        if not epoch.active:  # out of the team: frozen where it left, an obstacle (its pose on the cells only)
            self.plant.hold()
            if self.sensing is not None:
                self._out_since = k if self._out_since is None else self._out_since
                self._publish_out(k, (self._out_since, self.plan.out_until(k)))
            sync.idle(k)
            if checkpoint:
                self._publish_sample(k, self.state, (0.0, 0.0), active=False, network=held, counters=counted,
                                     links=links)
            return
        self._out_since = None
        if epoch.seed is not None and k == epoch.start:  # it joins: estimates from its neighbours'
            self.state[:SEEDED_ROWS] = seed(sync.seed_values(k, list(epoch.seed)) if epoch.seed else [])
        fresh = self.plant.measure(self.state, k)  # a ROS 2 robot's pose replaces the integrated one
        sent = True
        if net is not None:
            net.record_own(k, self.state[ZHAT1])
            sent = net.send(k, self.state[:N_EXCHANGED])
        self._publish_state(k, sent)
        values, ref = sync.gather(k, self._plan_ids(part), self.state[ZHAT1])
        weights = part.weights
        if self.modelled:  # what the modelled network delivers of the messages taken
            values, weights = net.take(k, part.ids, weights, [(v, v[SENT] != 0.0) for v in values], self.state[ZHAT1])
        if ref is None:
            theta0 = omega0 = z20 = 0.0
        else:
            theta0, omega0, z20 = ref.q0[2], ref.u0[1], ref.z20
            if ref.step != k:  # realtime, the preview ran out: carry theta0 on with omega0
                theta0 += (k - ref.step) * self.scn.dt * omega0
        before, scn = self.state, self.scn
        sensed = None if self.sensing is None else self._sensed(k, sync)
        if self.radio is not None:  # its neighbours at step k: the robots in range (decided as it sensed)
            values = sync.held(k, list(zip(self.radio.steps, self.radio.values)), self.state[ZHAT1])
            weights = [scn.communication.weight] * len(values)
        self.state, v, w = law_step_one(before, values, weights, self.informed, theta0, omega0, z20,
                                        part.px, part.py, scn.gains, scn.dt, scn.limits, scn.filter, sensed)
        if scn.filter is None:
            sensed = None  # sensed for its links only: no filter counted
        self.tally.filtering = sensed is not None and bool(sensed.acting[0])
        if sensed is not None:
            self.tally.filter_acting += int(sensed.acting[0])
            self.tally.filter_infeasible += int(sensed.infeasible[0])
            self.sensing.follow(self.state)
        if fresh:
            self.plant.command(v, w)
        else:  # stale pose: the robot stands still where it was last seen
            self.plant.hold()
            v = w = 0.0
            self.state[X:THETA + 1] = before[X:THETA + 1]
        if checkpoint:
            self._publish_sample(k, before, (v, w), network=held, counters=counted, links=links)
        sync.after(k)

    def _sensed(self, k: int, sync: StepSync):
        """What the safety filter senses at step k (agents.robot.sensing)."""
        return self.sensing.sensed(k, self.state, lockstep=sync.mode == Mode.LOCKSTEP, check=self.check_launcher,
                                   give_up_s=self.give_up_s, window_s=None if self.radio is None else sync.sense_window(k))

    def _part_at(self, k: int) -> Part:
        """This robot's part of the graph at step k (the same value for the whole epoch)."""
        part = self._part
        if part is None or not part.covers(k):
            part = self._part = Part.of(self.plan.epoch_at(k), self.offset)
        return part

    def _is_checkpoint(self, k: int) -> bool:
        return k % self.scn.record_every == 0 or k % CHECKPOINT_MAX_STEPS == 0

    def _publish_state(self, k: int, sent: bool = True) -> None:
        """Its step-k state to its neighbours: put in lockstep whatever its trigger says (the step's barrier waits
        for it; `sent` tells the model), in realtime only if the trigger lets it through."""
        s = self.state
        payload = msg.RobotState.pack(self.robot_id, k, s[:N_EXCHANGED], (s[X], s[Y], s[THETA]), s[ZHAT3],
                                      (s[RHO1], s[RHO2]), None if sent else True, None,
                                      None if self.radio is None else self.radio.held())
        if sent or self.modelled:
            self.link.publish_state(k, payload)
        if self.sensing is not None:
            self.sensing.publish(s, payload)

    def _publish_out(self, k: int, out: tuple[int, int]) -> None:
        """Out of the team at step k: where it stopped, and for which steps, for the others' safety filters."""
        s = self.state
        self.sensing.publish(s, msg.RobotState.pack(self.robot_id, k, s[:N_EXCHANGED], (s[X], s[Y], s[THETA]),
                                                    s[ZHAT3], (s[RHO1], s[RHO2]), None, out))

    def _publish_sample(self, k: int, state: list[float], command, active: bool = True,
                        network: list[float] | None = None, counters: list[int] | None = None,
                        links: tuple[list[int], list[int]] | None = None) -> None:
        self.link.publish_sample(k, msg.Sample.pack(
            self.robot_id, k, (state[X], state[Y], state[THETA]), command, rest_of(state), self.start.incarnation,
            active, active and self.tally.filtering, network, counters, *(links or (None, None))))

    def _links(self) -> tuple[list[int], list[int]] | None:
        """With [communication]: the robots it is linked with now and its counts, for a checkpoint."""
        r = self.radio
        return None if r is None else (r.held(), [r.added, r.removed])

    def _counters(self) -> list[int] | None:
        """With [safety]: its filter's counts so far, carried in its checkpoints for a successor to go on from."""
        t = self.tally
        return None if self.sensing is None else [t.filter_acting, t.filter_infeasible]

    def _publish_gap_samples(self, after_step: int, until_step: int) -> None:
        """Checkpoint samples for the steps the robot missed while it was down: it stood where it is now."""
        for k in range(after_step + 1, min(until_step, self.scn.steps + 1)):
            if self._is_checkpoint(k):
                self._publish_sample(k, self.state, (0.0, 0.0), active=False)

    def report(self) -> None:
        sync, t, link = self.sync, self.tally, self.link
        dropped = (link.drops.count + self.plant.dropped  # a ROS 2 robot's malformed odometry too
                   + (self.sensing.drops.count if self.sensing is not None else 0))
        link.send_report(Report(
            robot_id=self.robot_id, steps=self.scn.steps - t.first_step, first_step=t.first_step,
            incarnation=self.start.incarnation, late_steps=sync.late_steps, age_bin_s=AGE_BIN_S,
            age_hist=sync.age_hist, dropped=dropped, pulls=sync.pulls,
            peak_rss_mb=peak_rss_mb(), wall_seconds=t.wall_s, pid=os.getpid(),
            received=self.neighbours.received(),
            held=self.neighbours.held() + (self.reference.held() if self.reference else 0),
            plant=self.plant.kind, stale_steps=self.plant.stale_steps, rejoins=t.rejoins,
            safety=None if self.sensing is None else self.sensing.figures(t.filter_acting, t.filter_infeasible),
            network=self._network_figures(),
            links=None if self.radio is None else self.radio.figures(),
        ))

    def _network_figures(self) -> dict | None:
        """metrics.json's `network` entry: the model's counts in lockstep; in realtime what its trigger sent and
        held back and the messages it took (what the real network lost is not told apart from a silence)."""
        if self.network is None:
            return None
        figures = self.network.figures()
        if not self.modelled:
            figures.update(received=sum(b - a + 1 for runs in self.neighbours.received().values()
                                        for a, b in runs), missed=None)
        return figures

    def close(self) -> None:
        """However the process ends (the run's end, an abort, Ctrl-C, SIGTERM): a ROS 2 robot gets a zero Twist."""
        self.plant.close()


def run_agent(*, endpoint: str, namespace: str, robot_id: int, step_timeout_s: float,
              receive_window: float | None = None, zenoh_config: str | None = None,
              plant: PlantSpec = PlantSpec(), launcher_grace_s: float = LAUNCHER_GRACE_S) -> None:
    """The robot process: the skeleton of agents.runtime.process with a RobotAgent."""
    run_role(lambda ctx: RobotAgent(ctx, robot_id, receive_window=receive_window, plant=plant),
             process=ProcessId.robot(robot_id), endpoint=endpoint, namespace=namespace, step_timeout_s=step_timeout_s,
             zenoh_config=zenoh_config, launcher_grace_s=launcher_grace_s)
