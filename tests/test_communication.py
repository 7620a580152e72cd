"""Range-limited communication (swarm.communication): the hysteresis rule, the simulator's cell-list edges
against every pair looked at, the connectivity barrier's rows one robot at a time against the whole swarm's bit
for bit, lambda2, the built-in scenario split without maintenance and connected with it, and bad input."""

from __future__ import annotations

import json
import math
import tomllib

import numpy as np
import pytest
from procs import Proc

from swarm.communication import Communication, GraphLog, Links, lambda2, linked
from swarm.law import ScalarOps
from swarm.metrics import errors, run_metrics, settling_time
from swarm.safety import Safety, Sensed, filter_commands, lookahead_points
from swarm.scenarios import (
    ScenarioError,
    builtin_text,
    load_scenario,
    parse_scenario_data,
    parse_scenario_text,
    scenario_to_toml,
)
from swarm.simulator import simulate

COMM = Communication(range=1.0, hysteresis=0.2)


def test_an_edge_appears_inside_range_minus_hysteresis_and_goes_beyond_range():
    appear, stay = 0.8 ** 2, 1.0
    assert linked(appear, False, COMM) and not linked(appear * 1.0001, False, COMM)
    assert linked(0.9 ** 2, True, COMM) and not linked(0.9 ** 2, False, COMM)  # the band keeps an edge, makes none
    assert linked(stay, True, COMM) and not linked(stay * 1.0001, True, COMM)
    both = linked(np.array([0.5, 0.81, 0.81, 1.2]), np.array([False, False, True, True]), COMM)
    assert both.tolist() == [True, False, True, False]


def _brute_edges(x, y, was: set, comm: Communication) -> set:
    """Every pair looked at, with the robot's own arithmetic (dx of its own pose minus the other's)."""
    out = set()
    for a in range(len(x)):
        for b in range(a + 1, len(x)):
            dx, dy = float(x[b]) - float(x[a]), float(y[b]) - float(y[a])  # from b's end: negation is exact
            if linked(dx * dx + dy * dy, (a, b) in was, comm):
                out.add((a, b))
    return out


def test_the_cell_list_gives_every_pairs_edges_step_after_step_with_their_hysteresis():
    rng = np.random.default_rng(3)
    m = 300  # past ALL_PAIRS_UP_TO: the cells find the pairs
    x, y = rng.uniform(0, 12, m), rng.uniform(0, 12, m)
    links, was = Links(COMM, m, np.zeros((2, m))), set()
    changes = 0
    for _ in range(25):
        changed = links.update(x, y)
        now = _brute_edges(x, y, was, COMM)
        assert set(zip(links.i.tolist(), links.j.tolist())) == now
        changes += len(now ^ was)
        assert changed == (now != was)
        was = now
        x, y = x + rng.normal(0, 0.05, m), y + rng.normal(0, 0.05, m)
    assert links.added + links.removed == changes > 0


def test_lambda2_of_a_path_and_of_a_split_graph():
    n = 6
    i, j = np.arange(n - 1), np.arange(1, n)
    assert lambda2(n, i, j, 1.0) == pytest.approx(2 * (1 - math.cos(math.pi / n)))  # a path's algebraic connectivity
    log = GraphLog()
    log.record(0.0, n, i, j, 1.0)
    log.record(0.1, n, i[1:], j[1:], 1.0)  # robot 0 cut off
    f = log.figures()
    assert (f["min_lambda2"], f["min_lambda2_t"], f["disconnected_steps"], f["recorded_steps"]) == (0.0, 0.1, 1, 2)


