"""`swarm run`: start a distributed swarm, supervise it, collect the run.

Embedded (the default): this process is the zenoh router, listening on a free loopback port with multicast
scouting off; it starts the topology manager, the reference and one `swarm agent` process per robot, waits for all
of them on liveliness, gives the start signal, records every robot's samples, and gives the done signal once it
has them all. With `connect`, it joins an existing router instead (and with `external_agents`, waits for robots
started elsewhere, e.g. on other hosts).

It supervises what it started (agents.supervisor): a child that exits with an error, is killed or hangs is started
again with the same role and id and resumes where the run stands (`on_failure="restart"`, at most `max_restarts`
times each), or ends the run with one error line naming it (`on_failure="fail"`). Ctrl-C or SIGTERM stops every
child within a couple of seconds. The launcher is the one process whose death ends the run.
"""

from __future__ import annotations

import dataclasses
import os
import secrets
import socket
import sys
import threading
import time
from functools import partial
from pathlib import Path

import numpy as np
import zenoh

from agents.absent import Absentees, DropRefused
from agents.defaults import (CHECKPOINT_MAX_STEPS, CONNECT_TIMEOUT_S, EXIT_WAIT_S, MAX_RESTARTS, QUERY_TIMEOUT_S,
                             RECEIVE_WINDOW, SAMPLES_GRACE_S, STEP_TIMEOUT_S, SUPERVISE_POLL_S, VIEWER_EXIT_WAIT_S,
                             VIEWER_JOIN_S)
from agents.process import Presence, RunAborted
from agents.robot import peak_rss_mb
from agents.supervisor import Failure, Fault, LockstepCheckpoints, RealtimeCheckpoints, Supervisor
from swarm import messages as msg
from swarm.keys import Keys, range_selector
from swarm.law import initial_state
from swarm.reference import THETA0, X0, Y0, reference_table
from swarm.planner import TopologyPlanner
from swarm.scenario import Scenario, scenario_to_toml
from swarm.simulate import Trajectory

HOLE_CHECK_S = 0.5  # how often the launcher looks for samples it missed (lost while the router was away)


class LaunchError(RuntimeError):
    """The distributed run failed; the message names the process and what happened."""


class Collected:
    """Samples, checkpoints and reports as they arrive (written from zenoh callbacks)."""

    def __init__(self, scn: Scenario, *, mode: str = "lockstep", checkpoints: bool = True):
        self.scn = scn
        self.lock = threading.Lock()
        self.record_steps = scn.record_steps()
        self.row = {int(k): r for r, k in enumerate(self.record_steps)}
        m = len(scn.robots)
        self.pose = np.full((3, len(self.record_steps), m), np.nan)
        self.filled = 0
        self.last_step = np.full(m, -1)
        self.last_active = np.ones(m, dtype=bool)  # the newest sample had the robot in the team
        self.reports: dict[int, msg.Report] = {}
        self.excused: set[int] = set()  # robots gone for good: no report expected
        self.dropped = 0
        self.on_step = None  # called with each sample's step, outside the lock (fault injection)
        self.watches: dict[int, tuple[int, int, float | None]] = {}  # robot -> (incarnation, past step, seen at)
        self.checkpoints = None
        if checkpoints:
            initial = initial_state(*scn.initial_poses)
            states = {rid: initial[:, j].tolist() for j, rid in enumerate(scn.robot_ids)}
            self.checkpoints = (RealtimeCheckpoints if mode == "realtime" else LockstepCheckpoints)(states)

    def on_sample(self, sample: zenoh.Sample) -> None:
        self.take(sample.payload.to_bytes())

    def take(self, payload: bytes, own: bool = False) -> None:
        """One sample message: into the trajectory, the checkpoints, the watches. `own`: the launcher's own
        stand-in for a robot out of the team, which no incarnation can make stale."""
        try:
            s = msg.decode_sample(payload)
        except msg.MessageError:
            with self.lock:
                self.dropped += 1
            return
        col = self.scn.index_of.get(s.robot_id)
        if col is None or s.step > self.scn.steps:
            with self.lock:
                self.dropped += 1
            return
        row = self.row.get(s.step)  # None: a checkpoint step that is not a record step
        with self.lock:
            current = self.checkpoints.incarnation[s.robot_id] if self.checkpoints is not None else 0
            if s.incarnation < current and not own:
                return  # what a dead incarnation still had in flight: its successor sends it again
            if row is not None:
                if np.isnan(self.pose[0, row, col]):
                    self.filled += 1
                self.pose[:, row, col] = s.pose
            if s.step >= self.last_step[col]:
                self.last_step[col] = s.step
                self.last_active[col] = s.active
            if self.checkpoints is not None:
                self.checkpoints.add(s.robot_id, s.step, s.full_state(), max(s.incarnation, current) if own
                                     else s.incarnation)
            watch = self.watches.get(s.robot_id)
            if watch is not None and watch[2] is None and s.incarnation >= watch[0] and s.step > watch[1]:
                self.watches[s.robot_id] = (watch[0], watch[1], time.monotonic())
        if self.on_step is not None:
            self.on_step(s.step)

    def on_report(self, sample: zenoh.Sample) -> None:
        try:
            r = msg.decode_report(sample.payload.to_bytes())
        except msg.MessageError:
            with self.lock:
                self.dropped += 1
            return
        with self.lock:
            if r.robot_id in self.scn.index_of:
                self.reports[r.robot_id] = r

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
        )


