"""Nothing lost when a process dies: `swarm run` restarts what failed, and a lockstep run with restarts still equals
`swarm simulate` on every sample.

Faults are injected by the launcher itself (`--fault ACTION:PROCESS@T`: it fires when the swarm reaches T), so each
test knows exactly what happened and when; the tests then check the trajectory against the simulator and the
`restarts` records in metrics.json. Real processes on loopback, every wait bounded.
"""

from __future__ import annotations

import contextlib
import json
import random
import secrets
import subprocess
import sys
import threading
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from procs import Proc, pids_with, start_router, wait_until
from test_distributed import LOADED_MARGIN_S, assert_same_trajectory, assert_within_realtime_bounds

from agents.defaults import HANG_GRACE_S, LINK_GRACE_S, SUPERVISE_POLL_S, TERMINATE_GRACE_S
from swarm.scenarios import load_scenario, parse_scenario_text, scenario_to_toml
from swarm.wire import messages as msg
from swarm.wire.keys import Keys
from swarm.wire.transport import LEASE_MS, free_loopback_endpoint, open_client


def simulate_to(out, scenario, duration):
    code, _, err = Proc("simulate", scenario, "--duration", duration, "--out", out).finish()
    assert code == 0, err
    return np.load(out / "trajectory.npz")


def run_json(out, scenario, duration, *extra, timeout_s=180):
    p = Proc("run", "--viewer", "none", scenario, "--duration", duration, "--out", out, "--json", *extra)
    code, stdout, err = p.finish(timeout_s=timeout_s)
    assert code == 0, err
    return json.loads(stdout.strip().splitlines()[-1]), err


def assert_restarted(m, process, causes):
    records = [r for r in m["restarts"] if r["process"] == process]
    assert [r["cause"] for r in records] == causes, m["restarts"]
    for r in records:
        assert r["new_pid"] is not None and r["new_pid"] != r["pid"]
        assert r["detected_after_s"] >= 0.0 and r["resumed_after_s"] is not None, r
    return records


def test_a_robot_killed_five_times_comes_out_equal_to_simulate(tmp_path):
    """Robot 3 SIGKILLed five times in one switching run: in the first 100 steps, at the switch to Fig. 7 (step
    500), at two random moments and in the last 100 steps. Each time it resumes from the newest step every robot
    has checkpointed and re-runs the steps after it from its neighbours' kept messages."""
    rng = random.Random(8)  # the random moments are fixed for the test to be repeatable
    moments = [0.03, 0.5, round(rng.uniform(0.7, 1.6), 3), round(rng.uniform(1.7, 2.8), 3), 2.93]
    faults = [a for t in moments for a in ("--fault", f"kill:robot-3@{t}")]
    m, err = run_json(tmp_path / "run", "paper-switching", 3.0, "--max-restarts", "5", *faults)
    assert_same_trajectory(simulate_to(tmp_path / "sim", "paper-switching", 3.0),
                           np.load(tmp_path / "run" / "trajectory.npz"))
    records = assert_restarted(m, "robot 3", ["killed by signal 9"] * 5)
    # robot 3's last checkpoint (every 10 steps) before each kill; a kill lands a few steps after the launcher sees
    # the swarm reach its time (more on a busy machine: the swarm runs about 1.5 steps per ms)
    at = [r["at_step"] for r in records]
    assert at[0] < 100 and 490 <= at[1] < 600 and at[4] >= 2920, at
    assert len({r["new_pid"] for r in records}) == 5
    assert err.count("swarm run: restart: robot 3") == 5
    assert m["max_robot_rss_mb"] < 50.0  # the fifth incarnation too
    assert m["checkpoints_held"] <= 2 * m["robots"]  # the launcher keeps a few steps, not the run


def test_two_neighbours_killed_at_the_same_moment(tmp_path):
    m, _ = run_json(tmp_path / "run", "paper-fixed", 2.0, "--fault", "kill:robot-2@1.0", "--fault", "kill:robot-3@1.0")
    assert_same_trajectory(simulate_to(tmp_path / "sim", "paper-fixed", 2.0), np.load(tmp_path / "run" / "trajectory.npz"))
    assert_restarted(m, "robot 2", ["killed by signal 9"])
    assert_restarted(m, "robot 3", ["killed by signal 9"])


def test_the_only_informed_robot_killed(tmp_path):
    m, _ = run_json(tmp_path / "run", "paper-fixed", 2.0, "--fault", "kill:robot-1@1.2")
    assert_same_trajectory(simulate_to(tmp_path / "sim", "paper-fixed", 2.0), np.load(tmp_path / "run" / "trajectory.npz"))
    assert_restarted(m, "robot 1", ["killed by signal 9"])