def test_a_robot_keeping_its_edges_gets_the_simulators_bits():
    """The connectivity barrier's rows on one robot's floats and on the whole swarm's arrays: the same commands."""
    rng = np.random.default_rng(7)
    n = 40
    safety = Safety(radius=0.0, sensing_range=0.0, gain=2.0, lookahead=0.05, keep=0.9)
    x, y, th = rng.uniform(0, 3, n), rng.uniform(0, 3, n), rng.uniform(-math.pi, math.pi, n)
    v, w = rng.uniform(-0.3, 0.3, n), rng.uniform(-2, 2, n)
    px, py = lookahead_points(x, y, np.cos(th), np.sin(th), safety.lookahead)
    kept = [sorted(rng.choice(n, size=3, replace=False).tolist()) for _ in range(n)]
    kx, ky = np.array([[px[q] for q in row] for row in kept]), np.array([[py[q] for q in row] for row in kept])
    sensed = Sensed(px=np.zeros((n, 0)), py=np.zeros((n, 0)), valid=np.zeros((n, 0), dtype=bool), kx=kx, ky=ky,
                    kvalid=np.ones((n, 3), dtype=bool))
    va, wa = filter_commands(np, safety, 0.3, 2.84, x, y, np.cos(th), np.sin(th), v, w, sensed)
    assert sensed.acting.sum() >= 10  # the barrier binds for many of them
    for r in range(n):
        one = Sensed.of_one([], [(px[q], py[q]) for q in kept[r]])
        vo, wo = filter_commands(ScalarOps, safety, 0.3, 2.84, float(x[r]), float(y[r]), math.cos(th[r]),
                                 math.sin(th[r]), float(v[r]), float(w[r]), one)
        assert (vo, wo) == (va[r], wa[r]) and bool(one.acting[0]) == bool(sensed.acting[r])


@pytest.fixture(scope="module")
def range_runs():
    scn = load_scenario("range-limited")
    off = scn.replace("communication.maintain", False)
    return {"maintain": (scn, simulate(scn)[0]), "free": (off, simulate(off)[0])}


def test_range_limited_splits_without_maintenance_and_stays_connected_with_it(range_runs):
    scn, traj = range_runs["maintain"]
    m = run_metrics(scn, traj, mode="simulate", wall_seconds=1.0)
    c = m["communication"]
    assert c["disconnected_steps"] == 0 and c["min_lambda2"] > 0.26  # never split: a path at the least
    assert c["edges_added"] >= 10 and c["edges_removed"] >= 10  # the graph does follow the robots
    e = errors(scn, traj)
    assert settling_time(traj.t, e["formation"], 0.05) < 50.0 and e["centroid"][-1] < 0.1
    # the centres of every edge it keeps stay within range: the look-ahead points within range - hysteresis / 2
    off, free = range_runs["free"]
    f = run_metrics(off, free, mode="simulate", wall_seconds=1.0)["communication"]
    assert f["disconnected_steps"] > 0.9 * f["recorded_steps"] and f["min_lambda2"] == 0.0
    assert errors(off, free)["formation"][-1] > 1.0  # the robots cut off from robot 3 never come back


def test_kept_edges_stay_within_range_at_every_sample(range_runs):
    scn, traj = range_runs["maintain"]
    ox, oy = scn.offsets
    c = scn.communication
    for k in range(len(traj.t)):
        for a in range(len(scn.robots)):
            for b in range(a + 1, len(scn.robots)):
                neighbours_in_line = math.hypot(ox[a] - ox[b], oy[a] - oy[b]) <= c.appear
                if neighbours_in_line:  # kept from the start (they start within range - hysteresis)
                    assert math.hypot(traj.x[k, a] - traj.x[k, b], traj.y[k, a] - traj.y[k, b]) <= c.range


def test_communication_is_written_back():
    scn = load_scenario("range-limited")
    text = scenario_to_toml(scn)
    assert "[communication]" in text and "[topology]" not in text and parse_scenario_text(text) == scn
    assert scn.topology.graphs[0].name == "proximity" and len(scn.topology.graphs[0].edges) == 15


def _doc() -> dict:
    return tomllib.loads(builtin_text("range-limited"))


