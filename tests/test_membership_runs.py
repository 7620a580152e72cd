"""The team changes in distributed runs: scheduled leaves and joins, robots lost for good (repaired graphs), late
joins, and the run folder's scenario.toml, which `swarm simulate` replays to the last bit (lockstep)."""

from __future__ import annotations

import json
import secrets

import numpy as np
import pytest
from conftest import builtin_doc, realtime_doc, seven_robot_doc
from procs import Proc
from test_distributed import assert_same_trajectory, assert_within_realtime_bounds
from test_faults import run_json, simulate_to

from swarm.scenarios import parse_scenario_data, scenario_to_toml


def write(tmp_path, name, doc):
    f = tmp_path / f"{name}.toml"
    f.write_text(scenario_to_toml(parse_scenario_data(doc)))
    return str(f)


def replay_equals_run(tmp_path, run_dir, duration):
    """`swarm simulate` of the run folder's scenario.toml (what happened) gives the run's trajectory."""
    sim = simulate_to(tmp_path / "replay", str(run_dir / "scenario.toml"), duration)
    run = np.load(run_dir / "trajectory.npz")
    assert_same_trajectory(sim, run)
    assert (sim["active"] == run["active"]).all()
    return run


def test_scheduled_leaves_and_joins_in_lockstep_equal_simulate(tmp_path):
    """Seven robots, three graphs on a repeating schedule, two informed robots; one informed robot and one other
    leave and come back at other times (each is seeded from its neighbours when it joins)."""
    doc = seven_robot_doc(3.0)
    doc["robots"][0]["active"] = [[0.0, 1.5], [2.5, 3.0]]  # informed (a = 2)
    doc["robots"][6]["active"] = [[0.0, 1.0], [2.0, 3.0]]
    f = write(tmp_path, "seven-leave-join", doc)
    m, err = run_json(tmp_path / "run", f, 3.0)
    assert "notice: robots.active: from t = 1 s the active robots are 10, 11, 12, 13, 14, 15;" in err
    run = np.load(tmp_path / "run" / "trajectory.npz")
    assert_same_trajectory(simulate_to(tmp_path / "sim", f, 3.0), run)
    assert run["active"][:, 6].sum() < len(run["t"]) and m["last_membership_change_s"] == 2.5
    assert [(c["step"], c["robot"], c["change"]) for c in m["membership"]] == [
        (1000, 16, "left"), (1500, 10, "left"), (2000, 16, "joined"), (2500, 10, "joined")]
    assert m["max_robot_rss_mb"] < 50.0


def test_a_lost_cut_vertex_is_repaired_and_the_replay_equals_the_run(tmp_path):
    """Robot 3, the middle of the chain 1-2-3-4-5, killed with --on-failure drop: it runs once more until the first
    step not yet handed out, then leaves the team; the chain is repaired with 2-4 from there."""
    m, err = run_json(tmp_path / "run", "paper-fixed", 4.0, "--on-failure", "drop", "--fault", "kill:robot-3@1.0")
    lost = m["membership"]
    assert [(c["robot"], c["change"], c["edges_added"]) for c in lost] == [(3, "lost", []), (3, "repaired", [[2, 4]])]
    step = lost[0]["step"]
    assert 1000 < step <= 3000 and lost[1]["step"] == step
    assert f"; out of the team from step {step}; repaired with 2-4" in err
    run = replay_equals_run(tmp_path, tmp_path / "run", 4.0)
    frozen = run["t"] >= step * 0.001
    assert np.all(run["x"][frozen, 2] == run["x"][frozen, 2][0]) and not run["active"][frozen, 2].any()


def test_losing_the_only_informed_robot_is_a_clear_error(tmp_path):
    p = Proc("run", "--viewer", "none", "paper-fixed", "--duration", "3", "--out", tmp_path, "--on-failure", "drop",
             "--fault", "kill:robot-1@1.0")
    code, _, err = p.finish(timeout_s=60)
    assert code == 1, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("error: robot 1 (pid ") and "was killed by signal 9; it cannot be taken out of the team: " \
        "no informed robot would remain in the team at step " in last, err
    assert "Traceback" not in err


def test_without_repair_a_loss_that_cuts_the_graph_ends_the_run(tmp_path):
    p = Proc("run", "--viewer", "none", "paper-fixed", "--duration", "3", "--out", tmp_path, "--on-failure", "drop",
             "--repair", "none", "--fault", "kill:robot-3@1.0")
    code, _, err = p.finish(timeout_s=60)
    assert code == 1, err
    assert "it cannot be taken out of the team: graph 'fig2' without robot 3 (--repair none): graph " \
           "'fig2' is disconnected (2 components): robots 4, 5 are cut off" in err.strip().splitlines()[-1], err