def test_a_hung_robot_is_found_by_its_lease_killed_and_restarted(tmp_path):
    """SIGSTOP: the process is there but silent. Its liveliness lease runs out, the launcher kills it and starts
    it again; the run is unchanged."""
    m, _ = run_json(tmp_path / "run", "paper-fixed", 2.0, "--fault", "stop:robot-3@0.8")
    assert_same_trajectory(simulate_to(tmp_path / "sim", "paper-fixed", 2.0), np.load(tmp_path / "run" / "trajectory.npz"))
    (r,) = assert_restarted(m, "robot 3", ["hung"])
    # its lease, then the hang grace, seen at the next poll: not its exit (it never exits by itself)
    assert LEASE_MS / 1000 * 0.8 < r["detected_after_s"] < LEASE_MS / 1000 + HANG_GRACE_S + SUPERVISE_POLL_S + LOADED_MARGIN_S


def test_reference_and_topology_manager_killed_a_live_change_holds(tmp_path, router):
    """A live `swarm topology set` made before the topology manager is killed still holds after its restart (the
    launcher keeps the planner's state); the reference, killed too, carries on from the robots' checkpoint. The
    run equals `swarm simulate` of the scenario with the live change written into its schedule."""
    ns = f"t{secrets.token_hex(4)}"
    p = Proc("run", "--viewer", "none", "paper-fixed", "--duration", "12", "--connect", router, "--namespace", ns,
             "--out", tmp_path / "run", "--json", "--fault", "kill:reference@1.5", "--fault", "kill:topology@9.0")
    try:
        p.wait_for_line("processes joined")
        code, stdout, err = Proc("topology", "set", "--connect", router, "--namespace", ns, "--edges",
                                 "1-3,3-5,5-2,2-4").finish(timeout_s=30)
        assert code == 0, err
        from_step = int(stdout.split("from step ")[1].split()[0])
        code, stdout, err = p.finish(timeout_s=120)
    finally:
        p.kill_group()
    assert code == 0, err
    m = json.loads(stdout.strip().splitlines()[-1])
    assert_restarted(m, "reference", ["killed by signal 9"])
    (topo,) = assert_restarted(m, "topology", ["killed by signal 9"])
    assert from_step < 9000 - 1000  # the change was in the plan (of 1000 steps) before the kill
    scn = load_scenario("paper-fixed").with_duration(12.0)
    doc = scenario_to_toml(scn).replace('schedule = [[0.0, "fig2"]]',
                                        f'schedule = [[0.0, "fig2"], [{from_step * scn.dt!r}, "live"]]')
    doc += "live = [[1, 3, 2.0], [3, 5, 2.0], [5, 2, 2.0], [2, 4, 2.0]]\n"
    replay = tmp_path / "with-live-change.toml"
    replay.write_text(scenario_to_toml(parse_scenario_text(doc)))
    assert_same_trajectory(simulate_to(tmp_path / "sim", str(replay), 12.0), np.load(tmp_path / "run" / "trajectory.npz"))


def test_restarts_run_out_one_error_line_and_every_process_stopped(tmp_path):
    ns = f"t{secrets.token_hex(4)}"
    p = Proc("run", "--viewer", "none", "paper-fixed", "--duration", "3", "--namespace", ns, "--out", tmp_path,
             "--max-restarts", "1", "--fault", "kill:robot-3@0.5", "--fault", "kill:robot-3@1.5")
    try:
        code, _, err = p.finish(timeout_s=60)
        assert code == 1, err
        last = err.strip().splitlines()[-1]
        assert last.startswith("error: robot 3 (pid ") and "was killed by signal 9 (restarted 1 times already: " \
                                                          "--max-restarts 1)" in last, err
        assert "swarm run: restart: robot 3" in err  # the first one was restarted
        wait_until(lambda: not pids_with(ns), TERMINATE_GRACE_S + LOADED_MARGIN_S, "every child to exit")
    finally:
        p.kill_group()


@pytest.mark.realtime
def test_realtime_robot_killed_at_20_s_rejoins_and_the_formation_converges(realtime_runs):
    """A restarted robot rejoins at the current wall-clock step from the newest state its neighbours heard; they
    held its last message meanwhile. The run still meets the suite's realtime bounds."""
    m, run_dir = realtime_runs("robot 3 killed at 20 s")
    (r,) = assert_restarted(m, "robot 3", ["killed by signal 9"])
    assert 1990 <= r["at_step"] <= 2000  # its last checkpoint (every step: record_interval = dt here)
    assert_within_realtime_bounds(m)
    reports = {x["robot_id"]: x for x in json.loads((run_dir / "reports.json").read_text())}
    # rejoined at the wall-clock step it got back at: a Python process start later, and more on a busy machine
    rejoin_bound = 2000 + int((SUPERVISE_POLL_S + 1.0 + LOADED_MARGIN_S) / 0.01)
    assert reports[3]["incarnation"] == 1 and 2000 < reports[3]["first_step"] < rejoin_bound


class StepWatch:
    """The furthest step the swarm's samples show, seen by a client of the router (it reconnects by itself)."""

    def __init__(self, endpoint: str, ns: str):
        self.session = open_client(endpoint)
        self.cond = threading.Condition()
        self.step = -1
        self.sub = self.session.declare_subscriber(Keys(ns).all_samples, self._on)

    def _on(self, sample) -> None:
        s = msg.Sample.decode(sample.payload.to_bytes())
        with self.cond:
            self.step = max(self.step, s.step)
            self.cond.notify_all()

    def wait_past(self, step: int, timeout_s: float) -> None:
        with self.cond:
            assert self.cond.wait_for(lambda: self.step >= step, timeout_s), f"the swarm never reached step {step}"

    def close(self) -> None:
        self.session.close()


