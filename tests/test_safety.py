"""The safety filter (swarm.safety): its QP against an independent solver, a robot's row against the simulator's
bit for bit, the crossing scenario's least distance from its trajectory, a wall, a squeeze with no safe command,
a robot leaving sensing range and coming back, bad `[safety]` input, and lockstep equal to simulate."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from procs import Proc

from agents.robot.inbox import Inbox
from agents.robot.sensing import Proximity
from agents.runtime.errors import RunAborted
from agents.runtime.receipt import Drops
from swarm.law import N_EXCHANGED, THETA, Neighbourhood, ScalarOps, X, Y, initial_state, law_step
from swarm.metrics import errors, least_distance_series, run_metrics
from swarm.safety import (
    Safety,
    Sensed,
    constraint_arrays,
    discretisation_bound,
    filter_commands,
    lookahead_points,
    near_pairs,
    sensed_arrays,
)
from swarm.scenarios import ScenarioError, load_scenario, parse_scenario_data, parse_scenario_text, scenario_to_toml
from swarm.simulator import simulate
from swarm.wire import messages as msg

SAFE = Safety(radius=0.3, sensing_range=0.8, gain=2.0, lookahead=0.075, arena=(-3.0, 3.0, -3.0, 3.0))


def bound(scn) -> float:
    """The discretisation bound of a scenario's filter (docs/safety.md)."""
    return discretisation_bound(scn.safety, scn.limits.v_max, scn.limits.omega_max, scn.dt)


def least_distance(traj) -> float:
    """The least centre-to-centre distance over every sample, every pair (no cell list: the plain O(m^2))."""
    best = math.inf
    for k in range(len(traj.t)):
        dx = traj.x[k][:, None] - traj.x[k][None]
        dy = traj.y[k][:, None] - traj.y[k][None]
        d = np.hypot(dx, dy)
        np.fill_diagonal(d, np.inf)
        best = min(best, float(d.min()))
    return best


def dykstra(rows, z0, iterations=4000):
    """The projection of z0 on the intersection of the half-planes g . z >= b (Dykstra's alternating
    projections: an independent way to the same optimum)."""
    z = np.array(z0, dtype=float)
    incr = [np.zeros(2) for _ in rows]
    for _ in range(iterations):
        for q, (g, b) in enumerate(rows):
            y = z + incr[q]
            viol = b - g @ y
            p = y + (viol / (g @ g)) * g if viol > 0 else y
            incr[q] = y - p
            z = p
    return z


def random_case(rng, n=60, spread=1.6):
    x, y = rng.uniform(-spread, spread, n), rng.uniform(-spread, spread, n)
    theta = rng.uniform(-math.pi, math.pi, n)
    v, omega = rng.uniform(-0.22, 0.22, n), rng.uniform(-2.84, 2.84, n)
    return x, y, theta, v, omega


def test_the_filter_is_the_least_change_that_keeps_every_barrier():
    """Against Dykstra's projections on the same half-planes: the same command, to 1e-6; and every barrier's
    constraint holds at the filtered command."""
    rng = np.random.default_rng(3)
    x, y, theta, v, omega = random_case(rng, n=120, spread=3.0)
    c, s = np.cos(theta), np.sin(theta)
    i, j, _ = near_pairs(x, y, SAFE.sensing_range)
    px, py = lookahead_points(x, y, c, s, SAFE.lookahead)
    sensed = sensed_arrays(len(x), i, j, px, py)
    vf, wf = filter_commands(np, SAFE, 0.22, 2.84, x, y, c, s, v, omega, sensed)
    assert sensed.acting.sum() >= 10  # the case exercises the filter
    g1, g2, lower, real = constraint_arrays(SAFE, 0.22, 2.84, px, py, c, s, sensed)
    checked = 0
    for r in np.flatnonzero(sensed.acting & ~sensed.infeasible)[:25]:
        half = [(np.array([g1[r, q], g2[r, q]]), float(lower[r, q])) for q in range(g1.shape[1]) if real[r, q]]
        want = dykstra(half, (v[r], SAFE.lookahead * omega[r]))
        got = np.array([vf[r], SAFE.lookahead * wf[r]])
        assert np.abs(got - want).max() < 1e-6, (r, got, want)
        for g, b in half:
            assert g @ got >= b - 1e-9
        checked += 1
    assert checked >= 15


