"""The simulator against the paper's claims (4)-(7), the reference against closed forms, and the metrics."""


import numpy as np
import pytest

from swarm.batch import simulate_batch
from swarm.generate import generate_scenario_data
from swarm.metrics import errors, run_metrics, settling_time, wrap_angle
from swarm.reference import THETA0, X0, Y0, ReferenceSpec, Signal, reference_table
from swarm.scenarios import load_scenario, parse_scenario_data
from swarm.simulator import BlockStepper, simulate


@pytest.fixture(scope="module", params=["paper-fixed", "paper-switching"])
def paper_run(request):
    scn = load_scenario(request.param)
    traj, wall = simulate(scn)
    return scn, traj, wall


def test_paper_scenarios_satisfy_4_to_7(paper_run):
    """Final centroid error < 0.1 m, heading < 0.02 rad, formation < 0.15 m with the paper's gains, exact sign()."""
    scn, traj, _ = paper_run
    err = errors(scn, traj)
    assert err["centroid"][-1] < 0.1
    assert err["heading"][-1] < 0.02
    assert err["formation"][-1] < 0.15
    # and they did converge from far away: the start is metres and radians off
    assert err["centroid"][0] > 1.0 and err["formation"][0] > 2.0 and err["heading"][0] > 1.0
    # the errors stay small over the last 10 s, not just at the final sample
    last = traj.t >= scn.duration - 10.0
    assert err["centroid"][last].max() < 0.1 and err["formation"][last].max() < 0.15


def test_trajectory_is_sampled_every_record_interval(paper_run):
    scn, traj, wall = paper_run
    n = int(round(scn.duration / scn.record_interval)) + 1
    assert traj.t.shape == (n,) and traj.x.shape == traj.y.shape == traj.theta.shape == (n, 5)
    np.testing.assert_allclose(np.diff(traj.t), scn.record_interval, rtol=1e-9)
    np.testing.assert_allclose(traj.x[0], scn.initial_poses[0])
    # the reference column is the paper's circle
    np.testing.assert_allclose(traj.ref[:, 0], 12 * np.sin(0.5 * traj.t), atol=1e-9)
    np.testing.assert_allclose(traj.ref[:, 1], -12 * np.cos(0.5 * traj.t), atol=1e-9)
    m = run_metrics(scn, traj, mode="simulate", wall_seconds=wall)
    assert m["steps"] == 60000 and m["robot_steps_per_second"] == pytest.approx(5 * m["steps_per_second"])


def test_reference_quadrature_against_closed_form():
    """v0 = 6 + sin(0.3 t), omega0 = 0.5: x0 = 12 sin(0.5t) + [cos(0.2t)/0.2 - cos(0.8t)/0.8]/2 + C."""
    ref = ReferenceSpec(v0=Signal(6.0, ((1.0, 0.3, 0.0),)), omega0=Signal(0.5), initial=(0.0, -12.0, 0.0))
    table = reference_table(ref, 0.001, 20000)
    t = np.arange(20001) * 0.001
    x0 = 12 * np.sin(0.5 * t) + 0.5 * (np.cos(0.2 * t) / 0.2 - np.cos(0.8 * t) / 0.8) - 0.5 * (1 / 0.2 - 1 / 0.8)
    y0 = -12 * np.cos(0.5 * t) + 0.5 * (np.sin(0.2 * t) / 0.2 - np.sin(0.8 * t) / 0.8) + (-12 + 12)
    np.testing.assert_allclose(table[:, X0], x0, atol=1e-10)
    np.testing.assert_allclose(table[:, Y0], y0 + 0.0, atol=1e-10)
    np.testing.assert_allclose(table[:, THETA0], 0.5 * t, atol=1e-12)


def test_time_varying_omega0_integrates_theta0_in_closed_form():
    ref = ReferenceSpec(v0=Signal(3.0), omega0=Signal(0.2, ((0.5, 1.0, 0.3),)), initial=(1.0, 2.0, 0.1))
    t = np.arange(1001) * 0.01
    table = reference_table(ref, 0.01, 1000)
    np.testing.assert_allclose(table[:, THETA0], 0.1 + 0.2 * t + 0.5 * (np.cos(0.3) - np.cos(t + 0.3)), atol=1e-12)
    # half the step, same points: the quadrature has converged
    fine = reference_table(ref, 0.005, 2000)[::2]
    np.testing.assert_allclose(table[:, :2], fine[:, :2], atol=1e-11)
    # the speed along the path is v0
    speed = np.hypot(np.diff(fine[:, X0]), np.diff(fine[:, Y0])) / 0.01
    np.testing.assert_allclose(speed, 3.0, rtol=1e-4)


