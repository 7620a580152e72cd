"""What the launcher collects as the run goes: every robot's samples (the trajectory), their checkpoints (what a
restarted robot resumes from), the reports, and the watches that tell when a restarted robot has resumed.

No zenoh here: the launcher's subscribers hand it payloads (`take`, `on_sample`, `on_report`), and a test does
the same with messages it encodes itself. With a `journal` (agents.launcher.journal), every change is appended
to it in the order it was made, under the lock, and `replay` makes the same changes again from its records.
"""

from __future__ import annotations

import json
import threading
import time

import numpy as np

from agents.defaults import CHECKPOINT_MAX_STEPS
from agents.kinds import Mode
from agents.launcher.journal import Kind
from agents.runtime.receipt import Drops, decoded
from agents.supervision.checkpoints import Held, LockstepCheckpoints, RealtimeCheckpoints
from swarm.communication import sampled_graph
from swarm.law import initial_state
from swarm.reference import THETA0, X0, Y0, reference_table
from swarm.run_figures import safety_log
from swarm.scenarios import Scenario
from swarm.simulator import Trajectory
from swarm.wire import messages as msg
from swarm.wire.keys import robot_id_of
from swarm.wire.report import Report


class Collected:
    """Samples, checkpoints and reports as they arrive (written from zenoh callbacks, read by the launcher's loop
    and its resume answers). Every read and change goes through a method, under the one lock. What is malformed
    or foreign (a robot not of the run, or not of its key) is counted in `drops` and dropped; `on_step` is called
    with each sample's step, outside the lock (fault injection)."""

    def __init__(self, scn: Scenario, *, mode: Mode = Mode.LOCKSTEP, checkpoints: bool = True,
                 drops: Drops | None = None, on_step=None, journal=None, sync_at_checkpoints: bool = False):
        self.scn, self.mode = scn, mode
        self.drops = drops if drops is not None else Drops()
        self.lock = threading.Lock()
        self.record_steps = scn.record_steps()
        self.row = {int(k): r for r, k in enumerate(self.record_steps)}
        m = len(scn.robots)
        self.pose = np.full((3, len(self.record_steps), m), np.nan)
        self.rho = np.full((2, len(self.record_steps), m), np.nan) if scn.gains.adaptive else None
        self.filled = 0
        self.last_step = np.full(m, -1)
        self.last_active = np.ones(m, dtype=bool)  # the newest sample had the robot in the team
        self.reports: dict[int, Report] = {}
        self.excused: set[int] = set()  # robots gone for good: no report expected
        self.on_step = on_step
        self.watches: dict[int, tuple[int, int, float | None]] = {}  # robot -> (incarnation, past step, seen at)
        self.journal = journal  # a Journal: every change is appended to it (but a replay of it)
        self.sync_at_checkpoints = sync_at_checkpoints  # --journal-sync checkpoint: fsync as the team's one moves
        self.syncs = 0
        self._replaying = False
        self.links: dict[int, dict[int, list[int]]] = {}  # [communication]: row -> robot -> its links carried in
        self.checkpoints = None
        if checkpoints:
            initial = initial_state(*scn.initial_poses, scn.gains)
            states = {rid: Held(initial[:, j].tolist()) for j, rid in enumerate(scn.robot_ids)}
            self.checkpoints = (RealtimeCheckpoints if mode == Mode.REALTIME else LockstepCheckpoints)(states)

    def on_sample(self, sample) -> None:
        self.take(sample.payload.to_bytes(), key_robot=robot_id_of(str(sample.key_expr)))

    def take(self, payload: bytes, own: bool = False, key_robot: int | None = None) -> None:
        """One sample message: into the trajectory, the checkpoints, the watches. `own`: the launcher's own
        stand-in for a robot out of the team, which no incarnation can make stale; `key_robot`: the robot of the
        key it came on, if it came on one."""
        s = decoded(msg.Sample.decode, payload, self.drops)
        if s is None:
            return
        col = self.scn.index_of.get(s.robot_id)
        if col is None or s.step > self.scn.steps or (key_robot is not None and key_robot != s.robot_id):
            self.drops()
            return
        row = self.row.get(s.step)  # None: a checkpoint step that is not a record step
        with self.lock:
            self._journal(Kind.OWN_SAMPLE if own else Kind.SAMPLE, payload)
            current = self.checkpoints.incarnation[s.robot_id] if self.checkpoints is not None else 0
            if s.incarnation < current and not own:
                return  # what a dead incarnation still had in flight: its successor sends it again
            if row is not None:
                if np.isnan(self.pose[0, row, col]):
                    self.filled += 1
                self.pose[:, row, col] = s.pose
                if self.rho is not None:
                    self.rho[:, row, col] = s.rest[5:7]
                if s.links is not None:
                    self.links.setdefault(row, {})[s.robot_id] = s.links
            if s.step >= self.last_step[col]:
                self.last_step[col] = s.step
                self.last_active[col] = s.active
            moved = False  # the team's checkpoint (--journal-sync checkpoint)
            if self.checkpoints is not None:
                team = self.checkpoints.floor_of_team if self.sync_at_checkpoints else 0
                held = Held(s.full_state(), s.network, s.counters, s.links, s.link_counts)
                self.checkpoints.add(s.robot_id, s.step, held,
                                     max(s.incarnation, current) if own else s.incarnation)
                moved = self.sync_at_checkpoints and self.checkpoints.floor_of_team > team
            watch = self.watches.get(s.robot_id)
            if watch is not None and watch[2] is None and s.incarnation >= watch[0] and s.step > watch[1]:
                self.watches[s.robot_id] = (watch[0], watch[1], time.monotonic())
        if moved and self.journal is not None and not self._replaying:
            self.journal.sync()  # outside the lock: the other samples go on arriving meanwhile
            self.syncs += 1
        if self.on_step is not None:
            self.on_step(s.step)

    def on_report(self, sample) -> None:
        self.take_report(sample.payload.to_bytes(), key_robot=robot_id_of(str(sample.key_expr)))

    def take_report(self, payload: bytes, key_robot: int | None = None) -> None:
        r = decoded(Report.decode, payload, self.drops)
        if r is None:
            return
        if r.robot_id not in self.scn.index_of or (key_robot is not None and key_robot != r.robot_id):
            self.drops()
            return
        with self.lock:
            self._journal(Kind.REPORT, payload)
            self.reports[r.robot_id] = r

    def _journal(self, kind: Kind, record) -> None:
        """A change, to the journal (caller holds the lock): bytes as they came, anything else as JSON."""
        if self.journal is None or self._replaying:
            return
        if isinstance(record, bytes):
            self.journal.append(kind, record)
        else:
            self.journal.append_json(kind, record)

    def replay(self, records) -> int:
        """The changes of a journal's records (kind, payload), made again in order (not journaled again: they
        are in it); the records applied."""
        self._replaying = True
        try:
            return self._replay(records)
        finally:
            self._replaying = False

    def _replay(self, records) -> int:
        applied = 0
        for kind, payload in records:
            if kind is Kind.SAMPLE or kind is Kind.OWN_SAMPLE:
                self.take(payload, own=kind is Kind.OWN_SAMPLE)
            elif kind is Kind.REPORT:
                self.take_report(payload)
            elif kind is Kind.RESUMED:
                rid, rejoining = json.loads(payload)
                self.resume(rid, rejoining=rejoining)
            elif kind is Kind.EXCUSED:
                self.excuse(json.loads(payload))
            else:
                continue
            applied += 1
        return applied

    def unreported_finished(self) -> list[int]:
        """Robots that may have finished but whose report is not in: its put, and perhaps its last samples', may
        have been lost on the way (a session down at the end). Every robot without a report once another robot
        has reported (the run has reached its end); before that, those whose newest sample is the last one before
        the end, or the end."""
        last_gap = min(self.scn.record_every, CHECKPOINT_MAX_STEPS)  # a robot sends a sample at least this often
        with self.lock:
            ended = bool(self.reports)
            return [rid for col, rid in enumerate(self.scn.robot_ids) if rid not in self.reports
                    and rid not in self.excused and (ended or self.last_step[col] >= self.scn.steps - last_gap)]

    def swarm_step(self) -> int:
        """The furthest step any robot has reported a sample for."""
        return int(self.last_step.max())

    def holes(self, margin_steps: int) -> list[tuple[int, int, int]]:
        """(robot id, first, last + 1) ranges of record steps missing below each robot's newest sample, and all of
        them for a robot that has reported (it sends its samples before its report: its last ones too are due)."""
        out = []
        with self.lock:
            missing = np.isnan(self.pose[0])
            last = self.last_step.copy()
            reported = set(self.reports)
        for col in np.flatnonzero(missing.any(axis=0)):
            below = self.scn.steps + 1 if self.scn.robot_ids[col] in reported else last[col] - margin_steps
            steps = self.record_steps[missing[:, col] & (self.record_steps < below)]
            if len(steps):
                out.append((self.scn.robot_ids[col], int(steps[0]), int(steps[-1]) + 1))
        return out

    def missing_summary(self) -> str:
        with self.lock:
            holes = np.isnan(self.pose[0])
        parts = []
        for col in np.flatnonzero(holes.any(axis=0))[:5]:
            steps = self.record_steps[holes[:, col]]
            parts.append(f"robot {self.scn.robot_ids[col]} (steps {', '.join(map(str, steps[:5]))}"
                         f"{' ...' if len(steps) > 5 else ''})")
        return "; ".join(parts)

    def team_step(self) -> int:
        """The step the team has reached: the slowest robot in it (every robot's newest sample if none is)."""
        with self.lock:
            on = self.last_step[self.last_active]
            return int(on.min() if len(on) else self.last_step.max())

    def complete(self) -> bool:
        with self.lock:
            expected = set(self.scn.robot_ids) - self.excused
            return self.filled == self.pose[0].size and expected <= set(self.reports)

    def trajectory(self, scn: Scenario | None = None) -> Trajectory:
        """The run's samples; `scn` (what happened, with the team as it was) says who was active when."""
        table = reference_table(self.scn.reference, self.scn.dt, self.scn.steps)[self.record_steps]
        return Trajectory(
            t=self.record_steps * self.scn.dt,
            x=self.pose[0].copy(),
            y=self.pose[1].copy(),
            theta=self.pose[2].copy(),
            ref=table[:, [X0, Y0, THETA0]].copy(),
            active=(scn or self.scn).membership.mask(self.record_steps),
            rho=None if self.rho is None else self.rho.copy(),
            graph=self._graph(),
            # the filter's counts as the robots report them (what metrics' `communication` takes with maintain)
            safety=None if self.scn.filter is None else safety_log(list(self.reports.values()), self.scn.index_of),
        )

    def _graph(self):
        """[communication]: the graph at each sample from the samples; edges added and removed from the robots'
        own counts (each edge is counted at both of its ends)."""
        comm = self.scn.communication
        if comm is None:
            return None
        log = sampled_graph(comm, len(self.scn.robots), self.record_steps * self.scn.dt, self.pose[0],
                            self.pose[1], self.links, self.scn.index_of)
        counts = [r.links for r in self.reports.values() if r.links is not None]
        log.added, log.removed = (sum(c[q] for c in counts) // 2 for q in ("added", "removed"))
        if self.mode == Mode.REALTIME:  # (lockstep: both ends decide from the same numbers)
            log.one_sided = sum(c["one_sided"] for c in counts)
        return log



    # ---- what the launcher asks and tells, each under the lock ---------------------------------------------
    @property
    def restarts_enabled(self) -> bool:
        """Checkpoints are kept (every failure policy but fail)."""
        return self.checkpoints is not None

    def newest_step(self, robot_id: int) -> int:
        """The step of the newest sample of `robot_id` (-1 before its first)."""
        with self.lock:
            return int(self.last_step[self.scn.index_of[robot_id]])

    def slowest_step(self) -> int:
        with self.lock:
            return int(self.last_step.min())

    def reported(self) -> set[int]:
        with self.lock:
            return set(self.reports)

    def ordered_reports(self) -> list[Report]:
        """The reports in, in the scenario's robot order."""
        with self.lock:
            return [self.reports[r] for r in self.scn.robot_ids if r in self.reports]

    def excuse(self, robot_id: int) -> None:
        """Gone for good (or stood in for): no report is expected from it."""
        with self.lock:
            self._excuse(robot_id)

    def _excuse(self, robot_id: int) -> None:
        self._journal(Kind.EXCUSED, robot_id)
        self.excused.add(robot_id)

    def is_excused(self, robot_id: int) -> bool:
        with self.lock:
            return robot_id in self.excused

    def watch_resume(self, robot_id: int, past_step: int) -> None:
        """A restart of `robot_id`: it has resumed once its next incarnation sends a sample past `past_step`."""
        with self.lock:
            self.watches[robot_id] = (self.checkpoints.incarnation[robot_id] + 1, past_step, None)

    def resumed_at(self, robot_id: int) -> float | None:
        """When the watched restart of `robot_id` resumed (monotonic), or None while it has not."""
        with self.lock:
            watch = self.watches.get(robot_id)
        return watch[2] if watch is not None else None

    def standing_of(self, robot_id: int) -> tuple[bool, tuple[int, list[float]], int]:
        """(in the team at its newest sample, its newest checkpoint (step, state), its incarnation)."""
        with self.lock:
            col = self.scn.index_of[robot_id]
            step, held = self.checkpoints.newest(robot_id)
            return bool(self.last_active[col]), (step, held.state), self.checkpoints.incarnation[robot_id]

    def take_out_if_gone(self, robot_id: int, out_from: int) -> tuple[int, list[float], int] | None:
        """A lost robot running once more until it is out: once its samples show it out of the team from
        `out_from`, it is excused and its newest checkpoint (step, state, incarnation) returned for its stand-in."""
        with self.lock:
            col = self.scn.index_of[robot_id]
            if not (self.last_step[col] >= out_from and not self.last_active[col]):
                return None
            step, held = self.checkpoints.newest(robot_id)
            self._excuse(robot_id)
            return step, held.state, self.checkpoints.incarnation[robot_id]

    def next_incarnation(self, robot_id: int) -> int:
        with self.lock:
            return self.checkpoints.incarnation[robot_id] + 1

    def resume(self, robot_id: int, *, rejoining: bool = False) -> tuple[int, Held, int, int]:
        """A restart of `robot_id`: (step, what its checkpoint holds, incarnation) from its checkpoints, and the
        swarm's step; a robot rejoining the team after a loss is no longer excused."""
        with self.lock:
            self._journal(Kind.RESUMED, [robot_id, rejoining])
            step, held, incarnation = self.checkpoints.resume(robot_id)
            if rejoining:
                self.excused.discard(robot_id)
            return step, held, incarnation, int(self.last_step.max())

    def resume_floor(self) -> int:
        """No robot needs anything from before this step to resume (the reference restarts from here)."""
        with self.lock:
            return self.checkpoints.floor

    def checkpoints_held(self) -> int:
        with self.lock:
            return self.checkpoints.held if self.checkpoints is not None else 0

    def dropped_count(self) -> int:
        return self.drops.count
