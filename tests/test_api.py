"""The Python API (`import swarm`): the same numbers as the command line, its errors as exceptions that name the
field, nothing of the network loaded for a simulation; the distributed run from Python equal to the simulation."""

import secrets
import subprocess
import sys

import numpy as np
import pytest

import swarm
from swarm.metrics import errors
from swarm.scenarios import load_scenario
from swarm.simulator import simulate as integrate


def test_import_swarm_is_light_and_its_names_are_the_api_not_modules():
    """`import swarm` loads no API until used; a simulation loads no zenoh, rerun or typer; importing the core
    modules does not rebind swarm.simulate, swarm.scenario or swarm.sweep (they were module names once)."""
    code = ("import sys, swarm; before = 'swarm.api' in sys.modules;"
            "import swarm.simulator, swarm.scenarios, swarm.sweeps.run;"
            "r = swarm.simulate('paper-fixed', duration=0.5);"
            "bad = sorted({m.split('.')[0] for m in sys.modules} & {'zenoh', 'rerun', 'typer', 'msgpack', 'agents'});"
            "print(before, callable(swarm.simulate) and callable(swarm.scenario) and callable(swarm.sweep), bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "True", "[]"], out
    assert set(swarm.__all__) <= set(dir(swarm))
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        swarm.nope  # noqa: B018


def test_simulate_returns_the_simulators_bits_and_the_figures_of_metrics():
    scn = swarm.scenario("paper-switching").replace("duration", 3.0)
    result = swarm.simulate(scn)
    traj, _ = integrate(scn)
    for name in ("t", "x", "y", "theta"):
        assert np.array_equal(getattr(result, name), getattr(traj, name)), name
    assert np.array_equal(np.stack([result.x0, result.y0, result.theta0], axis=1), traj.ref)
    err = errors(scn, traj)
    assert np.array_equal(result.formation_error, err["formation"]) and np.array_equal(result.heading_error,
                                                                                      err["heading"])
    assert result.final_centroid_error == err["centroid"][-1] == result.metrics["final"]["centroid_error"]
    assert result.mode == "simulate" and result.rho is None and result.active.all() and result.run_dir is None
    assert set(result.settling_time) == {"centroid", "heading", "formation"}
    assert "paper-switching" in repr(result) and "formation" in repr(result)
    same = swarm.simulate("paper-switching", duration=3.0)  # a name and a duration do the same
    assert np.array_equal(same.x, result.x)


def test_replace_makes_a_validated_scenario_and_refuses_in_one_line():
    scn = swarm.scenario("paper-fixed")
    changed = scn.replace({"gains.k1": 3.0, "reference.v0": 2.0, "robots.2.initial": (1.0, 2.0, 0.5)})
    assert (changed.gains.k1, changed.reference.v0.mean, changed.robots[1].initial) == (3.0, 2.0, (1.0, 2.0, 0.5))
    assert scn.gains.k1 == 2.0  # the scenario itself is unchanged
    assert scn.replace("gains.rho_adaptive", True).gains.adaptive
    for change, message in [(("gains.k1", -1.0), "gains.k1: must be > 0, got -1.0"),
                            (("gains.k9", 1.0), "gains.k9: unknown field (valid fields: k1, k2, k3, rho1, rho2,"),
                            (("safety.radius", 0.3), "safety.radius: the scenario has no [safety] section"),
                            (("robots.9.initial", [0, 0, 0]), "robots.9.initial: '9' is not a robot id of the "
                                                              "scenario (ids: 1, 2, 3, 4, 5)")]:
        with pytest.raises(swarm.ScenarioError) as exc:
            scn.replace(*change)
        assert str(exc.value).startswith(message) and "\n" not in str(exc.value), str(exc.value)
    with pytest.raises(TypeError, match="a path and a value, or one mapping"):
        scn.replace({"gains.k1": 1.0}, 2.0)
    with pytest.raises(swarm.ScenarioError, match="is neither a file nor a built-in scenario"):
        swarm.scenario("no-such-scenario")


def test_a_result_saves_the_run_folder_that_report_reads_and_draws_the_papers_figures(tmp_path):
    from swarm.report import load_run, write_report

    result = swarm.simulate("crossing", duration=4.0)
    folder = result.save(tmp_path / "run")
    scn, traj = load_run(folder)
    assert scn == result.scenario and np.array_equal(traj.x, result.x)
    figures = result.figures()
    assert set(figures) == {"centroid_x", "centroid_y", "heading", "path", "formation", "least_distance"}
    times = [t.get_text() for t in figures["path"].axes[0].texts]
    assert times[0] == "0 s" and times[-1] == "4 s" and len(times) == 7, times  # each snapshot says when
    lines = figures["path"].axes[0].get_lines()
    assert len(lines) >= 6 + 2  # every robot's own path, the desired path and the centroid's
    assert len(write_report(folder)) == 7


def test_a_result_writes_a_rerun_recording(tmp_path):
    from rerun.chunk import RrdReader

    result = swarm.simulate("paper-fixed", duration=0.5)
    path = result.to_rerun(tmp_path / "rec.rrd")
    entities = {c.entity_path for c in RrdReader(str(path)).stream().to_chunks()}
    assert {"/world/robots", "/plots/errors"} <= entities
    with pytest.raises(ValueError, match="must end in .rrd"):
        result.to_rerun(tmp_path / "rec.txt")


def test_sweep_rows_are_the_simulations_of_their_variants_and_the_command_lines_csv(tmp_path):
    from typer.testing import CliRunner

    from swarm.cli.app import app

    rows = swarm.sweep("paper-fixed", duration=2.0, vary={"gains.k1": [1.0, 3.0], "reference.v0": [2.0, 4.0]},
                       workers=1, labels={"reference.v0": "speed"}, out=tmp_path / "api")
    assert [r["row"] for r in rows] == [0, 1, 2, 3] and all(r["status"] == "ok" for r in rows)
    one = swarm.simulate(swarm.scenario("paper-fixed").replace({"gains.k1": 3.0, "reference.v0": 4.0}),
                         duration=2.0)
    assert rows[3]["final_formation_error"] == one.final_formation_error
    assert rows[3]["gains.k1"] == 3.0 and rows[3]["seed"] is None and rows[3]["settling_formation"] is None
    r = CliRunner().invoke(app, ["sweep", "paper-fixed", "--duration", "2", "--vary", "gains.k1=1,3", "--vary",
                                 "speed=reference.v0=2,4", "--workers", "1", "--out", str(tmp_path / "cli")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "cli" / "sweep.csv").read_text() == (tmp_path / "api" / "sweep.csv").read_text()
    # sweep.json keeps the label: the two definitions are one sweep
    assert (tmp_path / "cli" / "sweep.json").read_text() == (tmp_path / "api" / "sweep.json").read_text()
    assert rows.folder == tmp_path / "api" and {p.name for p in rows.plots} >= {"heatmap.png", "lines.png"}
    try:
        import pandas  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="needs pandas"):
            rows.dataframe()
    else:
        assert list(rows.dataframe().columns) == rows.columns


def test_sweep_refuses_bad_input_naming_the_field():
    for kw, message in [({"vary": {"gains.k9": [1.0]}}, "vary: gains.k9: unknown field (gains has: k1, k2, k3"),
                        ({"vary": {"gains.k1": "abc"}}, "vary['gains.k1']: expected a sequence of values"),
                        ({"vary": {"robots.1.initial": [[1, 2]]}}, "vary['robots.1.initial']: [1, 2]: expected 3 "
                                                                  "numbers, got 2"),
                        ({"vary": {}}, "vary: nothing to sweep"),
                        ({"vary": {"gains.k1": [1.0]}, "labels": {"gains.k2": "x"}}, "labels: 'gains.k2' is not a "
                                                                                    "varied field"),
                        ({"vary": {"gains.k1": [1.0]}, "seeds": 3}, "--seeds: 3 seeds without --perturb-initial")]:
        with pytest.raises(ValueError) as exc:
            swarm.sweep("paper-fixed", duration=1.0, **kw)
        assert str(exc.value).startswith(message), str(exc.value)


def test_readable_axis_names_for_the_varied_fields():
    from swarm.sweeps.spec import Vary, readable

    assert readable("reference.v0.terms.0.0") == "v0 amplitude (term 1) [m/s]"
    assert readable("reference.omega0.terms.1.1") == "omega0 frequency (term 2) [rad/s]"
    assert readable("gains.k1") == "k1" and readable("topology.weight") == "edge weight"
    assert Vary("gains.k1", (1.0,), "gain").name == "gain" and Vary("gains.k1", (1.0,)).name == "k1"


@pytest.mark.processes
def test_run_from_python_equals_the_simulation_and_its_failure_names_the_process(tmp_path):
    """`swarm.run(scn, mode="lockstep")`: one OS process per robot, blocking, the same Result as
    `swarm.simulate` bit for bit; a run that fails raises RunError naming the process."""
    scn = load_scenario("paper-switching").with_duration(2.0)
    lines = []
    result = swarm.run(scn, out=tmp_path / "run", namespace=f"t{secrets.token_hex(4)}", status=lines.append)
    same = swarm.simulate(scn)
    assert result.mode == "lockstep" and result.run_dir == tmp_path / "run"
    assert np.array_equal(result.x, same.x) and np.array_equal(result.theta, same.theta)
    assert (tmp_path / "run" / "metrics.json").is_file() and (tmp_path / "run" / "reports.json").is_file()
    with pytest.raises(swarm.RunError, match="robot-2|robot 2") as exc:
        swarm.run(scn, out=tmp_path / "failed", faults=["kill:robot-2@0.5"], on_failure="fail")
    assert "\n" not in str(exc.value)
    with pytest.raises(swarm.RunError, match="--fault: 'kill:robot-9@0.5': process 'robot-9' is not robot-N"):
        swarm.run(scn, out=tmp_path / "never", faults=["kill:robot-9@0.5"])
    with pytest.raises(TypeError, match="swarm.run: .*unexpected keyword argument 'no_such_option'"):
        swarm.run(scn, out=tmp_path / "never", no_such_option=1)


def test_a_script_that_sweeps_on_workers_without_a_main_guard_is_told_why(tmp_path):
    """Spawned workers import the calling script again; without `if __name__ == "__main__":` each would start a
    sweep of its own and die: the sweep says so in one line instead of a broken pool."""
    script = tmp_path / "sweep_it.py"
    script.write_text("import swarm\nswarm.sweep('paper-fixed', duration=0.5, vary={'gains.k1': [1.0, 2.0]}, "
                      "workers=2)\n")
    p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 1
    said = "swarm.sweeps.spec.SweepError: workers: a worker process died before its rows were done (a script " \
           "that sweeps on several processes keeps its work under"
    assert any(ln.startswith(said) for ln in p.stderr.splitlines()), p.stderr[-2000:]
