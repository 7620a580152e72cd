"""`swarm sweep`: its rows against `swarm simulate` of each row's scenario, bit for bit; the batch against the
simulator variant by variant; invalid variants in their rows; bad options; a stopped sweep resumed; a Dask
cluster's sweep against the local one."""

from __future__ import annotations

import csv
import dataclasses
import json

import numpy as np
import pytest
from procs import Proc
from typer.testing import CliRunner

from swarm.batch import simulate_batch
from swarm.cli.app import app
from swarm.law import Limits
from swarm.scenarios import load_scenario, parse_scenario_text
from swarm.simulator import simulate
from swarm.sweeps.run import figures_of


def read_csv(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


def sweep(*args, timeout=300):
    code, out, err = Proc("sweep", *args).finish(timeout)
    return code, out, err


def test_a_batch_is_each_variant_simulated_alone_bit_for_bit():
    """paper-switching (its graph switches twice a second) with gains, boundary layers, limits and the reference
    varied: each variant's trajectory and largest commands from one vectorised batch equal `simulate` alone."""
    base = load_scenario("paper-switching").with_duration(1.2)
    variants = []
    for k1, layer, v_max, v0 in [(2.0, 0.0, np.inf, 6.0), (3.0, 0.05, 40.0, 6.0), (1.0, 0.0, 20.0, 4.0)]:
        s = dataclasses.replace(base, gains=dataclasses.replace(base.gains, k1=k1, boundary_layer=layer),
                                limits=Limits(v_max=v_max))
        variants.append(dataclasses.replace(s, reference=dataclasses.replace(
            s.reference, v0=dataclasses.replace(s.reference.v0, mean=v0))))
    for scn, traj in zip(variants, simulate_batch(variants)):
        alone, _ = simulate(scn, track_commands=True)
        for name in ("t", "x", "y", "theta", "ref"):
            assert np.array_equal(getattr(alone, name), getattr(traj, name)), name
        assert alone.max_command == traj.max_command
        assert figures_of(scn, alone) == figures_of(scn, traj)


@pytest.mark.parametrize("name, changes", [
    ("crossing", [{}, {"safety.radius": 0.25}, {"safety.gain": 1.0, "gains.k1": 3.0}, {"limits.v_max": 0.3},
                  {"safety.sensing_range": 0.65}]),
    ("turtlebot", [{}, {"safety.arena": [-2.5, 2.5, -3.5, 2.0]}, {"safety.lookahead": 0.08}]),
])
def test_safety_variants_batch_each_one_as_simulated_alone(name, changes):
    """Variants with [safety] (radius, gain, sensing range, look-ahead, walls and limits varied) in one batch:
    each variant's robots sense only each other, and its trajectory, the samples its filter acted at, and
    metrics' `safety` (the least distance, when and between whom; the filter's counts) equal `simulate` alone."""
    from swarm.batch import batch_key, batchable
    from swarm.metrics import run_metrics

    base = load_scenario(name).with_duration(25.0)
    variants = [base.replace(c) if c else base for c in changes]
    assert all(batchable(v) for v in variants) and len({batch_key(v) for v in variants}) == 1
    for scn, traj in zip(variants, simulate_batch(variants)):
        alone, _ = simulate(scn, track_commands=True)
        for key in ("x", "y", "theta", "filtering"):
            assert np.array_equal(getattr(alone, key), getattr(traj, key)), key
        assert alone.max_command == traj.max_command
        a, b = (run_metrics(scn, t, mode="simulate", wall_seconds=0.0)["safety"] for t in (alone, traj))
        assert a == b and a["min_distance"] is not None and sum(a["filter_active_steps"].values()) > 0


@pytest.mark.parametrize("maintain", [True, False])
def test_range_limited_variants_batch_each_one_as_simulated_alone(maintain):
    """range-limited with its range, hysteresis and a gain varied, kept connected or not, in one batch: each
    variant's graph is decided step by step from its own poses, and its trajectory, per-sample edges and metrics'
    `communication` (edges added and removed, least lambda2, split samples; the filter's counts with maintain)
    equal `simulate` alone."""
    from swarm.batch import batch_key
    from swarm.metrics import run_metrics

    base = load_scenario("range-limited").with_duration(30.0).replace("communication.maintain", maintain)
    variants = [base] + [base.replace(c) for c in ({"communication.range": 0.8}, {"gains.k1": 3.0},
                                                   {"communication.range": 0.9, "communication.hysteresis": 0.25})]
    assert len({batch_key(v) for v in variants}) == 1
    for scn, traj in zip(variants, simulate_batch(variants)):
        alone, _ = simulate(scn, track_commands=True)
        for key in ("x", "y", "theta"):
            assert np.array_equal(getattr(alone, key), getattr(traj, key)), key
        assert alone.graph.pairs == traj.graph.pairs and alone.max_command == traj.max_command
        a, b = (run_metrics(scn, t, mode="simulate", wall_seconds=0.0)["communication"] for t in (alone, traj))
        assert a == b and a["edges_added"] > 0 and (a["disconnected_steps"] > 0) != maintain


def test_a_batchs_graphs_are_each_variants_links_alone():
    """BatchLinks, step after step over random moves: each variant's edges, added and removed, are those
    swarm.communication.Links decides for it alone (every pair up to ALL_PAIRS_UP_TO robots, the cells beyond)."""
    from swarm.batch_sensing import BatchLinks
    from swarm.communication import Links

    rng = np.random.default_rng(5)
    for m in (6, 60):
        base = load_scenario("range-limited")
        scns = [dataclasses.replace(base, robots=base.robots[:1] * m, communication=dataclasses.replace(
            base.communication, range=r, hysteresis=h)) for r, h in ((0.7, 0.2), (1.1, 0.3), (0.9, 0.0))]
        offsets = np.zeros((2, m))
        batch = BatchLinks(scns)
        alone = [Links(s.communication, m, offsets) for s in scns]
        side = 0.4 * m ** 0.5
        x, y = rng.uniform(0, side, 3 * m), rng.uniform(0, side, 3 * m)
        for _ in range(40):
            x, y = x + rng.normal(0, 0.1, 3 * m), y + rng.normal(0, 0.1, 3 * m)
            batch.update(x, y)
            for v, links in enumerate(alone):
                links.update(x[v * m:(v + 1) * m], y[v * m:(v + 1) * m])
                i, j = batch._variant(v)
                assert np.array_equal(i, links.i) and np.array_equal(j, links.j)
                assert (batch.added[v], batch.removed[v]) == (links.added, links.removed)
        assert batch.added.min() > 0 and batch.removed.min() > 0


def test_a_safety_batch_cut_over_threads_steps_as_one_block():
    """A batch of 24 safety variants (144 columns) stepped in two blocks of columns, as a large batch is on two
    cores: the filter's parameters are cut with the columns; the same bits as one block."""
    from swarm.simulator import BlockStepper

    base = load_scenario("crossing").with_duration(8.0)
    variants = [base.replace({"safety.radius": float(r), "limits.v_max": float(v)})
                for r in np.linspace(0.2, 0.34, 8) for v in (0.2, 0.22, 0.25)]
    two = simulate_batch(variants, stepper=BlockStepper(6 * len(variants), workers=2, min_robots=4))
    for one, cut in zip(simulate_batch(variants), two):
        assert np.array_equal(one.x, cut.x) and np.array_equal(one.filtering, cut.filtering)
    assert two[5].safety.acting.sum() > 0


def test_a_batch_senses_within_each_variant_as_near_pairs_does_alone():
    """BatchSensing's pairs, side by side: those near_pairs finds in each variant alone (its own range; every
    pair up to ALL_PAIRS_UP_TO robots, the cell list beyond), offset to the variant's columns, in the same order."""
    from swarm.batch_sensing import BatchSensing
    from swarm.safety import near_pairs

    rng = np.random.default_rng(3)
    for m in (6, 60):
        base = load_scenario("crossing")
        scns = [dataclasses.replace(base, robots=base.robots[:1] * m, safety=dataclasses.replace(
            base.safety, sensing_range=r)) for r in (0.8, 1.3, 0.9)]
        sensing = BatchSensing(scns)
        x, y = rng.uniform(0, 4, 3 * m), rng.uniform(0, 4, 3 * m)
        got = sensing.near(x, y)
        want = [near_pairs(x[v * m:(v + 1) * m], y[v * m:(v + 1) * m], s.safety.sensing_range)
                for v, s in enumerate(scns)]
        for part, offset in ((0, True), (1, True), (2, False)):
            expected = np.concatenate([w[part] + (v * m if offset else 0) for v, w in enumerate(want)])
            assert np.array_equal(got[part], expected)


def test_rows_equal_swarm_simulate_of_their_scenario(tmp_path):
    """A grid of two gains and the reference's speed, over two seeds of perturbed starts, on two workers: each
    row's figures in sweep.csv are those of `swarm simulate` of the scenario `swarm sweep show` prints for it."""
    out = tmp_path / "s"
    code, stdout, err = sweep("paper-fixed", "--duration", "1", "--vary", "gains.k1=1,2.5", "--vary",
                              "reference.v0=5:6:2", "--seeds", "2", "--perturb-initial", "0.3,0.1", "--out", out,
                              "--workers", "2")
    assert code == 0, err
    cols, rows = read_csv(out / "sweep.csv")
    assert [r[0] for r in rows] == [str(i) for i in range(8)] and {r[cols.index("status")] for r in rows} == {"ok"}
    assert [r[cols.index("seed")] for r in rows] == ["0", "1"] * 4
    assert "best:" in stdout or "every row" in stdout
    assert (out / "heatmap.png").exists() and (out / "seeds_boxplot.png").exists()
    for i in (0, 3, 6):
        code, toml, err = Proc("sweep", "show", out, i).finish()
        assert code == 0, err
        (tmp_path / f"row{i}.toml").write_text(toml)
        code, sim, err = Proc("simulate", tmp_path / f"row{i}.toml", "--json").finish()
        assert code == 0, err
        m = json.loads(sim.strip().splitlines()[-1])
        row = dict(zip(cols, rows[i]))
        for k, v in m["final"].items():
            assert row[f"final_{k}"] == repr(v), (i, k)
        for k, v in m["settling_time"].items():
            assert row[f"settling_{k}"] == ("" if v is None else repr(v)), (i, k)
        scn = parse_scenario_text(toml)
        traj, _ = simulate(scn, track_commands=True)
        assert (float(row["max_abs_v"]), float(row["max_abs_omega"])) == traj.max_command
    # the seeds moved the starts, the same way for every variant of a seed
    a, b = (parse_scenario_text(Proc("sweep", "show", out, i).finish()[1]) for i in (0, 2))
    assert np.array_equal(a.initial_poses, b.initial_poses)
    assert not np.array_equal(a.initial_poses, load_scenario("paper-fixed").initial_poses)


def test_an_invalid_variant_is_reported_in_its_row_and_the_others_run(tmp_path):
    code, stdout, err = sweep("paper-fixed", "--duration", "0.5", "--vary", "topology.weight=2,-1,1.5", "--out",
                              tmp_path / "s", "--workers", "1")
    assert code == 0, err
    cols, rows = read_csv(tmp_path / "s" / "sweep.csv")
    status = [r[cols.index("status")] for r in rows]
    assert status[0] == status[2] == "ok"
    assert status[1].startswith("invalid: topology.weight: must be > 0, got -1.0")
    assert "2 rows ran, 1 invalid as scenarios" in stdout


@pytest.mark.parametrize("args,message", [
    (["--vary", "gains.k9=1,2"], "error: --vary gains.k9: unknown field (gains has: k1, k2, k3, rho1, rho2"),
    (["--vary", "reference.v0.mean=1,2"], "error: --vary reference.v0.mean: reference.v0 is a number; it has no "
                                          "field 'mean'"),
    (["--vary", "robots.2.id=7"], "error: --vary robots.2.id: a robot's id names it; it cannot vary"),
    (["--vary", "gains.k1"], "error: --vary: 'gains.k1': expected [LABEL=]FIELD=V1,V2,... or "
                             "[LABEL=]FIELD=START:STOP:COUNT"),
    (["--vary", " =gains.k1=1,2"], "error: --vary: ' =gains.k1=1,2': an empty LABEL (give LABEL=FIELD=VALUES"),
    (["--vary", "gain=gains.k9=1,2"], "error: --vary gains.k9: unknown field (gains has: k1, k2, k3"),
    (["--vary", "gains.k1=1,x"], "error: --vary gains.k1: 'x' is not a number"),
    (["--vary", "gains.k1=1:2:0"], "error: --vary gains.k1: '1:2:0': COUNT must be a whole number >= 1"),
    (["--vary", "robots.9.initial=[0,0,0]"], "error: --vary robots.9.initial: '9' is not a robot id of the "
                                             "scenario (ids: 1, 2, 3, 4, 5)"),
    (["--vary", "robots.3.initial=[0,0]"], "error: --vary robots.3.initial: '[0,0]': expected 3 numbers, got 2"),
    (["--vary", "gains.k1=1,2", "--vary", "gains.k2=1", "--zip"],
     "error: --zip: the varied fields need as many values each, got gains.k1: 2, gains.k2: 1"),
    (["--vary", "gains.k1=1,2", "--seeds", "3"], "error: --seeds: 3 seeds without --perturb-initial would all run "
                                                 "the same scenario"),
    (["--vary", "gains.k1=1,2", "--perturb-initial", "0.1"], "error: --perturb-initial: '0.1': expected "
                                                             "SIGMA_XY,SIGMA_THETA"),
    (["--vary", "gains.k1=1,2", "--figure", "speed"], "error: --figure: 'speed' is not a figure of a sweep"),
    (["--vary", "safety.radius=0.2,0.3"], "error: --vary safety.radius: the scenario has no [safety] section"),
    ([], "error: --vary: nothing to sweep"),
])
def test_bad_sweep_options_are_one_line_errors_before_anything_runs(tmp_path, args, message):
    r = CliRunner().invoke(app, ["sweep", "paper-fixed", *args, "--out", str(tmp_path / "s")])
    err = r.stderr
    assert r.exit_code == 2 and err.strip().startswith(message) and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "s").exists()


