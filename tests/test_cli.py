"""The command line: JSON metrics, the run folder, and one-line errors with exit code 2."""

import json
import os
import subprocess
import sys
import tomllib

import numpy as np
import pytest
from typer.testing import CliRunner

from swarm.cli.app import app
from swarm.scenarios import load_scenario, parse_scenario_text

runner = CliRunner()
ENV = {"COLUMNS": "250"}


def swarm(*args, **kw):
    return runner.invoke(app, list(args), env=ENV, **kw)


def test_simulate_json_is_the_last_line_and_out_folder(tmp_path):
    out = tmp_path / "run"
    r = swarm("simulate", "paper-switching", "--duration", "1.5", "--json", "--out", str(out))
    assert r.exit_code == 0, r.output
    m = json.loads(r.stdout.strip().splitlines()[-1])
    assert set(m) >= {"scenario", "mode", "robots", "dt", "duration", "steps", "wall_seconds", "steps_per_second",
                      "robot_steps_per_second", "final", "settling_time"}
    assert (m["scenario"], m["mode"], m["robots"], m["dt"], m["duration"], m["steps"]) == (
        "paper-switching", "simulate", 5, 0.001, 1.5, 1500)
    assert set(m["final"]) == {"centroid_error", "heading_error", "formation_error"}
    assert set(m["settling_time"]) == {"centroid", "heading", "formation"}
    assert json.loads((out / "metrics.json").read_text()) == m
    resolved = parse_scenario_text((out / "scenario.toml").read_text())
    assert resolved.duration == 1.5 and resolved.robots == load_scenario("paper-switching").robots
    with np.load(out / "trajectory.npz") as f:
        assert f["t"].shape == (151,) and f["x"].shape == f["y"].shape == f["theta"].shape == (151, 5)
        assert f["ref"].shape == (151, 3)
        assert f["robot_ids"].tolist() == [1, 2, 3, 4, 5]


def test_simulate_summary_table(tmp_path):
    r = swarm("simulate", "paper-fixed", "--duration", "0.5", "--out", str(tmp_path))
    assert r.exit_code == 0, r.output
    assert "paper-fixed [simulate]: 5 robots, 500 steps of 1 ms" in r.stdout
    for key in ("centroid", "heading", "formation"):
        assert key in r.stdout