def test_settling_time_and_wrap():
    t = np.arange(6) * 1.0
    assert settling_time(t, np.array([1.0, 0.5, 0.01, 0.2, 0.01, 0.0]), 0.05) == 4.0
    assert settling_time(t, np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.1]), 0.05) is None
    assert settling_time(t, np.zeros(6), 0.05) == 0.0
    np.testing.assert_allclose(wrap_angle(np.array([np.pi, -np.pi, 3 * np.pi, 0.1 - 2 * np.pi])), [np.pi, np.pi, np.pi, 0.1])


def test_seven_robots_three_graphs_converge_towards_the_pattern(seven_doc):
    seven_doc["duration"] = 30.0
    scn = parse_scenario_data(seven_doc)
    traj, _ = simulate(scn)
    err = errors(scn, traj)
    assert err["formation"][-1] < 0.1 * err["formation"][0]
    assert err["heading"][-1] < 0.05


def test_turtlebot_converges_within_its_limits_and_its_lab():
    """The `turtlebot` scenario: the errors settle within (0.05 m, 0.01 rad, 0.05 m) and stay there, every command
    within the Burger's limits, every robot inside the lab's 3.3 x 4.4 m, never two closer than its radius."""
    scn = load_scenario("turtlebot")
    traj, _ = simulate(scn)
    m = run_metrics(scn, traj, mode="simulate", wall_seconds=1.0)
    assert all(t is not None and t < 80.0 for t in m["settling_time"].values()), m["settling_time"]
    err = errors(scn, traj)
    assert err["centroid"][0] > 1.0 and err["heading"][0] > 0.5  # it starts far from the pattern
    assert -1.8 <= traj.x.min() and traj.x.max() <= 1.6 and -2.9 <= traj.y.min() and traj.y.max() <= 1.5
    assert m["safety"]["min_distance"] >= scn.safety.radius
    # the commands a robot would send: its pose's change per step never exceeds the limits
    dt = scn.dt * scn.record_every
    speed = np.hypot(np.diff(traj.x, axis=0), np.diff(traj.y, axis=0)) / dt
    turn = np.abs(np.diff(traj.theta, axis=0)) / dt
    assert speed.max() <= scn.limits.v_max + 1e-9 and turn.max() <= scn.limits.omega_max + 1e-9
    assert speed.max() > 0.9 * scn.limits.v_max  # and the limits were reached (it saturated at the start)


def test_blocks_with_the_safety_filter_give_the_same_run_bit_for_bit():
    """The filter senses the whole swarm and each block filters its own robots: the same bits as one block, and
    the same safety figures."""
    from swarm.generate import dense_scenario_data

    scn = parse_scenario_data(dense_scenario_data(1200, duration_s=0.5, dt_s=0.01))
    one, _ = simulate(scn, stepper=BlockStepper(1200, workers=1))
    three, _ = simulate(scn, stepper=BlockStepper(1200, workers=3, min_robots=400))
    for name in ("x", "y", "theta", "filtering"):
        assert np.array_equal(getattr(one, name), getattr(three, name)), name
    assert one.safety.acting.sum() > 100 and np.array_equal(one.safety.acting, three.safety.acting)
    assert one.safety.min_distance == three.safety.min_distance


def test_blocks_on_several_cores_give_the_same_run_bit_for_bit():
    """A large swarm is stepped in one block of columns per core; every robot's numbers are those of the one-block
    run, through a graph switch and with a robot leaving and coming back (the frozen columns, the joiner's seed)."""
    doc = generate_scenario_data(1500, duration_s=0.3, dt_s=0.001, record_interval_s=0.005)
    n = len(doc["robots"])
    doc["topology"]["graphs"]["other"] = [[i, i % n + 1] for i in range(1, n + 1)]
    doc["topology"]["schedule"] = [[0.0, "ring"], [0.1, "other"]]
    doc["robots"][699]["active"] = [[0.0, 0.05], [0.2, 0.3]]  # robot 700 leaves, and comes back
    scn = parse_scenario_data(doc)
    one, _ = simulate(scn, stepper=BlockStepper(n, workers=1))
    blocks = BlockStepper(n, workers=3, min_robots=600)
    assert [hi - lo for lo, hi in blocks.bounds] == [512, 512, 476]
    three, _ = simulate(scn, stepper=blocks)
    for name in ("x", "y", "theta", "active"):
        assert np.array_equal(getattr(one, name), getattr(three, name)), name
    assert not one.active.all()  # the leave and the join did happen


