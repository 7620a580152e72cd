"""Realtime survives a frozen robot: a robot that hangs (SIGSTOP until its lease runs out: it is killed and
restarted) or freezes for a moment (SIGSTOP, then SIGCONT) rejoins at the wall clock with estimates taken from its
neighbours, and the formation converges as if nothing had happened.

Each fault run is compared with a fault-free run of the same scenario made at the same time, on the same machine:
the suite's realtime scenario (`paper-fixed` at dt = 10 ms, which needs under half a core), 30 s, the fault at 9 s.
Two runs at a time, so the four take about a minute.
"""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from conftest import realtime_scenario_file
from procs import Proc

pytestmark = pytest.mark.realtime

RUNS = {
    "fault-free": [],
    "informed robot hung": ["--fault", "stop:robot-1@9"],
    "follower hung": ["--fault", "stop:robot-2@9"],
    "follower frozen 0.6 s": ["--fault", "stop:robot-3@9", "--fault", "cont:robot-3@9.6"],
}


def run(scenario, out, extra):
    p = Proc("run", "--viewer", "none", scenario, "--mode", "realtime", "--json", "--out", out, *extra)
    code, stdout, err = p.finish(timeout_s=180)
    assert code == 0, err
    m = json.loads(stdout.strip().splitlines()[-1])
    traj = np.load(out / "trajectory.npz")
    centroid = np.hypot(traj["x"].mean(axis=1) - traj["ref"][:, 0], traj["y"].mean(axis=1) - traj["ref"][:, 1])
    m["last_5_s_centroid_max"] = float(centroid[traj["t"] >= traj["t"][-1] - 5.0].max())
    return m


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("freeze")
    scenario = realtime_scenario_file(d, 30.0)
    with ThreadPoolExecutor(max_workers=2) as pool:
        futures = {name: pool.submit(run, str(scenario), d / name.replace(" ", "-"), extra)
                   for name, extra in RUNS.items()}
        return {name: f.result() for name, f in futures.items()}


PACE_MARGIN = 0.03  # a fault run keeps the pace of its fault-free partner within this (its robot stood still a while)
HOLDS_PACE = 0.98  # a run at this pace or better held the wall clock's rate


def assert_as_good_as_fault_free(m, free):
    """Within twice the fault-free run's final errors, and its centroid error over the last 5 s too; its pace that
    of the fault-free run made at the same moment (a machine whose cores are busy holds neither at 1.0: each is
    judged against the other, not against an absolute pace)."""
    for key in ("centroid_error", "heading_error", "formation_error"):
        assert m["final"][key] <= 2.0 * free["final"][key], (key, m["final"], free["final"])
    assert m["last_5_s_centroid_max"] <= 2.0 * free["last_5_s_centroid_max"], (m["last_5_s_centroid_max"],
                                                                               free["last_5_s_centroid_max"])
    assert m["pace"] >= free["pace"] - PACE_MARGIN, (m["pace"], free["pace"])


@pytest.mark.parametrize("name, robot", [("informed robot hung", 1), ("follower hung", 2)])
def test_a_hung_robot_is_restarted_rejoins_at_the_wall_clock_and_the_formation_converges(runs, name, robot):
    m, free = runs[name], runs["fault-free"]
    assert [(r["process"], r["cause"]) for r in m["restarts"]] == [(f"robot {robot}", "hung")]
    (rec,) = m["recoveries"]
    assert rec["process"] == f"robot {robot}"
    assert 8.9 <= rec["frozen_from_s"] <= 9.1  # its state was frozen at the fault
    # it rejoined once its restart was done (the hang is noticed after the lease and its grace, 1.5 s), at the
    # wall clock, or where its team was if a loaded machine held the team back
    assert rec["rejoined_at_s"] > 10.0
    assert rec["steps_behind"] == round((rec["rejoined_at_s"] - rec["frozen_from_s"]) / 0.01)
    assert_as_good_as_fault_free(m, free)


def test_a_short_freeze_is_no_restart_the_robot_catches_up_and_the_formation_converges(runs):
    m, free = runs["follower frozen 0.6 s"], runs["fault-free"]
    assert m["restarts"] == []
    (rec,) = m["recoveries"]
    # back when it thawed (at 9.6 s), at the wall clock, or where its team was if the machine held it back
    assert rec["process"] == "robot 3" and 8.9 <= rec["frozen_from_s"] <= 9.1
    assert rec["rejoined_at_s"] > rec["frozen_from_s"] + 0.25 and rec["steps_behind"] > 25
    assert_as_good_as_fault_free(m, free)


def test_a_fault_free_run_never_jumps(runs):
    free = runs["fault-free"]
    if free["pace"] < HOLDS_PACE:  # its robots fell behind the wall clock: a stall of FREEZE_JUMP_S is a jump
        pytest.skip(f"this machine did not hold the pace (the fault-free run's pace {free['pace']:.3f} < "
                    f"{HOLDS_PACE}: its cores were busy), so a fault-free robot may jump; nothing to judge")
    assert free["recoveries"] == []
