"""The bare exchange, the speed benchmarks' baseline and floor: it must be the graph the swarm runs, keep to the
wall clock when paced, and refuse bad options in one line. (Its speed is printed by the benchmarks, not tested.)"""

import subprocess
import sys

import pytest

from swarm.benchmarks.exchange import exchange_run, neighbours
from swarm.benchmarks.realtime_speed import GENERATED_HALF_DEGREE
from swarm.generate import generate_scenario_data


@pytest.mark.parametrize("n", [3, 5, 6, 11, 50])
def test_the_floor_runs_on_the_graph_generated_scenarios_have(n):
    ring = generate_scenario_data(n, duration_s=1.0)["topology"]["graphs"]["ring"]
    edges = {(min(i, j) - 1, max(i, j) - 1) for i, j in ring}  # robot ids from 1
    from_neighbours = {(min(i, j), max(i, j)) for i in range(n) for j in neighbours(i, n, GENERATED_HALF_DEGREE)}
    assert from_neighbours == edges


def test_chain_neighbours():
    assert [neighbours(i, 4, 0) for i in range(4)] == [[1], [0, 2], [1, 3], [2]]


@pytest.mark.realtime
@pytest.mark.parametrize("delivery", ["thread", "fifo"])
def test_paced_exchange_never_runs_ahead_of_the_wall_clock(delivery):
    steps, rate = 60, 200.0
    r = exchange_run(3, steps, delivery, rate=rate)
    # from the first tick to the end of the last step is at least steps - 1 periods
    assert 0 < r["pace"] <= steps / (steps - 1) + 1e-3
    assert 0 <= r["held"] <= 1 and r["age_p99_s"] >= 0
    if delivery == "fifo":  # blocks for every message: never goes on without one
        assert r["held"] == 0 and r["age_p99_s"] == 0


@pytest.mark.parametrize("args, message", [
    (["--rate", "-1"], "--rate: -1 is not a rate"),
    (["--processes", "1"], "--processes: 1 is too few"),
    (["--half-degree", "3"], "--half-degree: 3 does not fit 5 processes: give 0 (a chain) to 2"),
])
def test_bad_options_get_one_line(args, message):
    p = subprocess.run([sys.executable, "-m", "swarm.benchmarks.exchange", *args], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 2
    assert message in p.stderr and "Traceback" not in p.stderr


def test_the_sweep_and_safety_benchmarks_run_small_and_print_their_baselines():
    """Their figures are printed, not tested: here they run tiny, so that they keep working."""
    p = subprocess.run([sys.executable, "-m", "swarm.benchmarks.sweep_speed", "--variants", "16", "--loop-sample",
                        "2", "--duration", "0.5", "--workers", "2"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "16 variants of paper-fixed" in p.stdout and "loop of simulate" in p.stdout and "speed-up" in p.stdout
    p = subprocess.run([sys.executable, "-m", "swarm.benchmarks.safety_speed", "--robots", "400", "--steps", "5",
                        "--rounds", "1", "--seconds", "2", "--small-s", "0.5"], capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    assert "filter off" in p.stdout and "filter on" in p.stdout and "a robot at 50 Hz" in p.stdout
    assert "turtlebot (5 robots): filter off" in p.stdout and "x the time per step" in p.stdout


def test_the_mesh_model_counts_the_flows_a_site_layout_has():
    """30 robots on a ring lattice of degree 4, 10 per site in ring order, at 20 Hz sampled every step: a middle
    site's link carries the states of the 2 + 2 robots at each of its two boundaries (one copy per other router),
    its 10 robots' samples to the launcher's site, and the launcher's progress."""
    from swarm.benchmarks.mesh_rates import PROGRESS_HZ, model
    from swarm.generate import generate_scenario_data
    from swarm.scenarios import parse_scenario_data

    scn = parse_scenario_data(generate_scenario_data(30, duration_s=1.0, dt_s=0.05, record_interval_s=0.05))
    site_of = {rid: j // 10 for j, rid in enumerate(scn.robot_ids)}
    m = model(scn, site_of, 20.0)
    assert m["site-2"]["in"] == 4 * 20 + PROGRESS_HZ  # robots 9, 10 (of site 1) and 21, 22 (of site 3)
    assert m["site-2"]["out"] == 4 * 20 + 10 * 20  # its boundary robots' states, its samples
    informed = sum(1 for r in scn.robots if r.informed > 0)
    assert m["launcher"]["in"] == 30 * 20 + informed * 20  # every sample, the informed robots' again


@pytest.mark.realtime
def test_the_trigger_benchmark_runs_small_and_prints_both_runs_and_the_floor():
    """Realtime runs measured from /proc (realtime_speed's sampler, which it shares): tiny, so that it keeps
    working; its figures are printed, not tested."""
    p = subprocess.run([sys.executable, "-m", "swarm.benchmarks.trigger_cost", "--seconds", "3", "--pairs", "1",
                        "--rates", "100"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "100 Hz: floor, the bare exchange paced at 100 Hz" in p.stdout
    assert "no trigger" in p.stdout and "trigger 0.1" in p.stdout and "x less CPU per robot-step" in p.stdout