def test_an_error_settling_into_a_band_above_its_tolerance_is_named_with_the_band_and_when():
    """The honest first run: an error that stops shrinking above the tolerance (the exact sign's limit cycle)
    reads as a band it stays within from some time, not only as 'never'; a growing error is no band."""
    from swarm.metrics import residual_band

    t = np.linspace(0.0, 60.0, 601)
    settled = 3.0 * np.exp(-t / 4.0) + 0.06 + 0.01 * np.sin(7.0 * t)  # decays onto 0.05-0.07
    band, from_s = residual_band(t, settled)
    assert 0.07 <= band <= 0.09  # a quarter above the last quarter's largest (0.07)
    assert np.all(settled[t >= from_s] <= band) and settled[np.searchsorted(t, from_s) - 1] > band
    assert residual_band(t, 0.01 * t) is None  # still growing


def test_the_summary_says_what_a_band_is(tmp_path):
    from swarm.cli.common import summary_table

    m = {"scenario": "s", "mode": "simulate", "robots": 5, "steps": 10, "dt": 0.001, "duration": 0.01,
         "wall_seconds": 1.0, "final": {"centroid_error": 0.06, "heading_error": 0.001, "formation_error": 0.01},
         "settling_time": {"centroid": None, "heading": 1.0, "formation": 2.0},
         "residual_band": {"centroid": {"band": 0.08, "from_s": 23.8}}}
    text = summary_table(m)
    assert "never (0.05 m); stays within 0.08 m from 23.8 s" in text
    assert "the exact sign's limit cycle, first order in dt: docs/equations.md" in text


@pytest.mark.parametrize("name", ["adaptive-rho", "adaptive-wander"])
def test_adaptive_sliding_gains_with_their_defaults_reach_the_errors_of_gains_tuned_to_the_bound(name):
    """Issue 34's target. `adaptive-rho` (a reference at 6 +- 3 m/s) and `adaptive-wander` (speed 4 +- 2 m/s and
    turn rate 0.3 +- 0.4 rad/s) start at rho1 = rho2 = 0.1 where Remark 2 asks far more: fixed there, the swarm
    ends metres from the reference; adapting with rho_adaptive's defaults it ends within 1.5x of the formation
    error of gains fixed at Remark 2's bounds (which the robots are not told), and rho2 near the bound."""
    scn = load_scenario(name)
    b = scn.reference_bounds
    gains = scn.gains
    tuned = scn.replace({"gains.rho_adaptive": False, "gains.rho1": max(b.max_theta0_ddot, gains.rho1),
                         "gains.rho2": b.max_z20_dot})
    stuck = scn.replace("gains.rho_adaptive", False)
    traj, best, bad = simulate_batch([scn, tuned, stuck], track_commands=False)  # each is simulate's, bit for bit
    final = {k: run_metrics(s, t, mode="simulate", wall_seconds=1.0)["final"]
             for k, s, t in (("adaptive", scn, traj), ("tuned", tuned, best), ("stuck", stuck, bad))}
    assert final["adaptive"]["formation_error"] <= 1.5 * final["tuned"]["formation_error"], final
    assert final["adaptive"]["centroid_error"] <= 1.5 * final["tuned"]["centroid_error"], final
    assert final["stuck"]["centroid_error"] > 2.0 and final["stuck"]["formation_error"] > 1.0, final
    rho2 = traj.rho[1, -1]
    assert np.all((0.8 * b.max_z20_dot <= rho2) & (rho2 <= 2.0 * b.max_z20_dot)), (rho2, b.max_z20_dot)
    assert traj.rho.shape == (2, len(traj.t), 5) and np.all(traj.rho[:, 0] == 0.1)
    assert bad.rho is None and best.rho is None


def test_the_dead_zone_keeps_the_exact_signs_chattering_from_pumping_rho_up():
    """Without the dead zone (and no leak) the exact sign()'s chattering keeps feeding rho2 once the estimators
    slide: it goes on growing over the run's second half, and the larger chattering of a larger rho costs
    formation error; with the default dead zone each robot's rho2 stops where its estimator slides."""
    scn = load_scenario("adaptive-rho")
    bare = scn.replace("gains.rho_adaptive.dead_zone", 0.0)
    zoned, pumped = simulate_batch([scn, bare], track_commands=False)
    half = len(zoned.t) // 2
    assert np.allclose(zoned.rho[1, -1], zoned.rho[1, half], rtol=0.01), (zoned.rho[1, half], zoned.rho[1, -1])
    assert np.all(pumped.rho[1, -1] > 1.2 * pumped.rho[1, half]), (pumped.rho[1, half], pumped.rho[1, -1])
    f = [errors(s, t)["formation"][-1] for s, t in ((scn, zoned), (bare, pumped))]
    assert f[1] > 2 * f[0], f