@pytest.mark.parametrize(
    "args,message",
    [
        (["simulate", "nope"], "error: scenario: 'nope' is neither a file nor a built-in scenario"),
        (["simulate", "paper-fixed", "--duration", "-2"], "error: --duration: must be > 0, got -2.0"),
        (["simulate", "paper-fixed", "--duration", "0.0005"], "error: --duration: 0.0005 s is not a whole number of steps"),
        (["scenario", "show", "nope"], "error: scenario: 'nope' is not a built-in scenario (built-ins: adaptive-rho, adaptive-wander, crossing, paper-fixed, paper-switching, range-limited, turtlebot)"),
        (["run", "paper-fixed", "--serve-bind", "127.0.0.1"], "error: --serve-bind: needs --viewer serve"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, message):
    r = swarm(*args)
    assert r.exit_code == 2
    assert r.stderr.strip() == r.stderr.strip().splitlines()[0]
    assert r.stderr.startswith(message), r.stderr


@pytest.mark.processes
def test_bad_scenario_file_through_the_real_console_script(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(load_scenario_text().replace("id = 3", "id = 2"))
    r = subprocess.run([sys.executable, "-m", "swarm.cli.app", "simulate", str(bad)], capture_output=True, text=True,
                       env={**os.environ, **ENV})
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert r.stderr.strip() == "error: robots[2].id: duplicate robot id 2 (also robots[1].id)"
    syntax = tmp_path / "syntax.toml"
    syntax.write_text('name = "x"\n[gains\nk1 = 2\n')
    r = subprocess.run([sys.executable, "-m", "swarm.cli.app", "scenario", "check", str(syntax)], capture_output=True,
                       text=True, env={**os.environ, **ENV})
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.startswith(f"error: {syntax}: TOML syntax error: ") and "line 2" in r.stderr


def load_scenario_text():
    from swarm.scenarios import builtin_text

    return builtin_text("paper-switching")


def test_scenario_list_show_check():
    r = swarm("scenario", "list")
    names = [line.split()[0] for line in r.stdout.splitlines()]
    assert r.exit_code == 0 and names == ["adaptive-rho", "adaptive-wander", "crossing", "paper-fixed", "paper-switching", "range-limited", "turtlebot"]
    r = swarm("scenario", "show", "paper-switching")
    assert r.exit_code == 0
    assert tomllib.loads(r.stdout)["topology"]["schedule"] == [[0.0, "fig2"], [0.5, "fig7"]]
    r = swarm("scenario", "check", "paper-switching")
    assert r.exit_code == 0, r.output
    assert r.stdout.startswith("ok: paper-switching: 5 robots (1 informed), 2 graph(s)")
    assert "Remark 2: max|theta0''| = 0 (rho1 = 2)" in r.stdout


def test_check_prints_warnings_and_notices(tmp_path):
    text = load_scenario_text().replace("omega0 = 0.5", "omega0 = 0.0").replace("offset = [2.00, 0.00]", "offset = [3.00, 0.00]")
    f = tmp_path / "s.toml"
    f.write_text(text)
    r = swarm("scenario", "check", str(f))
    assert r.exit_code == 0
    assert "notice: robots.offset: the pattern's offsets sum to (1, 0), not zero; re-centred" in r.stderr
    assert "warning: reference.omega0: not persistently exciting (Assumption 1)" in r.stderr


def test_generate_writes_a_valid_large_scenario(tmp_path):
    f = tmp_path / "big.toml"
    r = swarm("scenario", "generate", "--robots", "2000", "--out", str(f), "--seed", "3")
    assert r.exit_code == 0, r.output
    scn = parse_scenario_text(f.read_text())
    assert len(scn.robots) == 2000 and len(scn.topology.graphs[0].edges) == 4000
    assert 1 <= sum(r.informed > 0 for r in scn.robots) <= 5
    assert abs(scn.offsets.sum(axis=1)).max() < 1e-6
    r2 = swarm("scenario", "generate", "--robots", "2000", "--out", str(tmp_path / "b2.toml"), "--seed", "3")
    assert r2.exit_code == 0 and (tmp_path / "b2.toml").read_text() == f.read_text()
    r = swarm("scenario", "generate", "--robots", "0", "--out", str(f))
    assert r.exit_code == 2


def test_generate_a_dense_crowd_that_needs_the_safety_filter(tmp_path):
    """`--safety`: a crowd whose paths cross, valid as written (every barrier holds at the start); simulated, the
    filter acts and keeps every pair at least the radius (less the discretisation bound) apart."""
    from swarm.metrics import run_metrics
    from swarm.safety import discretisation_bound
    from swarm.simulator import simulate

    f = tmp_path / "dense.toml"
    r = swarm("scenario", "generate", "--robots", "400", "--safety", "--dt", "0.01", "--duration", "3",
              "--out", str(f))
    assert r.exit_code == 0, r.output
    scn = parse_scenario_text(f.read_text())
    assert scn.safety is not None and scn.limits.bounded and len(scn.robots) == 400
    traj, wall = simulate(scn)
    safe = run_metrics(scn, traj, mode="simulate", wall_seconds=wall)["safety"]
    acting = sum(safe["filter_active_steps"].values())
    assert acting > 0.05 * 400 * scn.steps and safe["infeasible_steps"] == 0
    bound = discretisation_bound(scn.safety, scn.limits.v_max, scn.limits.omega_max, scn.dt)
    assert safe["min_distance"] >= scn.safety.radius - bound


def test_generate_sets_the_period_and_the_sampling(tmp_path):
    """The scale scenarios of the benchmarks in one command: 50 robots at 100 Hz, sampled every 50 ms."""
    f = tmp_path / "s.toml"
    r = swarm("scenario", "generate", "--robots", "50", "--dt", "0.01", "--record-interval", "0.05", "--duration",
              "3", "--out", str(f))
    assert r.exit_code == 0, r.output
    scn = parse_scenario_text(f.read_text())
    assert (scn.dt, scn.record_interval, scn.steps, scn.record_every) == (0.01, 0.05, 300, 5)
    scn = parse_scenario_text((swarm("scenario", "generate", "--robots", "5", "--dt", "0.02", "--out", str(f)), f)[1]
                              .read_text())
    assert (scn.dt, scn.record_interval) == (0.02, 0.02)  # sampled every step when a step is longer than 10 ms
    for args, message in [
        (["--dt", "0"], "error: --dt: must be > 0, got 0.0"),
        (["--dt", "0.01", "--record-interval", "0.015"], "error: --record-interval: 0.015 s is not a whole number"),
        (["--dt", "0.01", "--record-interval", "0.001"], "error: --record-interval: 0.001 s is shorter than dt"),
    ]:
        r = swarm("scenario", "generate", "--robots", "5", "--out", str(tmp_path / "bad.toml"), *args)
        assert r.exit_code == 2 and r.stderr.startswith(message), (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "bad.toml").exists()


@pytest.mark.parametrize(
    "args,code,message",
    [
        (["run", "paper-fixed", "--connect", "bogus"], 2, "error: --connect: 'bogus' is not a zenoh endpoint"),
        (["run", "paper-fixed", "--external-agents"], 2, "error: --external-agents: needs --connect"),
        (["run", "paper-fixed", "--namespace", "a/b"], 2, "error: --namespace: 'a/b' is not valid"),
        (["run", "paper-fixed", "--fault", "kill:robot-7@1"], 2,
         "error: --fault: 'kill:robot-7@1': process 'robot-7' is not robot-N (N one of 1, 2, 3, 4, 5)"),
        (["run", "paper-fixed", "--duration", "2", "--fault", "stop:reference@2"], 2,
         "error: --fault: 'stop:reference@2': time '2' is not a number of simulated seconds in [0, 2)"),
        (["run", "paper-fixed", "--fault", "kill"], 2, "error: --fault: 'kill' is not ACTION:PROCESS@T"),
        (["run", "paper-fixed", "--connect", "tcp/127.0.0.1:1", "--external-agents", "--fault", "kill:robot-1@1"], 2,
         "error: --fault: robots started elsewhere (--external-agents) cannot be faulted from here"),
        # typer's own checks, as one line too
        (["run", "paper-fixed", "--on-failure", "retry"], 2,
         "error: Invalid value for '--on-failure': 'retry' is not one of 'restart', 'fail', 'drop'."),
        (["run", "paper-fixed", "--max-restarts", "-1"], 2,
         "error: Invalid value for '--max-restarts': Input should be greater than or equal to 0"),
        (["run", "paper-fixed", "--mode", "fast"], 2, "error: Invalid value for '--mode': 'fast' is not one of"),
        (["scenario", "generate", "--out", "x.toml"], 2, "error: Missing option '--robots'."),
        (["agent", "--robot-id", "0"], 2, "error: swarm agent: argument --robot-id: must be a positive integer"),
        (["agent"], 2, "error: swarm agent: the following arguments are required: --robot-id"),
        (["topology", "--connect", "tcp/127.0.0.1:1"], 2, "error: swarm topology: the following arguments are required"),
        (["topology", "set", "--graph", "fig2", "--edges", "1-2"], 2, "error: --graph/--edges: give exactly one"),
        (["topology", "set", "--edges", "1:2"], 2, "error: --edges: '1:2' is not an edge"),
        (["topology", "set", "--connect", "tcp/127.0.0.1:1", "--graph", "fig2"], 1,
         "error: --connect: cannot join the zenoh router at tcp/127.0.0.1:1: it refused this process or could not "
         "be reached (zenoh reports both the same way"),
        (["topology", "watch", "--connect", "tcp/127.0.0.1:1"], 1,
         "error: --connect: cannot join the zenoh router at tcp/127.0.0.1:1"),
        (["topology", "watch", "--wait", "-1"], 2, "error: Invalid value for '--wait'"),
        (["router", "--zenoh-config", "/nonexistent.json5"], 2, "error: --zenoh-config: '/nonexistent.json5' is not a file"),
        (["agent", "--robot-id", "1", "--zenoh-config", "/nonexistent.json5"], 2,
         "error: --zenoh-config: '/nonexistent.json5' is not a file"),
        (["run", "paper-fixed", "--secure", "/tmp"], 2, "error: --secure: '/tmp' has no router.json5 (make the folder "
                                                        "with: swarm secure init"),
        (["secure", "init", "--scenario", "nope", "--namespace", "x", "--out", "/tmp/x"], 2,
         "error: scenario: 'nope' is neither a file nor a built-in scenario"),
        (["agent", "--robot-id", "1", "--connect", "tcp/127.0.0.1:1,"], 2, "error: swarm agent: argument --connect: "
         "'tcp/127.0.0.1:1,' has an empty endpoint (expected EP or EP1,EP2"),
        (["run", "paper-fixed", "--connect", "tcp/127.0.0.1:1", "--connect", "bogus"], 2,
         "error: --connect: 'bogus' is not a zenoh endpoint (expected e.g. tcp/127.0.0.1:7447)"),
        (["router", "--peer", "nope"], 2, "error: swarm router: argument --peer: 'nope' is not a zenoh endpoint"),
        (["run", "--viewer", "none"], 2, "error: SCENARIO: missing (a built-in name or a TOML file; or --resume "
         "RUN_DIR)"),
    ],
)
@pytest.mark.processes
def test_process_commands_reject_bad_input_in_one_line(args, code, message):
    r = subprocess.run([sys.executable, "-m", "swarm", *args], capture_output=True, text=True, timeout=60,
                       env={**os.environ, **ENV})
    assert r.returncode == code, r.stderr
    assert "Traceback" not in r.stderr
    assert r.stderr.startswith(message), r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("text", [
    "Unable to connect to any of [tcp/127.0.0.1:1]. Timeout! at /root/.cargo/registry/src/index.crates.io-6f17d22bb"
    "a15001f/zenoh-1.10.0/src/net/runtime/orchestrator.rs:391.",
    "Unable to connect to any of [tcp/127.0.0.1:1]. Timeout! at src/net/runtime/orchestrator.rs:391:17.",
    "Unable to connect to any of [tcp/127.0.0.1:1]. Timeout!\n  at zenoh/src/api/session.rs:12",
])
def test_a_zenoh_error_is_one_line_without_its_rust_source_location(text):
    from agents.runtime.process import zenoh_error_line

    assert zenoh_error_line(Exception(text)) == "zenoh: Unable to connect to any of [tcp/127.0.0.1:1]. Timeout!"


def test_help_lists_the_commands_in_the_order_a_user_meets_them():
    """`swarm --help`: run (the quick start's), simulate, report, sweep, viewer, scenario first; the processes the
    launcher starts last."""
    r = swarm("--help")
    commands = r.stdout[r.stdout.index("Commands"):]
    names = [ln.split()[1] for ln in commands.splitlines() if ln.startswith("│ ") and ln[2] != " "]
    assert names[:6] == ["run", "simulate", "report", "sweep", "viewer", "scenario"], names
    assert names[-4:] == ["standby", "agent", "reference", "ros2-sim"] and len(names) == 13, names


def test_serve_bind_must_be_an_address(tmp_path):
    import socket

    with socket.socket() as a, socket.socket() as b:
        a.bind(("0.0.0.0", 0))
        b.bind(("0.0.0.0", 0))
        ports = f"{a.getsockname()[1]}:{b.getsockname()[1]}"
    r = swarm("run", "paper-fixed", "--viewer", f"serve={ports}", "--serve-bind", "here", "--out", str(tmp_path / "r"))
    assert r.exit_code == 2 and r.stderr.strip() == ("error: --serve-bind: 'here' is not an IP address of this host "
                                                     "(e.g. 127.0.0.1, or 0.0.0.0 for every interface)"), r.stderr