def test_every_pair_looked_at_gives_the_cells_pairs_distances_and_order(monkeypatch):
    """A small swarm's pairs are found by looking at every pair (cheaper than the cells below ALL_PAIRS_UP_TO): the
    same (i, j, d2), bit for bit and in the same order, as the cell list gives, with and without a mask."""
    import swarm.safety as safety_module

    rng = np.random.default_rng(5)
    cases = [(rng.uniform(-3, 3, m), rng.uniform(-3, 3, m), rng.random(m) > 0.3 if k % 2 else None)
             for m in (2, 5, 12, 48) for k in range(20)]
    small = [near_pairs(x, y, 0.8, among) for x, y, among in cases]  # on floats up to FLOATS_UP_TO robots
    monkeypatch.setattr(safety_module, "FLOATS_UP_TO", 0)
    every = [near_pairs(x, y, 0.8, among) for x, y, among in cases]
    monkeypatch.setattr(safety_module, "ALL_PAIRS_UP_TO", 0)
    for (x, y, among), got, looked in zip(cases, small, every):
        want = near_pairs(x, y, 0.8, among)
        assert all(np.array_equal(a, b) and a.dtype == b.dtype for a, b in zip(got, want))
        assert all(np.array_equal(a, b) for a, b in zip(looked, want))
    assert sum(len(p[0]) for p in small) > 100  # the cases have pairs


def test_a_few_robots_sensed_points_made_as_lists_are_the_arrays(monkeypatch):
    """Up to FLOATS_UP_TO robots, what each senses is made as lists (what its filter takes): the same padded
    arrays as the array path, and the same lists as those arrays give."""
    import swarm.safety as safety_module

    rng = np.random.default_rng(8)
    for m in (1, 3, 7, 12):
        x, y = rng.uniform(-1, 1, m), rng.uniform(-1, 1, m)
        px, py = x + 0.01, y - 0.02
        i, j, _ = near_pairs(x, y, 0.9)
        rows = sensed_arrays(m, i, j, px, py)
        monkeypatch.setattr(safety_module, "FLOATS_UP_TO", 0)
        arrays = sensed_arrays(m, i, j, px, py)
        monkeypatch.undo()
        assert rows.point_rows is not None and arrays.point_rows is None
        for a, b in ((rows.px, arrays.px), (rows.py, arrays.py), (rows.valid, arrays.valid)):
            assert a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b)
        assert rows.lists() == arrays.lists()


def test_a_robot_filtering_its_own_command_gets_the_simulators_bits():
    """Each robot's row, filtered alone on its floats (what a robot process does, swarm.law.ScalarOps) from the
    look-ahead points it senses in robot order, equals the simulator's row of the whole array, bit for bit."""
    rng = np.random.default_rng(11)
    x, y, theta, v, omega = random_case(rng, n=80)
    c, s = np.cos(theta), np.sin(theta)
    i, j, _ = near_pairs(x, y, SAFE.sensing_range)
    px, py = lookahead_points(x, y, c, s, SAFE.lookahead)
    whole = sensed_arrays(len(x), i, j, px, py)
    vf, wf = filter_commands(np, SAFE, 0.22, 2.84, x, y, c, s, v, omega, whole)
    assert whole.valid.shape[1] >= 3 and not whole.valid.all()  # rows are padded
    for r in range(len(x)):
        mine = j[i == r]
        one = Sensed.of_one([(px[q], py[q]) for q in mine])
        got = filter_commands(ScalarOps, SAFE, 0.22, 2.84, float(x[r]), float(y[r]), float(c[r]), float(s[r]),
                              float(v[r]), float(omega[r]), one)
        assert got == (vf[r], wf[r]), r
        assert (bool(one.acting[0]), bool(one.infeasible[0])) == (whole.acting[r], whole.infeasible[r])


