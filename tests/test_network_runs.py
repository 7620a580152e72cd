"""The modelled network in the distributed run: a lockstep `swarm run` of a scenario with `[network]` equals
`swarm simulate` bit for bit (delay, loss, bursts, the trigger), also with a robot killed and restarted, whose
checkpoint carries its end of the network. (In realtime the trigger really keeps messages off the wire:
tests/test_standby.py runs it through a takeover.) Real processes on loopback."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import builtin_doc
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


# in realtime the trigger runs through a standby's takeover, in one 30 s run: tests/test_standby.py
# simulate, 30 s: 14 % sent, final centroid 0.020 m (ideal network 0.014); 0.1 sent 7 % but left, with a takeover's
# hold besides, 0.13 m at 30 s in realtime, past the suite's bound
TRIGGER_100HZ = {"trigger": {"threshold": 0.05, "max_silence_steps": 200}}


def assert_the_trigger_kept_messages_off_the_wire(m: dict, run_dir) -> None:
    """A realtime run with TRIGGER_100HZ: the robots put what their trigger let through and no more (each robot
    took from a neighbour at most what that one put), 4x fewer than without it at least; missed is null (a loss on
    the wire is not told from a silence)."""
    net = m["network"]
    assert all(r["sent"] + r["suppressed"] <= m["steps"] + 1 for r in net.values()), net
    assert sum(r["sent"] for r in net.values()) < 0.25 * sum(r["sent"] + r["suppressed"] for r in net.values()), net
    reports = {str(r["robot_id"]): r for r in json.loads((run_dir / "reports.json").read_text())}
    for rid, r in reports.items():
        for sender, runs in r["received"].items():
            assert sum(b - a + 1 for a, b in runs) <= net[sender]["sent"], (rid, sender)
    assert all(r["missed"] is None for r in net.values())