def test_a_stopped_sweep_resumes_where_it_stopped(tmp_path):
    """A sweep whose csv holds three rows and a torn fourth (stopped while writing): --resume runs the rest only,
    and the result equals the sweep run at once; without --resume the folder is refused, and so is another sweep."""
    args = ["paper-fixed", "--duration", "0.5", "--vary", "gains.k3=1:3:6", "--workers", "1"]
    code, _, err = sweep(*args, "--out", tmp_path / "whole")
    assert code == 0, err
    whole = (tmp_path / "whole" / "sweep.csv").read_text()
    part = tmp_path / "part"
    part.mkdir()
    (part / "sweep.json").write_text((tmp_path / "whole" / "sweep.json").read_text())
    lines = whole.splitlines(keepends=True)
    (part / "sweep.csv").write_text("".join(lines[:4]) + lines[4][:20])
    code, _, err = sweep(*args, "--out", part)
    assert code == 2 and "already holds a sweep (--resume to finish it" in err
    code, _, err = sweep(*args[:-2], "--vary", "gains.k2=1,2", "--workers", "1", "--out", part, "--resume")
    assert code == 2 and "holds another sweep" in err
    code, _, err = sweep(*args, "--out", part, "--resume")
    assert code == 0, err
    assert "(3 to run, 3 already done)" in err
    assert (part / "sweep.csv").read_text() == whole