BAD = [
    ({"range": 0}, "communication.range: must be > 0, got 0"),
    ({"hysteresis": 0.7}, "communication.hysteresis: 0.7 must be a number in [0, range) = [0, 0.7) m"),
    ({"hysteresis": -0.1}, "communication.hysteresis: -0.1 must be a number in [0, range)"),
    ({"range": 0.6}, "communication.range: 0.6 m cannot hold the pattern together: in the formation robots"),
    ({"hysteresis": 0.05, "lookahead": 0.02}, "communication.hysteresis: 0.05 m is too small to maintain"),
    ({"maintain": "yes"}, "communication.maintain: expected true or false, got 'yes'"),
    ({"power": 1}, "communication.power: unknown field (valid fields: range, hysteresis, maintain, weight"),
]


@pytest.mark.parametrize("change,message", BAD, ids=[b[1][:40] for b in BAD])
def test_bad_communication_input_is_one_line_naming_the_field(change, message):
    doc = _doc()
    doc["communication"].update(change)
    with pytest.raises(ScenarioError) as exc:
        parse_scenario_data(doc)
    assert str(exc.value).startswith(message) and "\n" not in str(exc.value)


def test_what_does_not_go_with_communication_is_named():
    doc = _doc()
    doc["robots"][5]["initial"] = [3.0, -2.0, 0.0]
    with pytest.raises(ScenarioError, match=r"^communication.range: at t = 0, with range - hysteresis = 0.5 m: graph "
                                            r"'proximity' is disconnected \(2 components\): robots 6 are cut off"):
        parse_scenario_data(doc)
    doc = _doc()
    doc["topology"] = {"graphs": {"ring": [[1, 2]]}}
    with pytest.raises(ScenarioError, match=r"^topology: not with \[communication\]"):
        parse_scenario_data(doc)
    doc = _doc()
    del doc["limits"]
    with pytest.raises(ScenarioError, match=r"^communication.maintain: needs limits.v_max"):
        parse_scenario_data(doc)
    doc = _doc()
    doc["robots"][0]["active"] = [[0.0, 10.0]]
    with pytest.raises(ScenarioError, match=r"^robots\[0\].active: not with \[communication\] yet"):
        parse_scenario_data(doc)


@pytest.mark.processes
def test_lockstep_equals_simulate_with_edges_changing_and_a_robot_killed(tmp_path):
    """range-limited's first 20 s as processes, each robot deciding its own edges from what it senses on the pose
    cells (25 edge changes), robot 2 killed at 5 s while the cluster unfolds and restarted from its checkpoint (with
    the links it held there): the trajectory equals `swarm simulate`'s bit for bit, and so does metrics.json's
    `communication`, rebuilt from the samples and the robots' own counts."""
    sim = Proc("simulate", "range-limited", "--duration", "20", "--out", tmp_path / "sim", "--json")
    code, sout, err = sim.finish()
    assert code == 0, err
    run = Proc("run", "--viewer", "save", "range-limited", "--duration", "20", "--out", tmp_path / "run", "--json",
               "--fault", "kill:robot-2@5")
    code, rout, err = run.finish(240)
    assert code == 0, err
    a, b = np.load(tmp_path / "sim" / "trajectory.npz"), np.load(tmp_path / "run" / "trajectory.npz")
    for key in ("x", "y", "theta"):
        assert np.array_equal(a[key], b[key]), key
    ms, mr = (json.loads(o.strip().splitlines()[-1]) for o in (sout, rout))
    assert [r["process"] for r in mr["restarts"]] == ["robot 2"] and mr["restarts"][0]["new_pid"] is not None
    assert mr["communication"] == ms["communication"]
    assert ms["communication"]["edges_added"] + ms["communication"]["edges_removed"] >= 10
    assert mr["sensing"]["sensing_misses"] == 0
    # the live viewer drew each sample's edges, as the samples tell them, and logged each change
    drawn, texts = graph_drawn(tmp_path / "run" / "recording.rrd")
    assert [drawn[k] for k in sorted(drawn)] == a["graph_edges"].tolist()
    assert sum("communication: edges" in t for t in texts) >= 10