def _swarm_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "swarm", *args]


class Launcher:
    def __init__(self, scn: Scenario, *, mode: str, work_dir: Path, connect: str | None = None,
                 external_agents: bool = False, step_timeout_s: float = STEP_TIMEOUT_S,
                 join_timeout_s: float | None = None, namespace: str | None = None, progress=None, status=None,
                 extra_env: dict | None = None, receive_window: float = RECEIVE_WINDOW,
                 viewer: tuple[str, str | None] | None = None, on_failure: str = "restart",
                 max_restarts: int = MAX_RESTARTS, faults: list[Fault] = (), when_exhausted: str = "fail",
                 repair: str = "chain", secure: Path | None = None, zenoh_config: str | None = None,
                 keep_serving: bool = False, plants: dict | None = None):
        self.scn, self.mode, self.work_dir = scn, mode, work_dir
        self.connect, self.external_agents = connect, external_agents
        self.step_timeout_s = step_timeout_s
        self.receive_window = receive_window
        self.viewer = viewer  # (sink, target) of `swarm viewer`, or None
        self.keep_serving = keep_serving and viewer is not None and viewer[0] == "serve"  # outlives the run
        self.finished = False  # the run went to its end (a kept viewer then serves it)
        self.on_failure, self.max_restarts = on_failure, max_restarts
        self.when_exhausted, self.repair = when_exhausted, repair
        # secure (swarm secure init): the router's configuration holds the access control; every process started
        # here joins with its own identity (certificate); zenoh_config: this process's own configuration only
        self.secure = None if secure is None else Path(secure).resolve()
        self.zenoh_config = zenoh_config
        self.final_scenario = scn  # what happened (membership and graph changes), once the run is over
        self.membership: list[dict] = []
        self.absent: Absentees | None = None
        self.faults = sorted(faults, key=lambda f: f.at_s)
        self._observer_gone = False
        self.join_timeout_s = join_timeout_s if join_timeout_s is not None else 30.0 + 0.5 * len(scn.robots)
        self.keys = Keys(namespace or f"run-{secrets.token_hex(4)}")
        self.progress = progress
        self.status = status or (lambda line: None)
        self.reports: list[dict] = []
        self.restarts: list[msg.Restart] = []
        # robot-side processes do no linear algebra: one BLAS thread saves a third of their start-up CPU
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", **(extra_env or {})}
        self.supervisor = Supervisor(work_dir / "logs", env, label=self.keys.ns)
        self.endpoint = ""
        self.started = False
        self.planner_state: dict | None = None
        self.collected = Collected(scn, mode=mode, checkpoints=on_failure != "fail")
        self.collected.on_step = self._fire_faults
        self._fault_lock = threading.Lock()
        self._pending_faults = list(self.faults)
        self._restarted_at: dict[int, float] = {}  # index in self.restarts -> when, until resumed
        self._remote_gone: dict[int, float] = {}  # remote robot -> since when its token is gone
        self._leaving: dict[int, int] = {}  # lost robot running once more (lockstep) -> the step it is out from
        self._presence: Presence | None = None
        self.robot_addresses: dict[int, str] = {}  # where each robot joined from (named if it cannot be reached)
        self._answers: dict[tuple, tuple] = {}  # (role, id) -> (asker, the resume answer it got)
        self.partitions: list[dict] = []  # the robots the topology manager could not hear, and when
        self.plants = plants or {}  # robot id -> agents.plant.PlantSpec of a robot not driving its own simulation
        self.plant_events: list[dict] = []  # what the robots' plants reported (a ROS 2 robot's stale pose)

    # ---- processes ----------------------------------------------------------------------------------------
    def _identity(self, ident: str) -> list[str]:
        return [] if self.secure is None else ["--zenoh-config", str(self.secure / f"{ident}.json5")]

    def _common(self, ident: str) -> list[str]:
        return ["--connect", self.endpoint, "--namespace", self.keys.ns, "--step-timeout", str(self.step_timeout_s),
                *self._identity(ident)]

    def _start_children(self, scenario_file: Path) -> None:
        sup, keys = self.supervisor, self.keys
        sup.spawn("topology", _swarm_command("topology", *self._common("topology"), "--scenario", str(scenario_file)),
                  keys.alive("topology"))
        sup.spawn("reference", _swarm_command("reference", *self._common("reference")), keys.alive("reference"))
        if not self.external_agents:
            for rid in self.scn.robot_ids:
                self._spawn_robot(rid)
        if self.viewer is not None:
            sink, target = self.viewer
            flag = {"save": ["--save", str(target)], "spawn": ["--spawn"],
                    "serve": ["--serve", str(target)] + (["--keep-serving"] if self.keep_serving else []),
                    "connect": ["--connect-viewer"] + ([target] if target else [])}[sink]
            sup.spawn("viewer", _swarm_command("viewer", "--connect", self.endpoint, "--namespace", keys.ns,
                                               *self._identity("observer"), *flag),
                      keys.alive("viewer"), observer=True)

    def _watch_observer(self) -> None:
        c = self.supervisor.children.get("viewer")
        if c is not None and not self._observer_gone and c.proc.poll() is not None:
            self._observer_gone = True
            self.status(f"warning: the viewer (pid {c.proc.pid}) exited with code {c.proc.returncode}; the run goes on")

    def stop_children(self) -> None:
        """All of them; a kept web viewer (--keep-serving) only if the run did not finish (it serves a finished one)."""
        self.supervisor.stop_all(keep=["viewer"] if self.keep_serving and self.finished else [])

    def serve_finished_run(self) -> None:
        """--keep-serving: the viewer goes on serving the run's recording; wait for it until Ctrl-C (or its end),
        then stop it."""
        c = self.supervisor.children.get("viewer")
        try:
            if c is not None and c.proc.poll() is None:
                c.proc.wait()
        except KeyboardInterrupt:
            pass
        finally:
            self.supervisor.stop_all()

    # ---- faults and failures ------------------------------------------------------------------------------
    def _fire_faults(self, step: int) -> None:
        """From the sample callback: send each injected fault whose time the swarm has reached."""
        if not self._pending_faults:
            return
        with self._fault_lock:
            due = [f for f in self._pending_faults if step * self.scn.dt >= f.at_s - 1e-9]
            self._pending_faults = [f for f in self._pending_faults if f not in due]
        for f in due:
            self.supervisor.signal(f.process, f.signal)

    def _at_step(self, name: str) -> int:
        """A robot: its newest checkpoint (where it resumes from at the latest); others: how far the swarm got."""
        if name.startswith("robot "):
            return max(0, int(self.collected.last_step[self.scn.index_of[int(name.split()[1])]]))
        return max(0, self.collected.swarm_step())

    def _handle(self, failure: Failure, now: float, session: zenoh.Session) -> None:
        c, cause = failure.child, failure.cause
        pid = c.proc.pid
        if cause == "hung":
            why = "hung (its liveliness token went away while the process was still there)"
        elif c.proc.returncode >= 0:
            why = f"exited with code {c.proc.returncode}"
        else:
            why = f"was killed by signal {-c.proc.returncode}"
        record = msg.Restart(process=c.name, pid=pid, new_pid=None, cause=cause, at_step=self._at_step(c.name),
                             detected_after_s=now - failure.symptom_at, resumed_after_s=None)
        robot = c.name.startswith("robot ")
        exhausted = c.restarts >= self.max_restarts
        if robot and not c.leaving and (self.on_failure == "drop" or (self.on_failure == "restart" and exhausted
                                                                      and self.when_exhausted == "drop")):
            self._lose(int(c.name.split()[1]), f"{c.name} (pid {pid}) {why}", record, child=c, session=session)
            return
        if self.on_failure == "fail" or exhausted:
            self.restarts.append(record)
            if cause == "hung":
                c.proc.kill()
            tail = c.tail()
            limit = f" (restarted {c.restarts} times already: --max-restarts {self.max_restarts})" if (
                self.on_failure != "fail") else ""
            raise LaunchError(f"{c.name} (pid {pid}) {why}{limit}" + (f": {tail}" if tail else ""))
        self._restart(c, record, now, session)

    def _restart(self, c, record: msg.Restart, now: float, session: zenoh.Session) -> None:
        if c.name.startswith("robot "):
            rid = int(c.name.split()[1])
            with self.collected.lock:  # resumed once its new incarnation reports a step past where it had got
                self.collected.watches[rid] = (self.collected.checkpoints.incarnation[rid] + 1, record.at_step, None)
        new_pid = self.supervisor.restart(c)
        record = dataclasses.replace(record, new_pid=new_pid)
        self.restarts.append(record)
        self._restarted_at[len(self.restarts) - 1] = now
        session.put(self.keys.supervisor_event, msg.encode_restart(record))
        self.status(f"restart: {c.name} (pid {record.pid} -> {new_pid}) {record.cause} at step {record.at_step}, "
                    f"detected after {record.detected_after_s:.2f} s ({c.restarts} of {self.max_restarts})")

    def _lose(self, rid: int, why: str, record: msg.Restart | None, *, child=None, session=None) -> None:
        """A robot gone for good: out of the team (agents.absent). In lockstep it runs once more until it is out
        (its own process restarted, or, for a robot started elsewhere, one started here); in realtime it is out
        from a moment later and the launcher stands in for its samples."""
        c = self.collected
        with c.lock:
            col = self.scn.index_of[rid]
            active, checkpoint = bool(c.last_active[col]), c.checkpoints.newest(rid)
            incarnation = c.checkpoints.incarnation[rid]

        def run_until_out() -> None:
            local = child if child is not None else self._spawn_robot(rid)
            local.leaving = True
            if child is not None:
                self._restart(child, record, time.monotonic(), session)

        if self.mode != "lockstep":
            if child is not None:
                child.dropped = True
                if child.proc.poll() is None:
                    child.proc.kill()
            if record is not None:
                self.restarts.append(record)
            with c.lock:
                c.excused.add(rid)
        try:
            answer = self.absent.lose(rid, active=active, checkpoint=checkpoint, incarnation=incarnation,
                                      run_until_out=run_until_out)
        except DropRefused as exc:
            raise LaunchError(f"{why}; it cannot be taken out of the team: {exc}") from None
        if self.mode == "lockstep" and answer["from_step"] < self.scn.steps:
            self._leaving[rid] = answer["from_step"]
        edges = answer.get("edges_added") or []
        repaired = f"; repaired with {', '.join(f'{a}-{b}' for a, b, *_ in edges)}" if edges else ""
        self.status(f"lost: {why}; out of the team from step {answer['from_step']}{repaired}")

    def _spawn_robot(self, rid: int):
        """A robot process here (also for a robot started elsewhere that is gone: it runs until the team lets it
        go)."""
        plant = self.plants.get(rid)
        drive = [] if plant is None else ["--plant", plant.kind, "--ros-namespace", plant.namespace,
                                          "--ros-domain", str(plant.domain),
                                          *(["--pose-topic", plant.pose_topic] if plant.pose_topic else [])]
        return self.supervisor.spawn(f"robot {rid}", _swarm_command("agent", *self._common(f"robot-{rid}"),
                                                                    "--robot-id", str(rid),
                                                                    "--receive-window", str(self.receive_window),
                                                                    *drive),
                                     self.keys.alive("robot", rid))

    def _on_robot_event(self, sample: zenoh.Sample) -> None:
        try:
            rid, step, text = msg.decode_robot_event(sample.payload.to_bytes())
        except msg.MessageError:
            return
        self.plant_events.append({"robot": rid, "step": step, "t": step * self.scn.dt, "text": text})
        self.status(f"robot {rid} at t = {step * self.scn.dt:.2f} s: {text}")

    def _resolve_restarts(self, now: float) -> None:
        """Fill in resumed_after_s: a robot works again once its new incarnation has a sample past the step it
        had got to; the reference and the topology manager once their token is back."""
        for i, at in list(self._restarted_at.items()):
            r = self.restarts[i]
            seen = None
            if r.process.startswith("robot "):
                watch = self.collected.watches.get(int(r.process.split()[1]))
                seen = watch[2] if watch is not None else None
            elif self.supervisor.children[r.process].token_seen:
                seen = now
            if seen is not None:
                self.restarts[i] = dataclasses.replace(r, resumed_after_s=max(0.0, seen - at))
                del self._restarted_at[i]

    # ---- what the children ask of the launcher -------------------------------------------------------------
    def _on_resume(self, query: zenoh.Query) -> None:
        with query:
            parsed = self.keys.parse_resume(str(query.key_expr))
            if parsed is None:
                query.reply_err(f"no such process: {query.key_expr}")
                return
            role, rid = parsed
            try:
                asker = msg.decode_asker(query.payload.to_bytes() if query.payload is not None else b"")
            except msg.MessageError:
                asker = None
            if role == "robot" and asker is not None:
                self.robot_addresses[rid] = asker[2]
            c = self.collected
            with c.lock:
                earlier = self._answers.get(parsed)
                if asker is not None and earlier is not None and earlier[0] == asker:
                    # the same process asking again (its first answer came after its query timed out): the same
                    # answer, or a second restart would be counted and its samples taken for an older incarnation's
                    query.reply(str(query.key_expr), earlier[1])
                    return
                started = self.started
                if started and c.checkpoints is None:
                    query.reply_err("this run does not restart processes (--on-failure fail)")
                    return
                if role == "robot":
                    if rid not in self.scn.index_of:
                        query.reply_err(f"robot {rid} is not a robot of scenario {self.scn.name!r}")
                        return
                    if rid in self._leaving and not self._is_child(f"robot {rid}", query):
                        return  # lost, its last run not over: a new process for it is answered once it is out
                    if self._presence is not None and self.keys.alive("robot", rid) in self._presence.alive:
                        query.reply_err(f"robot {rid} is running already (another process holds its token)")
                        return
                    out = self.absent is not None and started and rid in self.absent.standing
                    standing = self.absent.rejoining(rid, c.checkpoints.incarnation[rid] + 1) if out else None
                    if standing is not None:
                        # out of the team for good: it may join again (it asks the topology manager next); its
                        # stand-in goes on, as this new incarnation, until it joins
                        _, _, inc = c.checkpoints.resume(rid)
                        c.excused.discard(rid)
                        answer = msg.Resume(True, inc, standing.from_step, list(standing.state), c.swarm_step(),
                                            absent=True)
                    elif started:
                        step, state, inc = c.checkpoints.resume(rid)
                        answer = msg.Resume(True, inc, step, list(state), c.swarm_step())
                    else:
                        answer = msg.Resume(False)
                elif role == "reference":
                    answer = msg.Resume(started, step=c.checkpoints.floor if started else 0,
                                        swarm_step=c.swarm_step())
                else:
                    answer = msg.Resume(started, planner=self.planner_state)
                payload = msg.encode_resume(answer)
                if asker is not None:
                    self._answers[parsed] = (asker, payload)
            query.reply(str(query.key_expr), payload)

    def _is_child(self, name: str, query: zenoh.Query) -> bool:
        """Whether the query comes from the process this launcher runs as `name`."""
        try:
            host, pid, _ = msg.decode_asker(query.payload.to_bytes() if query.payload is not None else b"")
        except msg.MessageError:
            return False
        child = self.supervisor.children.get(name)
        return child is not None and host == socket.gethostname() and child.proc.pid == pid

    def _on_partition(self, sample: zenoh.Sample) -> None:
        try:
            unheard = msg.decode_partition(sample.payload.to_bytes())
        except msg.MessageError:
            return
        step = self.collected.swarm_step()
        if self.partitions and self.partitions[-1]["healed_at_step"] is None:
            self.partitions[-1]["healed_at_step"] = step
        if unheard:
            self.partitions.append({"unheard": unheard, "at_step": step, "healed_at_step": None})
            self.status(f"partition: the topology manager cannot hear robot{'s' if len(unheard) > 1 else ''} "
                        f"{', '.join(map(str, unheard))} (at step {step})")
        elif self.partitions:
            self.status(f"partition healed at step {step}")

    def _on_planner_state(self, sample: zenoh.Sample) -> None:
        try:
            state = msg.decode_planner_state(sample.payload.to_bytes())
        except msg.MessageError:
            return
        with self.collected.lock:
            old = self.planner_state
            rank = lambda st: (len(st["changes"]), len(st["overrides"]), st["issued_until"])  # noqa: E731
            if old is None or rank(state) >= rank(old):
                self.planner_state = state
                if self.absent is not None:
                    for step, rid, kind, _ in state["changes"]:
                        if kind == "joined":
                            self.absent.joined(rid, step)

    # ---- the run ------------------------------------------------------------------------------------------
    def run(self) -> tuple[Trajectory, float, dict]:
        from swarm.transport import JoinError, free_loopback_endpoint, open_client, open_router

        self._launched = time.perf_counter()
        self.work_dir.mkdir(parents=True, exist_ok=True)
        scenario_file = self.work_dir / "scenario.toml"
        scenario_file.write_text(scenario_to_toml(self.scn), encoding="utf-8")
        try:
            if self.connect:
                self.endpoint = self.connect
                own = str(self.secure / "launcher.json5") if self.secure else self.zenoh_config
                try:
                    session = open_client(self.connect, connect_timeout_ms=int(CONNECT_TIMEOUT_S * 1000),
                                          config_file=own)
                except JoinError as exc:
                    raise LaunchError(f"--connect: {exc}") from None
                with session:
                    return self._run_in(session, lambda: self._start_children(scenario_file), embedded=False)
            # children first: forking is cheaper before this process has a router's threads and memory, and they
            # import while the router opens (their connect retries until it is up)
            self.endpoint = free_loopback_endpoint("tls" if self.secure else "tcp")
            self._start_children(scenario_file)
            own = str(self.secure / "router.json5") if self.secure else self.zenoh_config
            with open_router([self.endpoint], config_file=own) as session:
                return self._run_in(session, lambda: None, embedded=True)
        finally:
            self.stop_children()

    def _run_in(self, session: zenoh.Session, start_children, *, embedded: bool) -> tuple[Trajectory, float, dict]:
        keys, scn, collected = self.keys, self.scn, self.collected
        # what the children ask and tell the launcher first, then its token (they wait for it before asking).
        # Plain callbacks run on a Python thread of their own: in the embedded router, a callback on zenoh's network
        # thread would hold up routing for the whole swarm whenever it waits for the GIL
        decls = [
            session.declare_queryable(keys.all_resume, self._on_resume),
            session.declare_subscriber(keys.topology_state, self._on_planner_state),
            session.declare_subscriber(keys.topology_partition, self._on_partition),
            session.declare_subscriber(keys.all_samples, collected.on_sample),
            session.declare_subscriber(keys.all_reports, collected.on_report),
            session.declare_subscriber(keys.robot_event("*"), self._on_robot_event),
        ]
        presence = self._presence = Presence(session, keys, router_timeout_s=self.step_timeout_s)
        record_every = scn.record_every
        self.absent = Absentees(session, keys, scn, mode=self.mode, repair=self.repair,
                                checkpoint_every=lambda k: k % record_every == 0 or k % CHECKPOINT_MAX_STEPS == 0
                                or k == scn.steps, record=lambda payload: collected.take(payload, own=True))
        launcher_token = session.liveliness().declare_token(keys.launcher_token(embedded))
        start_children()
        self._link = _Link(session, embedded, self.endpoint, self.step_timeout_s)

        # robots started elsewhere that the schedule brings in later need not be there at the start
        at_start = scn.membership.active_at(0)
        waited_for = [r for r, a in zip(scn.robot_ids, at_start) if a or not self.external_agents]
        wanted = {keys.alive("topology"), keys.alive("reference")} | {keys.alive("robot", r) for r in waited_for}
        deadline = time.monotonic() + self.join_timeout_s
        while True:
            with presence.cond:
                missing = wanted - presence.alive
                if not missing:
                    break
                presence.cond.wait(0.1)
            self._supervise(session, presence)
            if time.monotonic() > deadline:
                names = sorted(keys.alive_name(k) for k in missing)
                raise LaunchError(f"timed out after {self.join_timeout_s:g} s waiting for {', '.join(names[:10])}"
                                  f"{' ...' if len(names) > 10 else ''} to join")

        if self.viewer is not None:
            # the viewer is an observer: wait a little for it to subscribe, so the recording has the start, but
            # never let it hold up the run
            viewer_deadline = time.monotonic() + VIEWER_JOIN_S
            viewer_child = self.supervisor.children["viewer"]
            with presence.cond:
                while (keys.alive("viewer") not in presence.alive and time.monotonic() < viewer_deadline
                       and viewer_child.proc.poll() is None):
                    presence.cond.wait(0.1)
                joined = keys.alive("viewer") in presence.alive
            if not joined:
                self.status(f"warning: the viewer did not join within {VIEWER_JOIN_S:g} s; starting without it")
        self.status(f"{len(wanted)} processes joined {time.perf_counter() - self._launched:.2f} s after launch; "
                    f"running {scn.name} ({self.mode}, {len(scn.robots)} robots, namespace {keys.ns})")
        lead_s = 0.3 if self.mode == "realtime" else 0.0
        self.absent.start_wall_s = time.time() + lead_s
        if self.external_agents:
            with presence.cond:
                missing = [r for r in scn.robot_ids if keys.alive("robot", r) not in presence.alive]
            initial = initial_state(*scn.initial_poses)
            for rid in missing:  # not there yet: stood in for, out of the team, until it comes
                self.absent.stand_in(rid, 0, initial[:, scn.index_of[rid]].tolist(), 0)
                collected.excused.add(rid)
        with collected.lock:
            self.started = True
            start_token = session.liveliness().declare_token(keys.start_token(self.mode, self.absent.start_wall_s))
        started = time.perf_counter()
        self.startup_s = started - self._launched
        all_reported_at = None
        next_hole_check = time.monotonic() + HOLE_CHECK_S
        while not collected.complete():
            with presence.cond:
                presence.cond.wait(SUPERVISE_POLL_S)  # ok-sleep: supervision poll; data arrives by callback
            with collected.lock:
                reported = set(collected.reports)
                done_steps = int(collected.last_step.min())
            for rid in reported:
                child = self.supervisor.children.get(f"robot {rid}")
                if child is not None:
                    child.finished = True
            if len(reported) == len(scn.robots):
                # every robot has finished: its samples were sent before its report, so they are due now
                all_reported_at = all_reported_at or time.monotonic()
                if time.monotonic() - all_reported_at > SAMPLES_GRACE_S:
                    raise LaunchError(f"samples never arrived from {collected.missing_summary()} (the robots "
                                      f"finished {SAMPLES_GRACE_S:g} s ago)")
            self._supervise(session, presence, reported)
            self._keep_the_team(session)
            if time.monotonic() > next_hole_check:
                self._fetch_missed_samples(session)
                next_hole_check = time.monotonic() + HOLE_CHECK_S
            if self.progress is not None:
                self.progress(max(0, done_steps))
        wall = time.perf_counter() - started
        self._resolve_restarts(time.monotonic())
        self._record_what_happened()
        self._watch_observer()
        done_token = session.liveliness().declare_token(keys.alive("done"))
        for c in self.supervisor.children.values():
            if c.name == "viewer" and self.keep_serving:
                # it does not exit: it has logged and flushed everything once its token is gone
                try:
                    presence.wait_for(lambda alive: keys.alive("viewer") not in alive or c.proc.poll() is not None,
                                      VIEWER_EXIT_WAIT_S, "the viewer")
                except RunAborted:
                    self.status(f"warning: the viewer did not finish within {VIEWER_EXIT_WAIT_S:g} s; it may lack "
                                "the end of the run")
                continue
            try:
                c.proc.wait(timeout=VIEWER_EXIT_WAIT_S if c.observer else EXIT_WAIT_S)
            except Exception:
                pass
        del decls, launcher_token, start_token, done_token
        result = collected.trajectory(self.final_scenario), wall, self._extras(collected)
        self.finished = True
        return result

    def _keep_the_team(self, session: zenoh.Session) -> None:
        """Each supervision tick: the team's progress for robots out of it, a lost robot that has run until it
        is out (it is stopped, and stood in for), the absent robots' samples, and an absent robot that its
        schedule is about to bring in (it never came: lost from then)."""
        c = self.collected
        for rid, out_from in list(self._leaving.items()):
            with c.lock:
                col = self.scn.index_of[rid]
                gone = c.last_step[col] >= out_from and not c.last_active[col]
                if gone:
                    step, state = c.checkpoints.newest(rid)
                    incarnation = c.checkpoints.incarnation[rid]
                    c.excused.add(rid)
            if gone:
                child = self.supervisor.children[f"robot {rid}"]
                child.dropped = True
                child.proc.terminate()
                self.absent.stand_in(rid, step + 1, state, incarnation)
                del self._leaving[rid]
        team = self.collected.team_step()
        session.put(self.keys.supervisor_progress, msg.encode_progress(team))
        try:
            for answer in self.absent.take_out_if_due(team):
                self.status(f"lost: robot {answer['robot']} never came; out of the team from step "
                            f"{answer['from_step']}")
        except DropRefused as exc:
            raise LaunchError(f"a robot the schedule brings in never came and cannot be taken out: {exc}") from None
        self.absent.publish_up_to(self.collected.swarm_step() + 2 * self.scn.record_every)

    def _record_what_happened(self) -> None:
        """The run as it happened: the scenario with its membership and graph changes (swarm simulate replays
        it), and the membership changes for metrics.json."""
        if self.planner_state is None:
            return
        planner = TopologyPlanner(self.scn)
        planner.restore(self.planner_state)
        self.final_scenario = planner.as_scenario()
        self.membership = planner.membership_records()

    def _supervise(self, session: zenoh.Session, presence: Presence, reported: set[int] = frozenset()) -> None:
        """One look at everything that can fail: this launcher's router link, its children, remote robots."""
        now = time.monotonic()
        self._link.check(now)
        with presence.cond:
            alive = set(presence.alive)
            gone = set(presence.gone)
        for failure in self.supervisor.failures(alive, now, self._link.ok_since):
            self._handle(failure, now, session)
        self._resolve_restarts(now)
        self._watch_observer()
        if self.external_agents and self.started:
            self._watch_remote_robots(alive, gone, reported, now)

    def _watch_remote_robots(self, alive, gone, reported, now) -> None:
        """Robots started elsewhere cannot be restarted from here: one whose token is gone must come back by
        itself (a restart on its host, a link that returns) within --step-timeout, or the run ends."""
        for rid in self.scn.robot_ids:
            key = self.keys.alive("robot", rid)
            if rid in self.collected.excused:
                continue
            if key in alive or rid in reported or key not in gone or self._link.ok_since is None:
                self._remote_gone.pop(rid, None)
                continue
            since = self._remote_gone.setdefault(rid, now)
            if self.on_failure == "fail" or now - since > self.step_timeout_s:
                extra = "" if self.on_failure == "fail" else f" and did not come back within {self.step_timeout_s:g} s"
                if self.on_failure == "drop" or (self.on_failure == "restart" and self.when_exhausted == "drop"):
                    self._remote_gone.pop(rid, None)
                    self._lose(rid, f"robot {rid} left the swarm{extra}", None)
                    continue
                if self.on_failure == "fail":
                    raise LaunchError(f"robot {rid} left the swarm before the end of the run (its liveliness token "
                                      f"disappeared at about step {int(self.collected.last_step[self.scn.index_of[rid]])})")
                raise LaunchError(self._unreachable_line())

    def _unreachable_line(self) -> str:
        """The robots started elsewhere that cannot be reached, with where they joined from."""
        gone = sorted(self._remote_gone)
        hosts: dict[str, list[int]] = {}
        for rid in gone:
            hosts.setdefault(self.robot_addresses.get(rid) or "an unknown host", []).append(rid)
        where = "; ".join(f"{addr} (robot{'s' if len(ids) > 1 else ''} {', '.join(map(str, ids))})"
                          for addr, ids in hosts.items())
        return (f"robot{'s' if len(gone) > 1 else ''} {', '.join(map(str, gone))} could not be reached for "
                f"{self.step_timeout_s:g} s (--step-timeout), from the router at {self.endpoint}: joined from {where}")

    def _fetch_missed_samples(self, session: zenoh.Session) -> None:
        """Samples and reports lost on the way (the router was away for a moment) are asked again from their
        robot: samples below its newest (all of them once it has reported), and the report of a robot that may
        have finished."""
        def on_reply(handle, reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                handle(reply.ok)

        c = self.collected
        for rid, lo, hi in c.holes(margin_steps=2 * self.scn.record_every):
            session.get(range_selector(self.keys.robot_sample(rid), lo, hi), partial(on_reply, c.on_sample),
                        timeout=QUERY_TIMEOUT_S, consolidation=zenoh.ConsolidationMode.NONE)
        for rid in c.unreported_finished():
            session.get(self.keys.robot_report(rid), partial(on_reply, c.on_report), timeout=QUERY_TIMEOUT_S)

    def _extras(self, collected: Collected) -> dict:
        reports = [collected.reports[r] for r in self.scn.robot_ids if r in collected.reports]
        self.reports = [{k: getattr(r, k) for k in msg.Report.__dataclass_fields__ if k != "age_hist"} for r in reports]
        out = {
            "robot_pids": {str(r.robot_id): r.pid for r in reports},
            "max_robot_rss_mb": max(r.peak_rss_mb for r in reports),
            "launcher_peak_rss_mb": peak_rss_mb(),
            "dropped_messages": sum(r.dropped for r in reports) + collected.dropped,
            "resent_messages": sum(r.pulls for r in reports),
            "startup_seconds": self.startup_s,
            "restarts": [dataclasses.asdict(r) for r in self.restarts],
            "membership": self.membership,
            "partitions": self.partitions,
            "checkpoints_held": collected.checkpoints.held if collected.checkpoints is not None else 0,
            "endpoint": self.endpoint,
            "namespace": self.keys.ns,
        }
        if any(r.plant != "sim" for r in reports):
            out["plants"] = {str(r.robot_id): r.plant for r in reports}
            out["stale_pose_steps"] = {str(r.robot_id): r.stale_steps for r in reports if r.plant != "sim"}
            out["plant_events"] = self.plant_events
        if self.mode == "realtime":
            hist = np.sum([np.asarray(r.age_hist, dtype=np.int64) for r in reports], axis=0)
            bin_s = reports[0].age_bin_s
            total_steps = sum(r.steps for r in reports)
            late = sum(r.late_steps for r in reports)
            out["late_steps"] = late
            out["late_fraction"] = late / total_steps if total_steps else 0.0
            # the pace of the slowest robot: its simulated time over its wall time from its first tick (1 = real
            # time; a robot that falls behind its ticks catches up no faster than it can step)
            paces = [r.steps * self.scn.dt / r.wall_seconds for r in reports if r.steps > 0 and r.wall_seconds > 0]
            out["pace"] = min(paces) if paces else None
            out["neighbour_age_ms"] = {"median": _hist_quantile(hist, bin_s, 0.5) * 1e3,
                                       "p90": _hist_quantile(hist, bin_s, 0.9) * 1e3,
                                       "p99": _hist_quantile(hist, bin_s, 0.99) * 1e3,
                                       "max": float(np.flatnonzero(hist)[-1] * bin_s * 1e3) if hist.any() else 0.0}
            out["stale_fraction"] = float(hist[1:].sum() / hist.sum()) if hist.sum() else 0.0
        return out


class _Link:
    """The launcher's own link to its router (a client of an external one): down longer than the step timeout
    ends the run with one line naming the endpoint."""

    def __init__(self, session: zenoh.Session, embedded: bool, endpoint: str, timeout_s: float):
        self.session, self.embedded, self.endpoint, self.timeout_s = session, embedded, endpoint, timeout_s
        self.ok_since: float | None = float("-inf") if embedded else time.monotonic()
        self.lost_at: float | None = None

    def check(self, now: float) -> None:
        if self.embedded:
            return
        if self.session.info.routers_zid():
            if self.ok_since is None:
                self.ok_since = now
            self.lost_at = None
            return
        self.ok_since = None
        self.lost_at = self.lost_at or now
        if now - self.lost_at > self.timeout_s:
            raise LaunchError(f"the zenoh router at {self.endpoint} has not answered for {self.timeout_s:g} s "
                              f"(--step-timeout); every process of the run was stopped")


def _hist_quantile(hist: np.ndarray, bin_s: float, q: float) -> float:
    c = np.cumsum(hist)
    if c[-1] == 0:
        return 0.0
    return float(np.searchsorted(c, q * c[-1]) * bin_s)
