"""`swarm run`: start a distributed swarm, supervise it, collect the run.

Embedded (the default): this process is the zenoh router, listening on a free loopback port with multicast
scouting off; it starts the topology manager, the reference and one `swarm agent` process per robot, waits for all
of them on liveliness, gives the start signal, records every robot's samples, and gives the done signal once it
has them all. With `connect`, it joins an existing router instead (and with `external_agents`, waits for robots
started elsewhere, e.g. on other hosts).

Any child that dies ends the run at once with its name; Ctrl-C or SIGTERM stops every child within a couple of
seconds.
"""

from __future__ import annotations

import os
import secrets
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from agents.common import Presence
from agents.process_cli import DEFAULT_RECEIVE_WINDOW
from swarm import messages as msg
from swarm.keys import Keys
from swarm.reference import THETA0, X0, Y0, reference_table
from swarm.scenario import Scenario, scenario_to_toml
from swarm.simulate import Trajectory

TERMINATE_GRACE_S = 1.5
VIEWER_JOIN_S = 10.0
SAMPLES_GRACE_S = 5.0
SUPERVISE_POLL_S = 0.05  # how often the launcher looks at its children


class LaunchError(RuntimeError):
    """The distributed run failed; the message names the process and what happened."""


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    log_path: Path
    observer: bool = False  # the viewer: its death is reported, it does not end the run

    def tail(self, lines: int = 5) -> str:
        try:
            text = self.log_path.read_text(encoding="utf-8", errors="replace").strip().splitlines()
        except OSError:
            return ""
        return " | ".join(text[-lines:])


@dataclass
class Collected:
    """Samples and reports as they arrive (written from zenoh callbacks)."""

    scn: Scenario
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self):
        self.record_steps = self.scn.record_steps()
        self.row = {int(k): r for r, k in enumerate(self.record_steps)}
        m = len(self.scn.robots)
        self.pose = np.full((3, len(self.record_steps), m), np.nan)
        self.filled = 0
        self.last_step = np.full(m, -1)
        self.reports: dict[int, msg.Report] = {}
        self.dropped = 0

    def on_sample(self, sample: zenoh.Sample) -> None:
        try:
            s = msg.decode_sample(sample.payload.to_bytes())
        except msg.MessageError:
            with self.lock:
                self.dropped += 1
            return
        col = self.scn.index_of.get(s.robot_id)
        row = self.row.get(s.step)
        with self.lock:
            if col is None or row is None:
                self.dropped += 1
                return
            if np.isnan(self.pose[0, row, col]):
                self.filled += 1
            self.pose[:, row, col] = s.pose
            self.last_step[col] = max(self.last_step[col], s.step)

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

    def missing_summary(self) -> str:
        with self.lock:
            holes = np.isnan(self.pose[0])
        parts = []
        for col in np.flatnonzero(holes.any(axis=0))[:5]:
            steps = self.record_steps[holes[:, col]]
            parts.append(f"robot {self.scn.robot_ids[col]} (steps {', '.join(map(str, steps[:5]))}"
                         f"{' ...' if len(steps) > 5 else ''})")
        return "; ".join(parts)

    def complete(self) -> bool:
        with self.lock:
            return self.filled == self.pose[0].size and len(self.reports) == len(self.scn.robots)

    def trajectory(self) -> Trajectory:
        table = reference_table(self.scn.reference, self.scn.dt, self.scn.steps)[self.record_steps]
        return Trajectory(
            t=self.record_steps * self.scn.dt,
            x=self.pose[0].copy(),
            y=self.pose[1].copy(),
            theta=self.pose[2].copy(),
            ref=table[:, [X0, Y0, THETA0]].copy(),
        )


def _swarm_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "swarm", *args]