def graph_drawn(path) -> tuple[dict[int, int], list[str]]:
    """The edges drawn at each step of a saved recording, and the texts of its event log."""
    from rerun.chunk import RrdReader
    from test_viewer import rows_and_texts

    drawn = {}
    for c in RrdReader(str(path)).stream().to_chunks():
        if c.entity_path == "/world/graph" and not c.is_static:
            rb = c.to_record_batch()
            col = [n for n in rb.schema.names if n.endswith("LineStrips2D:strips")][0]
            for k, v in zip(rb.column("step").to_pylist(), rb.column(col).to_pylist()):
                drawn[k] = len(v or [])
    return drawn, rows_and_texts(path)[1]


def test_simulate_draws_the_edges_as_they_appear_and_go_and_report_plots_lambda2(tmp_path):
    from swarm.report import write_report

    sim = Proc("simulate", "--viewer", "save", "range-limited", "--duration", "12", "--out", tmp_path / "sim")
    code, _, err = sim.finish()
    assert code == 0, err
    with np.load(tmp_path / "sim" / "trajectory.npz") as f:
        counts = f["graph_edges"].tolist()
    drawn, texts = graph_drawn(tmp_path / "sim" / "recording.rrd")
    assert [drawn[k] for k in sorted(drawn)] == counts and len(set(counts)) > 3
    assert any(t.startswith("communication: edges") for t in texts)
    written = {p.name for p in write_report(tmp_path / "sim")}
    assert "graph_lambda2.png" in written


def test_a_live_topology_change_is_refused_when_the_graph_follows_the_robots():
    from swarm.planner import TopologyPlanner

    p = TopologyPlanner(load_scenario("range-limited"), horizon_steps=100)
    with pytest.raises(ScenarioError, match=r"^topology: the graph of this run follows the robots' positions "
                                            r"\(\[communication\], range 0.7 m\)"):
        p.set_live(edges=[[1, 2], [2, 3], [3, 4], [4, 5], [5, 6]])


@pytest.mark.realtime
@pytest.mark.processes
def test_realtime_range_limited_stays_connected_through_a_freeze_and_converges(tmp_path):
    """range-limited's whole 90 s at the wall clock, robot 2 frozen for 0.8 s at 10 s (SIGSTOP, SIGCONT) while the
    cluster unfolds: each robot waits for the step's poses within its receive window, uses an edge only if the
    other end decides it too, keeps deciding a robot's edge on its newest pose while it is not heard (the frozen
    one), and the frozen one seeds its estimates from those it is linked with. Connected at every sample (without
    maintenance the graph splits at 3.3 s for good), few one-sided robot-steps (53 of 27,000 in a 90 s run), the
    values used those of the step (the receive window), and in formation at the end. This start has two ways to
    converge, in simulate too: of 24 starts perturbed by 1e-9 to 1e-2 m, 17 settle at 41 s and 7 at 76-78 s, every
    one within 0.049 m at 90 s; realtime runs settled at 41.0, 79.6, 80.0 and 80.3 s (docs/communication.md)."""
    run = Proc("run", "range-limited", "--mode", "realtime", "--viewer", "none", "--out", tmp_path / "run", "--json",
               "--fault", "stop:robot-2@10", "--fault", "cont:robot-2@10.8")
    code, out, err = run.finish(200)
    assert code == 0, err
    m = json.loads(out.strip().splitlines()[-1])
    assert [r["process"] for r in m["recoveries"]] == ["robot 2"]
    c = m["communication"]
    assert c["disconnected_steps"] == 0 and c["recorded_steps"] == 901 and c["edges_added"] >= 10
    assert c["one_sided_steps"] < 0.02 * 6 * 4500
    assert m["stale_fraction"] < 0.25  # the receive window: values of the step (0.0023 measured; 0.93 without)
    assert m["final"]["formation_error"] < 0.1 and m["final"]["centroid_error"] < 0.2  # simulate: 0.049, 0.095