def test_a_sweep_on_a_dask_cluster_equals_the_local_one(tmp_path):
    """Two Dask workers on a LocalCluster run the batches: the same csv as the local processes."""
    distributed = pytest.importorskip("distributed", reason="Dask is the optional extra [cluster]")
    args = ["paper-fixed", "--duration", "0.5", "--vary", "gains.k1=1,2,3", "--vary", "gains.rho1=1,2"]
    code, _, err = sweep(*args, "--out", tmp_path / "local", "--workers", "2")
    assert code == 0, err
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  host="127.0.0.1") as cluster:
        code, _, err = sweep(*args, "--out", tmp_path / "dask", "--cluster", cluster.scheduler_address)
    assert code == 0, err
    assert (tmp_path / "dask" / "sweep.csv").read_text() == (tmp_path / "local" / "sweep.csv").read_text()


def test_lockstep_with_adaptive_gains_equals_simulate(tmp_path):
    """Each robot process adapts its own rho from its own sliding variables: the trajectory and every robot's
    rho1, rho2 at every sample equal `swarm simulate`'s bit for bit."""
    code, _, err = Proc("simulate", "adaptive-rho", "--duration", "3", "--out", tmp_path / "sim").finish()
    assert code == 0, err
    code, _, err = Proc("run", "--viewer", "none", "adaptive-rho", "--duration", "3", "--out", tmp_path / "run"
                        ).finish(240)
    assert code == 0, err
    a, b = np.load(tmp_path / "sim" / "trajectory.npz"), np.load(tmp_path / "run" / "trajectory.npz")
    for key in ("x", "y", "theta", "rho1", "rho2"):
        assert np.array_equal(a[key], b[key]), key
    assert not np.all(a["rho2"][-1] == a["rho2"][0])  # they adapted


def test_a_sweep_over_the_adaptation_rate_batches_adaptive_and_fixed_rows(tmp_path):
    """rate = 0 (the paper's fixed gains) and rate > 0 in one sweep: each row equals simulate of its scenario."""
    code, _, err = sweep("adaptive-rho", "--duration", "2", "--vary", "gains.rho_adaptive.rate=0,1,4",
                         "--out", tmp_path / "s", "--workers", "1")
    assert code == 0, err
    cols, rows = read_csv(tmp_path / "s" / "sweep.csv")
    for i, row in enumerate(rows):
        toml = Proc("sweep", "show", tmp_path / "s", i).finish()[1]
        scn = parse_scenario_text(toml)
        assert scn.gains.rho_rate == [0.0, 1.0, 4.0][i]
        traj, _ = simulate(scn, track_commands=True)
        assert figures_of(scn, traj) == {k: (None if v == "" else float(v)) for k, v in zip(cols, row)
                                         if k.startswith(("final_", "settling_", "max_"))}
