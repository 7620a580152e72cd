"""The modelled network in the distributed run: a lockstep `swarm run` of a scenario with `[network]` equals
`swarm simulate` bit for bit (delay, loss, bursts, the trigger), also with a robot killed and restarted, whose
checkpoint carries its end of the network; and in realtime the trigger really keeps messages off the wire.
Real processes on loopback."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import builtin_doc, realtime_doc, realtime_run
from test_distributed import assert_within_realtime_bounds
from test_faults import assert_restarted, run_json, simulate_to

from swarm.scenarios import parse_scenario_data, scenario_to_toml

NETWORKS = {
    "delay per edge": {"delay_steps": {"default": 2, "edges": [[2, 3, 7]]}},
    "loss": {"loss": 0.3, "seed": 4},
    "bursts": {"loss": 0.02, "seed": 9, "bursts": {"enter": 0.05, "leave": 0.3}},
    "trigger": {"trigger": {"threshold": 0.01, "max_silence_steps": 40}},
}


def scenario_with(folder, net: dict, name="paper-switching", duration=2.0):
    doc = builtin_doc(name, duration)
    doc["network"] = net
    path = folder / "net.toml"
    path.write_text(scenario_to_toml(parse_scenario_data(doc)))
    return path


def assert_equal_runs(sim, run):
    for key in ("t", "x", "y", "theta", "ref"):
        assert np.array_equal(sim[key], run[key]), (key, np.abs(sim[key] - run[key]).max())


@pytest.mark.parametrize("which", list(NETWORKS))
def test_lockstep_reproduces_the_modelled_network_with_a_robot_killed(tmp_path, which):
    """Robot 3 SIGKILLed mid-run (and robot 2, its neighbour on the edge of 7 steps' delay, in the first case): it
    resumes from the consistent checkpoint with what it held of the network there and re-runs the steps after
    it, and the run is simulate's to the last bit, its network figures too."""
    path = scenario_with(tmp_path, NETWORKS[which])
    kills = ["--fault", "kill:robot-3@0.73"] + (["--fault", "kill:robot-2@1.41"] if which == "delay per edge" else [])
    m, _ = run_json(tmp_path / "run", path, 2.0, *kills)
    assert_equal_runs(simulate_to(tmp_path / "sim", path, 2.0), np.load(tmp_path / "run" / "trajectory.npz"))
    assert_restarted(m, "robot 3", ["killed by signal 9"])
    simulated = json.loads((tmp_path / "sim" / "metrics.json").read_text())["network"]
    assert m["network"] == simulated
    if which == "trigger":
        assert sum(r["suppressed"] for r in simulated.values()) > sum(r["sent"] for r in simulated.values())
    if which in ("loss", "bursts"):
        assert sum(r["missed"] for r in simulated.values()) > 200


def test_every_part_of_the_model_at_once_with_two_restarts(tmp_path):
    net = {"delay_steps": {"default": 2, "edges": [[2, 3, 7]]}, "loss": 0.2, "seed": 1, "max_age_steps": 120,
           "bursts": {"enter": 0.02, "leave": 0.5, "loss": 0.8}, "trigger": {"threshold": 0.01, "max_silence_steps": 40}}
    path = scenario_with(tmp_path, net, duration=3.0)
    m, _ = run_json(tmp_path / "run", path, 3.0, "--fault", "kill:robot-3@0.7", "--fault", "kill:robot-3@1.9")
    assert_equal_runs(simulate_to(tmp_path / "sim", path, 3.0), np.load(tmp_path / "run" / "trajectory.npz"))
    assert_restarted(m, "robot 3", ["killed by signal 9"] * 2)
    assert m["network"] == json.loads((tmp_path / "sim" / "metrics.json").read_text())["network"]


@pytest.mark.realtime
def test_realtime_with_the_trigger_puts_fewer_messages_and_converges(tmp_path):
    """The suite's realtime scenario (100 Hz, boundary layer 0.1) with a threshold of 0.1: simulate sends 7 % of
    the messages with final errors within 2x of the ideal network's; the realtime robots put what their trigger
    lets through and no more (each robot took from a neighbour at most what that one put), 4x fewer than without
    it at least, and converge; missed is null (a loss on the wire is not told from a silence). (Through a standby's
    takeover as well, the final errors were past the suite's bound in 2 of 3 runs, 0.13-0.16 m at 30 s; a guess, not
    measured: robots that jump to the wall clock seed from their neighbours' newest messages, which a trigger
    leaves old. Not tested together.)"""
    doc = realtime_doc(30.0)
    doc["network"] = {"trigger": {"threshold": 0.1, "max_silence_steps": 200}}
    path = tmp_path / "trigger.toml"
    path.write_text(scenario_to_toml(parse_scenario_data(doc)))
    m = realtime_run(path, tmp_path / "run")
    assert_within_realtime_bounds(m)
    net = m["network"]
    assert all(r["sent"] + r["suppressed"] <= m["steps"] + 1 for r in net.values()), net
    assert sum(r["sent"] for r in net.values()) < 0.25 * sum(r["sent"] + r["suppressed"] for r in net.values()), net
    reports = {str(r["robot_id"]): r for r in json.loads((tmp_path / "run" / "reports.json").read_text())}
    for rid, r in reports.items():
        for sender, runs in r["received"].items():
            assert sum(b - a + 1 for a, b in runs) <= net[sender]["sent"], (rid, sender)
    assert all(r["missed"] is None for r in net.values())