def test_a_robots_radio_keeps_its_hysteresis_and_in_realtime_uses_an_edge_only_both_ends_decide():
    from agents.robot.radio import Radio

    scn = load_scenario("range-limited")
    c = scn.communication
    pose = (0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 4.0)  # x, y, theta, then the exchanged rows
    band = (c.appear + 0.5 * c.hysteresis) ** 2  # between range - hysteresis and range
    radio = Radio(c, me=1, order=scn.index_of, offsets=scn.offsets)
    near = [(1, 2, 0.1, pose, True, 7), (2, 3, band, pose, True, 7), (3, 4, 0.1, pose[:3], True, 7)]  # 4 stopped
    radio.decide(near, c.lookahead)
    assert radio.linked == {2} and radio.values == [pose[3:7]]  # 3 is in the band: no new edge there
    radio.restore([2, 3], [5, 1])  # a restart: its checkpoint's links and counts
    kept = radio.decide(near, c.lookahead)
    assert radio.linked == {2, 3} and (radio.added, radio.removed) == (5, 1)  # the band keeps 3
    assert len(kept) == 1  # robot 2 is robot 1's neighbour in the line, robot 3 is not
    radio.decide(near, c.lookahead, listed={2: frozenset({1}), 3: frozenset()})  # 3 does not hold it: 3 decides
    assert radio.linked == {2} and len(radio.values) == 1 and radio.one_sided == 1  # no edge: neither keeps it
    radio.decide(near, c.lookahead, listed={2: frozenset(), 3: frozenset()})  # 2 within range - hysteresis:
    assert radio.linked == {2} and len(radio.values) == 1 and radio.one_sided == 1  # 2 decides it at this step too
    radio.restore([2, 3], None)
    # realtime, robot 2 not heard for a while: its edge is decided on its newest pose and kept by the barrier,
    # but its old values are not summed
    stale = [(1, 2, 0.1, pose, False, 3), (2, 3, band, pose, True, 7)]
    kept = radio.decide(stale, c.lookahead, listed={2: frozenset({1}), 3: frozenset({1})})
    assert radio.linked == {2, 3} and radio.values == [pose[3:7]] and radio.steps == [7] and len(kept) == 1
    assert radio.one_sided == 1  # both list it now


def test_in_realtime_a_robot_not_heard_for_a_while_keeps_its_edge_and_barrier_but_not_its_values():
    """Robot 2, in the hysteresis band of robot 1 (0.6 m: an edge kept, not one that would come back), is not heard
    for 0.8 s (frozen): robot 1 keeps the edge decided on its newest pose, and its barrier, without its old values;
    before, robot 1 dropped it after 0.5 s and would not take it back until within 0.5 m. Robot 6, heard once and
    now beyond tracking reach, is not counted stale."""
    from agents.robot.inbox import Inbox
    from agents.robot.radio import Radio
    from agents.robot.sensing import Proximity
    from agents.runtime.receipt import Drops
    from swarm.law import N_EXCHANGED
    from swarm.wire import messages as msg

    scn = load_scenario("range-limited")
    c = scn.communication
    initial = {r.id: (9.0 * r.id, 0.0, 0.0) for r in scn.robots} | {1: (0.0, 0.0, 0.0), 2: (0.6, 0.0, 0.0)}
    p = Proximity(Inbox(), me=1, safety=None, v_max=0.22, dt=scn.dt, order=scn.index_of, initial=initial,
                  drops=Drops(), comm=c, lookahead=c.lookahead)
    radio = Radio(c, me=1, order=scn.index_of, offsets=scn.offsets)
    radio.restore([2], [1, 0])

    def heard(rid, k, x):
        p.offer(msg.RobotState(rid, k, [float(rid)] * N_EXCHANGED, [x, 0.0, 0.0], 0.0, [1.0, 1.0], None, None,
                               [1]).encode())

    heard(2, 0, 0.6)
    heard(6, 0, 1.0)
    p.sense(0, 0.0, 0.0, realtime=True, radio=radio)
    assert radio.linked == {2} and len(radio.values) == 1  # 6 (1.0 m) is heard, not linked
    heard(6, 1, 3.0)  # then out of reach (its cells no longer listened to: not heard again)
    for k in range(1, 41):  # 2 is not heard
        sensed = p.sense(k, 0.0, 0.0, realtime=True, radio=radio)
    assert radio.linked == {2} and radio.values == [] and sensed.kx.shape == (1, 1)  # the barrier still holds it
    assert p.stale == 40 - 25 and radio.one_sided == 0  # robot 2 from 26 steps old on; robot 6 never
    heard(2, 41, 0.65)
    p.sense(41, 0.0, 0.0, realtime=True, radio=radio)
    assert radio.linked == {2} and radio.values == [(2.0,) * N_EXCHANGED]