class Launcher:
    def __init__(self, scn: Scenario, *, mode: str, work_dir: Path, connect: str | None = None,
                 external_agents: bool = False, step_timeout_s: float = 10.0, join_timeout_s: float | None = None,
                 namespace: str | None = None, progress=None, status=None, extra_env: dict | None = None,
                 receive_window: float = DEFAULT_RECEIVE_WINDOW, viewer: tuple[str, str | None] | None = None):
        self.scn, self.mode, self.work_dir = scn, mode, work_dir
        self.connect, self.external_agents = connect, external_agents
        self.step_timeout_s = step_timeout_s
        self.receive_window = receive_window
        self.viewer = viewer  # (sink, target) of `swarm viewer`, or None
        self._observer_gone = False
        self.join_timeout_s = join_timeout_s if join_timeout_s is not None else 30.0 + 0.5 * len(scn.robots)
        self.keys = Keys(namespace or f"run-{secrets.token_hex(4)}")
        self.progress = progress
        self.status = status or (lambda line: None)
        self.reports: list[dict] = []
        self.children: list[Child] = []
        # robot-side processes do no linear algebra: one BLAS thread saves a third of their start-up CPU
        self.env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", **(extra_env or {})}
        self.endpoint = ""

    # ---- processes ----------------------------------------------------------------------------------------
    def _spawn(self, name: str, args: list[str], observer: bool = False) -> None:
        log_dir = self.work_dir / "logs"
        log_dir.mkdir(parents=True, exist_ok=True)
        log_path = log_dir / f"{name.replace(' ', '-')}.log"
        with open(log_path, "wb") as log:
            proc = subprocess.Popen(_swarm_command(*args), stdout=log, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, env=self.env)
        self.children.append(Child(name, proc, log_path, observer))

    def _start_children(self, scenario_file: Path) -> None:
        common = ["--connect", self.endpoint, "--namespace", self.keys.ns]
        self._spawn("topology", ["topology", *common, "--scenario", str(scenario_file)])
        self._spawn("reference", ["reference", *common])
        if not self.external_agents:
            for rid in self.scn.robot_ids:
                self._spawn(f"robot {rid}", ["agent", *common, "--robot-id", str(rid),
                                             "--step-timeout", str(self.step_timeout_s),
                                             "--receive-window", str(self.receive_window)])
        if self.viewer is not None:
            sink, target = self.viewer
            flag = {"save": ["--save", str(target)], "spawn": ["--spawn"], "serve": ["--serve"],
                    "connect": ["--connect-viewer"] + ([target] if target else [])}[sink]
            self._spawn("viewer", ["viewer", *common, *flag], observer=True)

    def _check_children(self, finished_ok: set[str] = frozenset()) -> None:
        for c in self.children:
            code = c.proc.poll()
            if c.observer:
                if code is not None and not self._observer_gone:
                    self._observer_gone = True
                    self.status(f"warning: the {c.name} (pid {c.proc.pid}) exited with code {code}; the run goes on")
                continue
            if code is not None and not (code == 0 and c.name in finished_ok):
                why = f"exited with code {code}" if code >= 0 else f"was killed by signal {-code}"
                tail = c.tail()
                raise LaunchError(f"{c.name} (pid {c.proc.pid}) {why}" + (f": {tail}" if tail else ""))

    def stop_children(self) -> None:
        """SIGTERM everyone, then SIGKILL whoever is still there after the grace period."""
        for c in self.children:
            if c.proc.poll() is None:
                c.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + TERMINATE_GRACE_S
        for c in self.children:
            left = deadline - time.monotonic()
            try:
                c.proc.wait(timeout=max(0.0, left))
            except subprocess.TimeoutExpired:
                c.proc.kill()
                c.proc.wait(timeout=2.0)

    # ---- the run ------------------------------------------------------------------------------------------
    def run(self) -> tuple[Trajectory, float, dict]:
        from swarm.transport import free_loopback_endpoint, open_client, open_router

        self._launched = time.perf_counter()
        self.work_dir.mkdir(parents=True, exist_ok=True)
        scenario_file = self.work_dir / "scenario.toml"
        scenario_file.write_text(scenario_to_toml(self.scn), encoding="utf-8")
        try:
            if self.connect:
                self.endpoint = self.connect
                try:
                    session = open_client(self.connect)
                except zenoh.ZError:
                    raise LaunchError(f"--connect: no zenoh router answers at {self.connect}") from None
                self._start_children(scenario_file)
            else:
                # children first: forking is cheaper before this process has a router's threads and memory, and
                # they import while the router opens (their connect retries until it is up)
                self.endpoint = free_loopback_endpoint()
                self._start_children(scenario_file)
                session = open_router([self.endpoint])
            with session:
                return self._run_in(session)
        finally:
            self.stop_children()

    def _run_in(self, session: zenoh.Session) -> tuple[Trajectory, float, dict]:
        keys, scn = self.keys, self.scn
        collected = Collected(scn)
        # plain callbacks run on a Python thread of their own: in the embedded router, a callback on zenoh's
        # network thread would hold up routing for the whole swarm whenever it waits for the GIL
        subs = [
            session.declare_subscriber(keys.all_samples, collected.on_sample),
            session.declare_subscriber(keys.all_reports, collected.on_report),
        ]
        presence = Presence(session, keys)
        launcher_token = session.liveliness().declare_token(keys.alive("launcher"))

        wanted = {keys.alive("topology"), keys.alive("reference")} | {keys.alive("robot", r) for r in scn.robot_ids}
        deadline = time.monotonic() + self.join_timeout_s
        while True:
            with presence.cond:
                missing = wanted - presence.alive
                if not missing:
                    break
                presence.cond.wait(0.1)
            self._check_children()
            if time.monotonic() > deadline:
                names = sorted(k.split("/alive/")[1] for k in missing)
                raise LaunchError(f"timed out after {self.join_timeout_s:g} s waiting for {', '.join(names[:10])}"
                                  f"{' ...' if len(names) > 10 else ''} to join")

        if self.viewer is not None:
            # the viewer is an observer: wait a little for it to subscribe, so the recording has the start, but
            # never let it hold up the run
            viewer_deadline = time.monotonic() + VIEWER_JOIN_S
            viewer_child = next(c for c in self.children if c.observer)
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
        start_wall = time.time() + lead_s
        start_token = session.liveliness().declare_token(f"{keys.alive('start')}/{self.mode}/{int(start_wall * 1e6)}")
        started = time.perf_counter()
        self.startup_s = started - self._launched
        robot_names = {f"robot {r}" for r in scn.robot_ids}
        reported: set[str] = set()
        all_reported_at = None
        while not collected.complete():
            time.sleep(SUPERVISE_POLL_S)  # ok-sleep: supervision poll; data arrives by callback
            with collected.lock:
                reported = {f"robot {r}" for r in collected.reports}
                done_steps = int(collected.last_step.min())
            if len(reported) == len(robot_names):
                # every robot has finished: its samples were sent before its report, so they are due now
                all_reported_at = all_reported_at or time.monotonic()
                if time.monotonic() - all_reported_at > SAMPLES_GRACE_S:
                    raise LaunchError(f"samples never arrived from {collected.missing_summary()} (the robots "
                                      f"finished {SAMPLES_GRACE_S:g} s ago)")
            self._check_children(finished_ok=reported)
            with presence.cond:
                gone = [k for k in presence.gone if "/alive/robot/" in k]
            for key in gone:
                rid = int(key.rsplit("/", 1)[1])
                if f"robot {rid}" not in reported and f"robot {rid}" in robot_names:
                    self._check_children(finished_ok=reported)
                    raise LaunchError(f"robot {rid} left the swarm before the end of the run (its liveliness token "
                                      f"disappeared at about step {int(collected.last_step[scn.index_of[rid]])})")
            if self.progress is not None:
                self.progress(max(0, done_steps))
        wall = time.perf_counter() - started
        self._check_children(finished_ok=reported | {f"robot {r}" for r in scn.robot_ids})  # the viewer, last
        done_token = session.liveliness().declare_token(keys.alive("done"))
        for c in self.children:
            try:
                c.proc.wait(timeout=15.0 if c.observer else 5.0)  # the viewer finishes its recording
            except subprocess.TimeoutExpired:
                pass
        del subs, launcher_token, start_token, done_token
        return collected.trajectory(), wall, self._extras(collected)

    def _extras(self, collected: Collected) -> dict:
        reports = [collected.reports[r] for r in self.scn.robot_ids]
        self.reports = [{k: getattr(r, k) for k in msg.Report.__dataclass_fields__ if k != "age_hist"} for r in reports]
        out = {
            "robot_pids": {str(r.robot_id): r.pid for r in reports},
            "max_robot_rss_mb": max(r.peak_rss_mb for r in reports),
            "dropped_messages": sum(r.dropped for r in reports) + collected.dropped,
            "resent_messages": sum(r.pulls for r in reports),
            "startup_seconds": self.startup_s,
            "endpoint": self.endpoint,
            "namespace": self.keys.ns,
        }
        if self.mode == "realtime":
            hist = np.sum([np.asarray(r.age_hist, dtype=np.int64) for r in reports], axis=0)
            bin_s = reports[0].age_bin_s
            total_steps = sum(r.steps for r in reports)
            late = sum(r.late_steps for r in reports)
            out["late_steps"] = late
            out["late_fraction"] = late / total_steps if total_steps else 0.0
            out["neighbour_age_ms"] = {"median": _hist_quantile(hist, bin_s, 0.5) * 1e3,
                                       "p90": _hist_quantile(hist, bin_s, 0.9) * 1e3,
                                       "p99": _hist_quantile(hist, bin_s, 0.99) * 1e3,
                                       "max": float(np.flatnonzero(hist)[-1] * bin_s * 1e3) if hist.any() else 0.0}
            out["stale_fraction"] = float(hist[1:].sum() / hist.sum()) if hist.sum() else 0.0
        return out


def _hist_quantile(hist: np.ndarray, bin_s: float, q: float) -> float:
    c = np.cumsum(hist)
    if c[-1] == 0:
        return 0.0
    return float(np.searchsorted(c, q * c[-1]) * bin_s)