def test_restarts_run_out_then_the_robot_is_dropped(tmp_path):
    m, _ = run_json(tmp_path / "run", "paper-fixed", 3.0, "--max-restarts", "0", "--when-exhausted", "drop",
                    "--fault", "kill:robot-5@0.5")
    assert [(c["robot"], c["change"]) for c in m["membership"]] == [(5, "lost")]
    replay_equals_run(tmp_path, tmp_path / "run", 3.0)


def test_a_late_join_converges_and_the_replay_equals_the_run(tmp_path, router):
    """Robot 5 lost at 8 s; `swarm agent --robot-id 5` started against the running swarm joins it again from the
    first step not yet handed out, seeded from robot 4. Lockstep at dt = 10 ms, so that 40 s take a few seconds."""
    f = write(tmp_path, "p100", realtime_doc())
    ns = f"t{secrets.token_hex(4)}"
    p = Proc("run", "--viewer", "none", f, "--connect", router, "--namespace", ns, "--out", tmp_path / "run", "--json",
             "--on-failure", "drop", "--fault", "kill:robot-5@8")
    agent = None
    try:
        p.wait_for_line("processes joined")
        p.wait_for_line("lost: robot 5", timeout_s=60)
        agent = Proc("agent", "--robot-id", "5", "--connect", router, "--namespace", ns)
        code, stdout, err = p.finish(timeout_s=120)
        assert code == 0, err
        agent_code, _, agent_err = agent.finish(timeout_s=30)
        assert agent_code == 0, agent_err
    finally:
        p.kill_group()
        if agent is not None:
            agent.kill_group()
    m = json.loads(stdout.strip().splitlines()[-1])
    changes = [(c["robot"], c["change"]) for c in m["membership"]]
    assert changes == [(5, "lost"), (5, "joined")], m["membership"]
    assert m["membership"][1]["step"] > m["membership"][0]["step"]
    run = replay_equals_run(tmp_path, tmp_path / "run", 40.0)
    assert run["active"][-1].all()
    assert_within_realtime_bounds(m)  # the team, robot 5 in it again, has converged


@pytest.mark.realtime
def test_realtime_drop_the_survivors_converge(realtime_runs):
    """Robot 3 (the middle of the chain) dropped at t = 20 s of the realtime run: out of the team a moment later,
    the chain repaired with 2-4, the pattern re-centred over the four survivors, which end within the bounds."""
    m, _ = realtime_runs("robot 3 dropped at 20 s")
    assert [(c["robot"], c["change"], c["edges_added"]) for c in m["membership"]] == [
        (3, "lost", []), (3, "repaired", [[2, 4]])]
    assert 2000 <= m["membership"][0]["step"] <= 2100
    assert_within_realtime_bounds(m)  # over the survivors


def test_a_robot_scheduled_later_need_not_be_there_and_counts_as_lost_if_it_never_comes(tmp_path, router):
    """With --external-agents, robot 5 (scheduled into the team from 1 s) is not started: the run starts without
    it, the launcher stands in for its samples, and as its time comes it is lost (from step 1000). The replay of
    the run folder's scenario (robot 5 never in the team) equals the run."""
    doc = builtin_doc("paper-fixed", 3.0)
    doc["robots"][4]["active"] = [[1.0, 3.0]]
    f = write(tmp_path, "later", doc)
    ns = f"t{secrets.token_hex(4)}"
    p = Proc("run", "--viewer", "none", f, "--connect", router, "--namespace", ns, "--external-agents", "--out",
             tmp_path / "run", "--json")
    agents = [Proc("agent", "--robot-id", str(r), "--connect", router, "--namespace", ns) for r in (1, 2, 3, 4)]
    try:
        code, stdout, err = p.finish(timeout_s=120)
    finally:
        for a in (p, *agents):
            a.kill_group()
    assert code == 0, err
    assert "lost: robot 5 never came; out of the team from step 1000" in err
    m = json.loads(stdout.strip().splitlines()[-1])
    assert [(c["step"], c["robot"], c["change"]) for c in m["membership"]] == []  # never in the team: no change
    run = replay_equals_run(tmp_path, tmp_path / "run", 3.0)
    assert not run["active"][:, 4].any()