def test_a_robot_back_from_a_freeze_seeds_from_those_it_is_linked_with_and_still_in_range_of():
    """Realtime, robot 1 back at step 100 after a freeze: its estimates from the newest messages of robots 2 and 5
    (linked, still within range; in scenario order), not robot 3's (linked, now out of range) nor robot 4's (in
    range, not linked), nor robot 6's (linked, never heard)."""
    from agents.robot.inbox import Inbox
    from agents.robot.sensing import Proximity
    from agents.runtime.receipt import Drops
    from swarm.law import N_EXCHANGED
    from swarm.membership import seed
    from swarm.wire import messages as msg

    scn = load_scenario("range-limited")
    c = scn.communication
    initial = {r.id: (0.1 * r.id, 0.0, 0.0) for r in scn.robots}
    p = Proximity(Inbox(), me=1, safety=None, v_max=0.22, dt=scn.dt, order=scn.index_of, initial=initial,
                  drops=Drops(), comm=c, lookahead=c.lookahead)
    for rid, step, x in [(5, 98, 0.3), (2, 40, 0.1), (2, 99, 0.2), (3, 99, 0.9), (4, 99, 0.2)]:
        p.offer(msg.RobotState(rid, step, [rid + 0.5 * step] * N_EXCHANGED, [x, 0.0, 0.0], -float(rid),
                               [1.0, 1.0], None, None, [1]).encode())
    rows = p.seed_rows(100, 0.0, 0.0, {2, 3, 5, 6}, recent_steps=12, wait_s=0.0)
    assert rows == [(2 + 49.5,) * N_EXCHANGED + (-2.0,), (5 + 49.0,) * N_EXCHANGED + (-5.0,)]
    assert seed(rows) == [(51.5 + 54.0) / 2] * N_EXCHANGED + [-3.5]


def test_in_realtime_a_robot_waits_within_its_receive_window_for_the_steps_poses():
    """Realtime with [communication]: the step's poses (which carry the neighbours' values) are waited for as a
    topology robot waits for its neighbours' messages, up to the receive window: not at all when every tracked
    robot's step-k pose is in or will not come (a later step sent), the whole window when one is missing."""
    import threading
    import time

    from agents.robot.inbox import Inbox
    from agents.robot.sensing import Proximity
    from agents.runtime.receipt import Drops
    from swarm.law import N_EXCHANGED
    from swarm.wire import messages as msg

    scn = load_scenario("range-limited")
    initial = {r.id: (9.0 * r.id, 0.0, 0.0) for r in scn.robots} | {1: (0.0, 0.0, 0.0), 2: (0.3, 0.0, 0.0)}
    p = Proximity(Inbox(), me=1, safety=None, v_max=0.22, dt=scn.dt, order=scn.index_of, initial=initial,
                  drops=Drops(), comm=scn.communication, lookahead=0.0)
    assert p.tracked == {2}

    def heard(k):
        p.offer(msg.RobotState(2, k, [0.0] * N_EXCHANGED, [0.3, 0.0, 0.0], 0.0, [1.0, 1.0], None, None, [1]).encode())

    def waited(k, window_s):
        started = time.monotonic()
        p.wait_window(k, window_s, give_up_s=5.0)
        return time.monotonic() - started

    long = 60.0  # a window no wait here comes near, on any machine
    heard(5)
    assert waited(5, long) < long / 2  # in: no wait
    assert waited(6, 0.2) >= 0.2  # missing: the whole window
    heard(8)
    assert waited(7, long) < long / 2  # robot 2 sent a later step: step 7 will not come
    t = threading.Timer(0.1, heard, (9,))
    t.start()
    assert waited(9, long) < long / 2  # woken when it comes
    t.join()