def test_a_squeeze_with_no_safe_command_stops_the_robot_and_is_counted():
    """A robot whose look-ahead point is already inside the barrier of a robot ahead and of one behind, on its
    axis: no (v, omega) keeps both, so it stops, v = omega = 0, counted; nothing is NaN."""
    state = initial_state([0.0], [0.0], [0.0], load_scenario("crossing").gains)
    ell = SAFE.lookahead
    sensed = Sensed.of_one([(ell + 0.4, 0.0), (ell - 0.4, 0.0)])
    nb = Neighbourhood.single([])
    nxt, v, w = law_step(state, np.zeros((N_EXCHANGED, 0)), nb, np.array([1.0]), 0.0, 1.0, 0.5, np.zeros(1),
                         np.zeros(1), load_scenario("crossing").gains, 0.02, load_scenario("crossing").limits,
                         safety=SAFE, sensed=sensed)
    assert bool(sensed.infeasible[0]) and bool(sensed.acting[0])
    assert (v[0], w[0]) == (0.0, 0.0)
    assert np.isfinite(nxt).all() and (nxt[X, 0], nxt[Y, 0], nxt[THETA, 0]) == (0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def crossing_runs():
    scn = load_scenario("crossing")
    free = dataclasses.replace(scn, safety=None)
    return scn, simulate(scn)[0], simulate(free)[0]


def test_crossing_collides_without_the_filter_and_keeps_its_radius_with_it(crossing_runs):
    """From the trajectories themselves: without [safety] two robots pass within 0.05 m of each other; with it
    none comes within the radius (less the discretisation bound, 12 mm here: docs/safety.md), and the formation still
    converges (every error settles within its tolerance)."""
    scn, safe, free = crossing_runs
    assert least_distance(free) < 0.05
    assert least_distance(safe) >= scn.safety.radius - bound(scn)
    m = run_metrics(scn, safe, mode="simulate", wall_seconds=1.0)
    assert all(t is not None and t < 70.0 for t in m["settling_time"].values()), m["settling_time"]
    assert errors(scn, safe)["formation"][-1] < 0.01
    # the metrics' least distance (every step) is at most the samples' and agrees with the trajectory's
    assert m["safety"]["min_distance"] <= least_distance(safe) + 1e-12
    assert m["safety"]["min_distance"] >= scn.safety.radius - bound(scn)
    assert sum(m["safety"]["filter_active_steps"].values()) > 1000 and m["safety"]["infeasible_steps"] == 0
    series = least_distance_series(safe, scn.safety.sensing_range)
    assert np.nanmin(series) == pytest.approx(least_distance(safe))


def _least_to(traj, j: int, when) -> float:
    """The least centre distance from robot column j to any other robot at the samples `when`."""
    d = np.hypot(traj.x - traj.x[:, [j]], traj.y - traj.y[:, [j]])
    d[:, j] = np.inf
    return float(d[when].min())


def test_a_robot_out_of_the_team_is_an_obstacle_where_it_stopped():
    """The crossing with robot 2 out of the team from 20 s (its schedule): it stays where it stopped, and the
    formation, coming round its circle, keeps the radius from it (the others alone filter). (Sensed only among the
    team, as before this rule, a robot drove 0.010 m from it at 64 s: measured once, 2026-12-22.)"""
    doc = _crossing_doc()
    doc["robots"][1]["active"] = [[0.0, 20.0]]
    scn = parse_scenario_data(doc)
    traj, _ = simulate(scn)
    out = ~traj.active[:, 1]
    assert out.sum() > 500 and len(set(traj.x[out, 1])) == 1
    assert _least_to(traj, 1, out) >= scn.safety.radius - bound(scn)
    m = run_metrics(scn, traj, mode="simulate", wall_seconds=1.0)
    assert m["safety"]["min_distance"] >= scn.safety.radius - bound(scn)
    assert np.nanmin(least_distance_series(traj, scn.safety.sensing_range)) <= _least_to(traj, 1, out)


@pytest.mark.processes
def test_a_lost_robot_is_an_obstacle_in_lockstep_and_the_run_equals_simulate(tmp_path):
    """Robot 2 of the crossing SIGKILLed under --on-failure drop: it runs once more until it is out (20 s), then the
    launcher stands in for it, its frozen pose on its cell. The run equals `swarm simulate` of its scenario.toml bit
    for bit (the others' filters sensed it where it stopped), and nobody came within the radius of it."""
    run_dir = tmp_path / "run"
    code, out, err = Proc("run", "--viewer", "none", "crossing", "--out", run_dir, "--json", "--on-failure", "drop",
                          "--fault", "kill:robot-2@1").finish(timeout_s=240)
    assert code == 0, err
    m = json.loads(out.strip().splitlines()[-1])
    assert [(c["robot"], c["change"]) for c in m["membership"]] == [(2, "lost")], m["membership"]
    code, _, err = Proc("simulate", run_dir / "scenario.toml", "--out", tmp_path / "sim").finish(timeout_s=240)
    assert code == 0, err
    run, sim = np.load(run_dir / "trajectory.npz"), np.load(tmp_path / "sim" / "trajectory.npz")
    for key in ("x", "y", "theta", "active"):
        assert np.array_equal(run[key], sim[key]), key
    scn = load_scenario("crossing")
    out_of_team = ~run["active"][:, 1]
    assert out_of_team.sum() > 500
    d = np.hypot(run["x"] - run["x"][:, [1]], run["y"] - run["y"][:, [1]])
    d[:, 1] = np.inf
    assert d[out_of_team].min() >= scn.safety.radius - bound(scn)
    assert m["safety"]["sensing_misses"] == 0


def test_a_wall_keeps_the_robots_in():
    """The turtlebot run needs x down to -1.8 m; with the arena's wall at x = -1.3 m, no robot's centre goes
    below -1.3 + radius / 2 (within the discretisation bound)."""
    scn = load_scenario("turtlebot").with_duration(30.0)
    walled = dataclasses.replace(scn, safety=dataclasses.replace(scn.safety, arena=(-1.3, 2.0, -3.2, 1.8)))
    traj, _ = simulate(walled)
    assert simulate(scn)[0].x.min() < -1.6
    assert traj.x.min() >= -1.3 + 0.5 * scn.safety.radius - bound(scn)
    assert least_distance(traj) >= scn.safety.radius - bound(scn)


def test_a_robot_that_leaves_sensing_range_and_comes_back():
    """A robot's store: robot 2 drives away from robot 1 (sensed, then only tracked, then let go) and back
    (heard again on its cells: tracked, then sensed); robot 3, first heard already within range of a step done,
    is a miss."""
    safety = Safety(radius=0.3, sensing_range=0.8, lookahead=0.075)
    initial = {1: (0.0, 0.0, 0.0), 2: (0.5, 0.0, 0.0), 3: (9.0, 9.0, 0.0)}
    p = Proximity(Inbox(), me=1, safety=safety, v_max=0.2, dt=0.02, order={1: 0, 2: 1, 3: 2},
                  initial=initial, drops=Drops())
    assert p.tracked == {2} and p.reach == pytest.approx(0.8 + 2 * 0.2 * 2.0)

    def heard(rid, k, x):
        p.offer(msg.RobotState(rid, k, [0.0] * N_EXCHANGED, [x, 0.0, 0.0], 0.0, [2.0, 2.0]).encode())

    seen = []
    for k, x2 in enumerate([0.5, 0.7, 1.2, 2.0, 3.0, 1.5, 0.6]):
        heard(2, k, x2)
        sensed = p.sense(k, 0.0, 0.0, realtime=False)
        seen.append((sensed.px.shape[1], 2 in p.tracked))
    assert seen == [(1, True), (1, True), (0, True), (0, False), (0, False), (0, True), (1, True)]
    assert p.least[0] == pytest.approx(0.5) and p.least[2] == 2
    heard(3, 4, 0.5)  # first heard at step 4 (done), 0.5 m away then: it was within range unseen
    assert p.misses == 1 and 3 in p.tracked


def test_lockstep_waits_for_every_tracked_robot_and_a_stopped_one_is_sensed_where_it_stopped():
    """Robot 3 out of the team from step 1 says so once (frozen at (0, 0.6) for steps 1-49): it is not waited for
    at those steps and is sensed there, in lockstep and, however old its message, in realtime; the launcher
    standing in for it later tells the same stay further (steps 30-99, merged); past its end it is waited for
    again (it may have joined the team)."""
    safety = Safety(radius=0.3, sensing_range=0.8, lookahead=0.075)
    initial = {1: (0.0, 0.0, 0.0), 2: (0.5, 0.0, 0.0), 3: (0.0, 0.6, 0.0)}
    p = Proximity(Inbox(), me=1, safety=safety, v_max=0.2, dt=0.02, order={1: 0, 2: 1, 3: 2},
                  initial=initial, drops=Drops())
    pulled = []

    def state(rid, k, pose, out=None):
        return msg.RobotState(rid, k, [0.0] * N_EXCHANGED, pose, 0.0, [2.0, 2.0], None, out).encode()

    def pull(rid, k):  # the sender's queryable answers the missing message (robot 2 only)
        pulled.append((rid, k))
        if rid == 2:
            p.offer(state(rid, k, [0.5, 0.0, 0.0]))

    p.offer(state(3, 1, [0.0, 0.6, math.pi / 2], out=(1, 50)))
    p.wait(1, pull, lambda: 0.0, give_up_s=5.0)
    assert pulled == [(2, 1)]
    sensed = p.sense(1, 0.0, 0.0, realtime=False)
    assert sensed.px.shape[1] == 2 and sensed.py[0, 1] == pytest.approx(0.6 + 0.075)  # robot 3 faces +y
    assert p.sense(45, 0.0, 0.0, realtime=True).px.shape[1] == 1  # robot 2's pose is too old; robot 3's is not
    p.offer(state(3, 30, [0.0, 0.6, math.pi / 2], out=(30, 100)))
    assert p.frozen[3] == (1, 100, (0.0, 0.6, math.pi / 2))
    pulled.clear()
    with pytest.raises(RunAborted, match="no pose of step 100 from robot 3"):
        p.wait(100, pull, lambda: 0.0, give_up_s=0.3)
    assert (3, 100) in pulled


BAD = [
    ({"radius": 0.0}, "safety.radius: must be > 0, got 0.0"),
    ({"radius": -1}, "safety.radius: must be > 0, got -1"),
    ({"sensing_range": 0.5}, "safety.sensing_range: 0.5 m must be above radius + 4 lookahead = 0.6 m"),
    ({"gain": 0}, "safety.gain: must be > 0, got 0"),
    ({"lookahead": "far"}, "safety.lookahead: expected a number, got 'far'"),
    ({"arena": [0, 1]}, "safety.arena: expected 4 numbers [xmin, xmax, ymin, ymax] in m, got [0, 1]"),
    ({"arena": [-3, 3, 2, -2]}, "safety.arena: [-3, 3, 2, -2] leaves no room"),
    ({"arena": [-3, 0, -3, 3]}, "robots: robot 1 starts with its centre at (1.559, -0.1) m, less than 0.15 m inside"),
    ({"range": 1}, "safety.range: unknown field (valid fields: radius, sensing_range, gain, lookahead, arena)"),
]


@pytest.mark.parametrize("change,message", BAD, ids=[b[1][:40] for b in BAD])
def test_bad_safety_input_is_one_line_naming_the_field(change, message):
    doc = _crossing_doc()
    doc["safety"].update(change)
    with pytest.raises(ScenarioError) as exc:
        parse_scenario_data(doc)
    assert str(exc.value).startswith(message) and "\n" not in str(exc.value)


def test_robots_starting_too_close_are_named():
    doc = _crossing_doc()
    doc["robots"][3]["initial"] = [doc["robots"][0]["initial"][0] + 0.2, doc["robots"][0]["initial"][1], 0.0]
    with pytest.raises(ScenarioError, match=r"robots: robots 1 and 4 start 0.2 m apart centre to centre, closer "
                                            r"than safety.radius = 0.3 m"):
        parse_scenario_data(doc)
    x1, y1, th1 = doc["robots"][0]["initial"]  # robot 4 0.35 m ahead of robot 1, facing it
    doc["robots"][3]["initial"] = [x1 + 0.35 * math.cos(th1), y1 + 0.35 * math.sin(th1), th1 + math.pi]
    with pytest.raises(ScenarioError, match=r"robots 1 and 4 start with their look-ahead points 0.2 m apart; the "
                                            r"filter keeps them at least radius \+ 2 lookahead = 0.45 m apart"):
        parse_scenario_data(doc)
    del doc["limits"]
    doc["robots"][3]["initial"] = [5.0, 5.0, 0.0]
    with pytest.raises(ScenarioError, match=r"^safety: needs limits.v_max"):
        parse_scenario_data(doc)


def test_safety_is_written_back_and_absent_without_it():
    scn = load_scenario("turtlebot")
    assert parse_scenario_text(scenario_to_toml(scn)) == scn and "[safety]" in scenario_to_toml(scn)
    paper = load_scenario("paper-fixed")
    assert paper.safety is None and "[safety]" not in scenario_to_toml(paper)


def _crossing_doc() -> dict:
    import tomllib

    from swarm.scenarios import builtin_text
    return tomllib.loads(builtin_text("crossing"))


@pytest.mark.processes
def test_lockstep_with_the_filter_acting_equals_simulate(tmp_path):
    """The crossing scenario over its first 24 s, as processes (each robot sensing the others through its cells),
    robot 3 killed at 12 s and restarted (it asks who was near at its checkpoint): the trajectory equals `swarm
    simulate`'s bit for bit, and so do the safety figures (robot 3's counts too: its checkpoint carries them)."""
    sim = Proc("simulate", "crossing", "--duration", "24", "--out", tmp_path / "sim", "--json")
    code, sout, err = sim.finish()
    assert code == 0, err
    run = Proc("run", "--viewer", "save", "crossing", "--duration", "24", "--out", tmp_path / "run", "--json",
               "--fault", "kill:robot-3@12")
    code, rout, err = run.finish(240)
    assert code == 0, err
    a, b = np.load(tmp_path / "sim" / "trajectory.npz"), np.load(tmp_path / "run" / "trajectory.npz")
    for key in ("x", "y", "theta"):
        assert np.array_equal(a[key], b[key]), key
    restarts = json.loads(rout.strip().splitlines()[-1])["restarts"]
    assert [r["process"] for r in restarts] == ["robot 3"] and restarts[0]["new_pid"] is not None
    ms, mr = (json.loads(o.strip().splitlines()[-1])["safety"] for o in (sout, rout))
    assert sum(mr["filter_active_steps"].values()) > 500
    assert mr["sensing_misses"] == 0
    assert {k: mr[k] for k in ms} == ms
    # the live viewer drew the discs of the robots whose filter acted, from the robots' samples
    from test_viewer import safety_discs
    rows, acting, _ = safety_discs(tmp_path / "run" / "recording.rrd")
    assert rows > 200 and len(acting) > 100