@contextlib.contextmanager
def swarm_on_a_router(out, duration: float, *extra: str):
    """An external `swarm router`, a lockstep run connected to it and a StepWatch; all stopped afterwards.
    `h.routers[-1]` is the router now; a test kills it with `h.kill_router()` and may start another."""
    h = SimpleNamespace(endpoint=free_loopback_endpoint(), ns=f"t{secrets.token_hex(4)}", watch=None)
    h.routers = [start_router(h.endpoint)]
    h.run = Proc("run", "--viewer", "none", "paper-fixed", "--duration", duration, "--connect", h.endpoint,
                 "--namespace", h.ns, "--out", out, *extra)

    def kill_router():
        h.routers[-1].kill_group()
        h.routers[-1].finish(timeout_s=5)

    h.kill_router = kill_router
    try:
        h.run.wait_for_line("processes joined")
        h.watch = StepWatch(h.endpoint, h.ns)
        yield h
    finally:
        if h.watch is not None:
            h.watch.close()
        h.run.kill_group()
        for r in h.routers:
            r.kill_group()


def test_an_external_router_restarted_within_2_s_loses_nothing(tmp_path):
    """Kill the router mid-run and start it again on the same endpoint: every client reconnects by itself
    (connect retry every 0.1-0.5 s), what was lost meanwhile is fetched again, and lockstep equals simulate."""
    with swarm_on_a_router(tmp_path / "run", 6, "--json") as h:
        h.watch.wait_past(1500, 60)
        h.kill_router()
        h.routers.append(start_router(h.endpoint))  # back within 2 s: a Python process start
        code, stdout, err = h.run.finish(timeout_s=120)
        assert code == 0, err
    m = json.loads(stdout.strip().splitlines()[-1])
    assert m["restarts"] == []  # nobody died: everyone waited for the router
    assert_same_trajectory(simulate_to(tmp_path / "sim", "paper-fixed", 6.0), np.load(tmp_path / "run" / "trajectory.npz"))


def test_an_external_router_that_does_not_come_back_ends_the_run_naming_it(tmp_path):
    with swarm_on_a_router(tmp_path, 30, "--step-timeout", "2") as h:
        h.watch.wait_past(500, 60)
        h.kill_router()
        code, _, err = h.run.finish(timeout_s=2 + TERMINATE_GRACE_S + LINK_GRACE_S + LOADED_MARGIN_S + 10)
        assert code == 1, err
        assert err.strip().splitlines()[-1] == (f"error: the zenoh router at {h.endpoint} has not answered for 2 s "
                                                f"(--step-timeout); every process of the run was stopped"), err
        assert "Traceback" not in err
        wait_until(lambda: not pids_with(h.ns), 2 + TERMINATE_GRACE_S + LOADED_MARGIN_S, "every process to stop")


LOSE_THE_END = """
import sys
sys.path.insert(0, {root!r})
import agents.launcher.collection as launcher
from swarm.wire import messages as msg
take_report, take_sample, seen = launcher.Collected.on_report, launcher.Collected.on_sample, set()
def first_time(what):
    if what in seen:
        return False
    seen.add(what)
    return True
def lose_the_first_report(self, sample):  # every robot's report put lost on the way: only a fetch gets it
    if not first_time(str(sample.key_expr)):
        take_report(self, sample)
def lose_the_first_last_sample(self, sample):  # and its last sample (the end of the run) too
    s = msg.Sample.decode(sample.payload.to_bytes())
    if s.step != self.scn.steps or not first_time((s.robot_id, s.step)):
        take_sample(self, sample)
launcher.Collected.on_report = lose_the_first_report
launcher.Collected.on_sample = lose_the_first_last_sample
from swarm.cli.app import app
sys.argv = ["swarm", *sys.argv[1:]]
app()
"""


def test_a_report_and_a_last_sample_lost_on_the_way_are_fetched_from_the_robot(tmp_path):
    """A robot's report is one put at its end, after its last sample; if its session was down at that moment (a
    link cut, a lease lost under packet loss) the launcher asks the robot for both again instead of waiting for
    them until the robots give up."""
    root = str(Path(__file__).resolve().parent.parent)
    p = subprocess.run([sys.executable, "-c", LOSE_THE_END.format(root=root), "run", "paper-fixed", "--duration",
                        "0.5", "--viewer", "none", "--out", str(tmp_path / "run"), "--json"],
                       capture_output=True, text=True, timeout=180, cwd=root)
    assert p.returncode == 0, p.stderr
    metrics = json.loads(p.stdout.strip().splitlines()[-1])
    assert sorted(metrics["robot_pids"]) == ["1", "2", "3", "4", "5"] and metrics["restarts"] == []
    simulated = simulate_to(tmp_path / "sim", "paper-fixed", "0.5")
    assert_same_trajectory(simulated, np.load(tmp_path / "run" / "trajectory.npz"))