def test_a_sampled_edge_in_the_band_is_one_both_ends_carried_in():
    """The graph metrics and the topology manager rebuild from a realtime run's samples: an edge between range -
    hysteresis and range stays only if both ends listed it at the step before (one that only one end decided was
    used by neither); within range - hysteresis it is an edge whatever was listed; a robot without a sample there
    is taken at its partner's word."""
    from swarm.communication import edges_at

    c = load_scenario("range-limited").communication
    band = c.appear + 0.5 * c.hysteresis
    x, y = np.array([0.0, band, 2 * band, 2 * band + 0.1]), np.zeros(4)
    index = {1: 0, 2: 1, 3: 2, 4: 3}
    both = {1: [2], 2: [1, 3], 3: [4], 4: [3]}  # 2-3 listed by 2 only
    def pairs(links):
        return list(zip(*(a.tolist() for a in edges_at(c, 4, x, y, links, index))))

    assert pairs(both) == [(0, 1), (2, 3)]  # robots 1-2 and 3-4: not 2-3
    assert pairs({1: [2], 3: [2]}) == [(0, 1), (1, 2), (2, 3)]  # robot 2 has no sample: 1's and 3's word


def _sample(scn, traj, row: int, ids: list[int], links_of: dict) -> list[tuple]:
    """Row `row` of a trajectory as the robots' samples of it: (id, step, pose, links of the step before)."""
    step = row * scn.record_every
    return [(rid, step, (traj.x[row, n], traj.y[row, n], traj.theta[row, n]), links_of.get(rid, []))
            for n, rid in enumerate(ids)]


def test_the_graph_watched_from_samples_is_the_simulators_at_each_record_step(range_runs):
    """What the topology manager reports of a [communication] run (swarm.graph_watch): each record step's edges,
    lambda2 and parts from the robots' samples (their poses and the links of the step before) are simulate's own;
    a step completes with its last robot's sample; the epochs it serves join the steps with the same edges."""
    from swarm.graph_watch import GraphWatch, change_line

    off, traj = range_runs["free"]
    ids = list(off.robot_ids)
    log, watch = traj.graph, GraphWatch(off)
    # the hysteresis state each sample carries: the edges decided at the step before, from the full-step run
    full = simulate(off.replace("record_interval", off.dt).with_duration(12.0))[0].graph.pairs
    lines, seen = [], None
    for row in range(int(12.0 / (off.dt * off.record_every))):
        step = row * off.record_every
        before = full[step - 1] if step else []
        links_of: dict[int, list[int]] = {}
        for a, b in before:
            links_of.setdefault(ids[a], []).append(ids[b])
            links_of.setdefault(ids[b], []).append(ids[a])
        got = [watch.add(*s) for s in _sample(off, traj, row, ids, links_of)]
        assert got[:-1] == [None] * (len(ids) - 1)  # only the step's last sample completes it
        now = got[-1]
        assert now.edges == [(ids[a], ids[b]) for a, b in log.pairs[row]]
        assert now.lambda2 == log.lambda2[row] and (not now.split) == log.connected[row]
        line = change_line(seen, now, log.t[row])
        lines += [line] if line else []
        seen = now
    assert any("SPLIT into {" in t for t in lines) and len(lines) >= 5
    assert watch.add(ids[0], 0, (0.0, 0.0, 0.0), []) is None  # a step after a later one: too late
    epochs = watch.epochs
    assert all(a.end == b.start for a, b in zip(epochs, epochs[1:])) and len(epochs) == len(lines)
    assert watch.epochs_from(epochs[-1].start)[0] is epochs[-1]


