"""Robots that leave and join: the scenario's `active` intervals, the simulator over the team, the estimator seed
of a joiner and the topology plan with losses, repairs and late joins (no processes here)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import builtin_doc

import swarm.simulator as simulate_module
from swarm.membership import seed, seed_sources
from swarm.metrics import errors, run_metrics
from swarm.planner import Epoch, TopologyPlanner
from swarm.scenarios import ScenarioError, builtin_text, parse_scenario_data, parse_scenario_text, scenario_to_toml
from swarm.simulator import simulate


def fixed_doc(duration=3.0, **active):
    """paper-fixed (chain 1-2-3-4-5, robot 1 the only informed one) with `active` intervals by robot id."""
    doc = builtin_doc("paper-fixed", duration)
    for r in doc["robots"]:
        if f"r{r['id']}" in active:
            r["active"] = active[f"r{r['id']}"]
    return doc


@pytest.mark.parametrize("active,message", [
    (5, "robots[4].active: expected a list of [t_start_s, t_end_s] intervals ([] for never), got 5"),
    ([[0.0, 4.0]], "robots[4].active[0]: [0.0, 4.0] is not an interval inside the run (0 <= t_start < t_end <= "
                   "duration = 3.0 s)"),
    ([[2.0, 1.0]], "robots[4].active[0]: [2.0, 1.0] is not an interval inside the run"),
    ([[0.0, 1.0005]], "robots[4].active[0][1]: 1.0005 s is not a whole number of steps of dt = 0.001 s"),
    ([[0.0, 2.0], [1.0, 3.0]], "robots[4].active[1]: [1.0, 3.0] starts at or before the end of the previous "
                               "interval (2.0 s): intervals must be sorted and apart"),
    ([[2.0, 3.0], [0.0, 1.0]], "robots[4].active[1]: [0.0, 1.0] starts at or before the end of the previous"),
    ([[0.0, 1.0], [1.0, 3.0]], "robots[4].active[1]: [1.0, 3.0] starts at or before the end of the previous"),
    ([["0", 1.0]], "robots[4].active[0][0]: expected a number, got '0'"),
    ([[0.0]], "robots[4].active[0]: expected 2 numbers [t_start_s, t_end_s], got [0.0]"),
])
def test_bad_active_intervals_are_named(active, message):
    with pytest.raises(ScenarioError) as exc:
        parse_scenario_data(fixed_doc(r5=active))
    assert str(exc.value).startswith(message), str(exc.value)


def test_a_team_without_an_informed_robot_or_with_a_cut_graph_is_refused():
    with pytest.raises(ScenarioError, match=r"^robots\.active: at t = 1 s no informed robot is active"):
        parse_scenario_data(fixed_doc(r1=[[0.0, 1.0]]))
    with pytest.raises(ScenarioError) as exc:  # robot 3 is the middle of the chain
        parse_scenario_data(fixed_doc(r3=[[0.0, 1.5]]))
    assert str(exc.value) == ("robots.active: at t = 1.5 s, with robots 1, 2, 4, 5 active: graph 'fig2' is "
                              "disconnected (2 components): robots 4, 5 are cut off from the rest (Theorem 2 needs "
                              "a connected graph at every time)")


def test_bad_active_through_the_command_line_is_one_line(tmp_path):
    text = builtin_text("paper-fixed").replace('initial = [-4.0, -12.0, 1.5]\n',
                                               'initial = [-4.0, -12.0, 1.5]\nactive = [[0.0, 30.0]]\n')
    f = tmp_path / "s.toml"
    f.write_text(text)
    r = subprocess.run([sys.executable, "-m", "swarm", "scenario", "check", str(f)], capture_output=True, text=True,
                       env={**os.environ, "COLUMNS": "250"})
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip() == ("error: robots.active: at t = 30 s, with robots 1, 2, 4, 5 active: graph 'fig2' is "
                                "disconnected (2 components): robots 4, 5 are cut off from the rest (Theorem 2 "
                                "needs a connected graph at every time)")


def test_active_round_trips_and_the_notice_says_how_the_pattern_moves():
    scn = parse_scenario_data(fixed_doc(r5=[[0.0, 1.0], [2.0, 3.0]]))
    assert parse_scenario_text(scenario_to_toml(scn)).robots == scn.robots
    # without robot 5 (offset (0.62, -1.9)) the others' sum to (-0.62, 1.9): each moves by minus a quarter of that
    assert "robots.active: from t = 1 s the active robots are 1, 2, 3, 4; their offsets are shifted by (0.155, " \
           "-0.475) m so that they sum to zero" in scn.notices
    assert "robots.active: from t = 2 s the active robots are 1, 2, 3, 4, 5; their offsets are shifted by (0, 0) " \
           "m so that they sum to zero" in scn.notices
    assert scn.with_duration(1.5).robots[4].active == ((0.0, 1.0),)  # cut at the new end


@pytest.fixture(scope="module")
def leave_and_rejoin():
    """Robot 5 (an end of the chain) out of the team from 1 s to 2 s."""
    scn = parse_scenario_data(fixed_doc(r5=[[0.0, 1.0], [2.0, 3.0]]))
    traj, _ = simulate(scn)
    return scn, traj


def test_a_robot_out_of_the_team_is_frozen_where_it_left(leave_and_rejoin):
    scn, traj = leave_and_rejoin
    out = (traj.t >= 1.0) & (traj.t <= 2.0)  # the sample at 2 s shows where it was when it came back
    for q in (traj.x, traj.y, traj.theta):
        assert np.all(q[out, 4] == q[np.flatnonzero(out)[0], 4])
    assert not np.all(traj.x[traj.t > 2.0, 4] == traj.x[np.flatnonzero(out)[-1], 4])  # and it moves again
    assert traj.active.shape == traj.x.shape
    assert traj.active[(traj.t >= 1.0) & (traj.t < 2.0), 4].sum() == 0 and traj.active[:, :4].all()


def test_the_errors_are_the_teams(leave_and_rejoin):
    """(4)-(7) over the robots present, with the offsets shifted so that theirs sum to zero."""
    scn, traj = leave_and_rejoin
    err = errors(scn, traj)
    r = int(np.flatnonzero(traj.t >= 1.5)[0])
    cx, cy = traj.x[r, :4].mean(), traj.y[r, :4].mean()
    assert err["centroid"][r] == pytest.approx(np.hypot(cx - traj.ref[r, 0], cy - traj.ref[r, 1]), rel=1e-12)
    px, py = scn.offsets[0, :4] - scn.offsets[0, :4].mean(), scn.offsets[1, :4] - scn.offsets[1, :4].mean()
    formation = np.hypot(traj.x[r, :4] - px - cx, traj.y[r, :4] - py - cy).max()
    assert err["formation"][r] == pytest.approx(formation, rel=1e-12)
    m = run_metrics(scn, traj, mode="simulate", wall_seconds=1.0)
    assert m["last_membership_change_s"] == 2.0  # settling times count from there


def test_joiners_are_seeded_in_layers_outwards_from_the_team():
    # chain 0-1-2-3: 0 and 1 in the team before; 2 and 3 join together: 2 from 1, then 3 from 2
    nbrs = {0: [1], 1: [0, 2], 2: [1, 3], 3: [2]}
    assert seed_sources(nbrs.__getitem__, (True, True, False, False), (True, True, True, True)) == {2: [1], 3: [2]}
    # a component of joiners only starts at 0
    assert seed_sources({0: [], 1: [2], 2: [1]}.__getitem__, (True, False, False), (True, True, True)) == {1: [], 2: []}
    assert seed([[1.0, 2.0, 3.0, 4.0, 5.0, 99.0], [3.0, 4.0, 5.0, 6.0, 7.0, 99.0]]) == [2.0, 3.0, 4.0, 5.0, 6.0]
    assert seed([]) == [0.0] * 5


def test_a_seeded_join_has_a_far_smaller_transient_than_the_start_at_zero(monkeypatch):
    """Robot 5 out from 20 s to 30 s of paper-fixed: seeded from robot 4, the largest formation error in the 10 s
    after it is back is 19 m (mostly the way it has to drive back); started at 0 as at t = 0, 235 m."""
    scn = parse_scenario_data(fixed_doc(40.0, r5=[[0.0, 20.0], [30.0, 40.0]]))
    window = None

    def peak():
        traj, _ = simulate(scn)
        nonlocal window
        window = (traj.t >= 30.0) & (traj.t <= 40.0)
        return errors(scn, traj)["formation"][window].max()

    seeded = peak()
    monkeypatch.setattr(simulate_module, "seed", lambda values: [0.0] * 5)
    at_zero = peak()
    assert seeded < 25.0 and at_zero > 5 * seeded, (seeded, at_zero)


def test_the_plan_loses_a_robot_repairs_the_chain_and_takes_it_back():
    scn = parse_scenario_data(fixed_doc(4.0))
    p = TopologyPlanner(scn, horizon_steps=1000)
    p.plan(2, 0)
    assert p.drop(3, repair="chain") == (1000, [[2, 4, 2.0]])  # from the first step not yet handed out
    assert p.plan(2, 900) == [Epoch(900, 1000, ((1, 2.0), (3, 2.0))),
                              Epoch(1000, 1900, ((1, 2.0), (4, 2.0)), shift=(0.405, -0.295))]
    assert p.plan(3, 1000)[0].active is False
    start = p.join(3)  # plans were handed out to step 2000 by now
    assert start == 2000 and p.plan(3, start)[0] == Epoch(2000, 3000, ((2, 2.0), (4, 2.0)), seed=(2, 4))
    assert p.membership_records() == [
        {"step": 1000, "robot": 3, "change": "lost", "edges_added": []},
        {"step": 1000, "robot": 3, "change": "repaired", "edges_added": [[2, 4]]},
        {"step": 2000, "robot": 3, "change": "joined", "edges_added": []}]
    replay = p.as_scenario()
    assert replay.robots[2].active == ((0.0, 1.0), (2.0, 4.0))
    assert [name for _, name in replay.topology.schedule] == ["fig2", "fig2+repair-1", "fig2"]
    q = TopologyPlanner(scn, horizon_steps=1000)
    q.restore(p.state())  # a restarted manager takes it all back
    assert q.plan(4, 1000) == p.plan(4, 1000) and q.as_scenario() == replay


def test_the_plan_refuses_to_lose_the_only_informed_robot_or_to_leave_a_graph_cut():
    scn = parse_scenario_data(fixed_doc(4.0))
    p = TopologyPlanner(scn, horizon_steps=1000)
    with pytest.raises(ScenarioError, match=r"^no informed robot would remain in the team at step 0 \(t = 0 s\)"):
        p.drop(1)
    with pytest.raises(ScenarioError, match=r"graph 'fig2' without robot 3 \(--repair none\): graph 'fig2\+repair'|"
                                            r"graph 'fig2' without robot 3 \(--repair none\): graph 'fig2' is "
                                            r"disconnected \(2 components\): robots 4, 5 are cut off"):
        p.drop(3, repair="none")
    assert p.changes == []  # a refused change changes nothing
    assert p.drop(5, repair="none") == (0, [])  # an end of the chain: nothing to repair