@pytest.mark.processes
def test_the_topology_manager_watches_the_graph_the_robots_make(tmp_path, router):
    """range-limited without maintenance, 12 s as processes in lockstep: `swarm topology watch` (started before
    the run) prints the graph the topology manager watches from the robots' samples, a line per record step, the
    same edges, lambda2 and split as simulate's at each; it ends by itself when the run does. Asked at the first
    split, the manager's `topology/graph` answers with the epochs observed so far: simulate's edges at each."""
    import secrets
    import threading

    from agents.runtime.receipt import Drops
    from agents.runtime.waits import replies
    from agents.topology_manager import watch_topology
    from swarm.wire import messages as msg
    from swarm.wire.keys import Keys
    from swarm.wire.transport import open_client

    off = load_scenario("range-limited").replace("communication.maintain", False).with_duration(12.0)
    path = tmp_path / "free.toml"
    path.write_text(scenario_to_toml(off))
    ns = f"w{secrets.token_hex(4)}"
    lines: list[str] = []
    answers: list = []
    client = open_client(router)

    def echo(line: str) -> None:
        lines.append(line)
        if "SPLIT" in line and not answers:
            answers.extend(msg.GraphEpochs.decode(p) for p in replies(client, f"{Keys(ns).topology_graph}?from=0",
                                                                      Drops()))

    watcher = threading.Thread(target=lambda: lines.append(watch_topology(
        endpoint=router, namespace=ns, echo=echo, every=True)), daemon=True)
    watcher.start()
    run = Proc("run", "--viewer", "none", str(path), "--connect", router, "--namespace", ns, "--out", tmp_path / "run")
    code, _, err = run.finish(120)
    assert code == 0, err
    watcher.join(30)
    client.close()
    assert not watcher.is_alive() and lines and lines[-1] == len(lines) - 1  # it ended by itself, counting the lines
    log, ids = simulate(off)[0].graph, list(off.robot_ids)
    seen = lines[:-1]
    first = assert_watched_as_simulated(off, seen, every=True)
    assert first < len(log.t) // 3 and any("SPLIT" in t for t in seen)
    (answer,) = answers
    epochs = answer.epochs
    assert [e.start for e in epochs[1:]] == [e.end for e in epochs[:-1]] and {e.graph for e in epochs} == {"proximity"}
    split_step = int(next(t for t in seen if "SPLIT" in t).split("step")[1].split()[0])
    assert epochs[-1].end > split_step and len(epochs) >= 3  # edges went before the split
    for e in epochs:
        for row in range(-(-e.start // off.record_every), -(-e.end // off.record_every)):
            assert e.edges == [[ids[a], ids[b], 1.0] for a, b in log.pairs[row]], (e.start, row)


def assert_watched_as_simulated(scn, seen: list[str], *, every: bool) -> int:
    """`swarm topology watch`'s lines `seen` (without its last, 'ok: ...') are simulate's from the record step of
    the first on (that first line lists the edges as new: the watch began there); returns that step's row."""
    from swarm.graph import components
    from swarm.graph_watch import Observation, change_line

    log, ids = simulate(scn)[0].graph, list(scn.robot_ids)
    expected, starts, before = [], [], None
    for row, pairs in enumerate(log.pairs):
        now = Observation(row * scn.record_every, [(ids[a], ids[b]) for a, b in pairs], log.lambda2[row],
                          [[ids[a] for a in part] for part in components(len(ids), *zip(*pairs))] if pairs else
                          [[rid] for rid in ids])
        expected.append(change_line(before, now, log.t[row], every=every))
        starts.append(change_line(None, now, log.t[row]))  # the line of a watch begun at this row
        before = now
    first = starts.index(seen[0])
    assert seen[1:] == [e for e in expected[first + 1:] if e is not None], "the lines after the first are simulate's"
    return first
