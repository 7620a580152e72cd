"""The distributed swarm: one OS process per robot over zenoh, against the in-process simulator.

Every test runs real processes on loopback (free ports, multicast scouting off), bounds every wait, and tears the
process group down; a failing assertion shows the children's output.
"""

from __future__ import annotations

import json
import os
import secrets
import signal
import time

import numpy as np
import pytest
from conftest import REALTIME_BOUNDS, seven_robot_doc
from procs import Proc, journal_step, kernel_has_pidfds, pids_with, wait_until

from agents.defaults import (
    HANG_GRACE_S,
    KILL_WAIT_S,
    MOVE_GRACE_S,
    ROUTER_LINGER_S,
    SUPERVISE_POLL_S,
    TERMINATE_GRACE_S,
)
from swarm.cli.common import summary_table
from swarm.scenarios import parse_scenario_data, scenario_to_toml
from swarm.wire.transport import LEASE_MS

LOADED_MARGIN_S = 5.0  # what a busy 2-core machine may add to a bounded wait (process exits, imports)



def run_both(scenario: str, out, duration: float, *extra: str):
    """`swarm simulate` and `swarm run` of the same scenario; returns (simulated, distributed, metrics)."""
    sim = Proc("simulate", scenario, "--duration", duration, "--out", out / "sim", "--json")
    code, _, err = sim.finish()
    assert code == 0, err
    run = Proc("run", "--viewer", "none", scenario, "--duration", duration, "--out", out / "run", "--json", *extra)
    code, stdout, err = run.finish()
    assert code == 0, err
    metrics = json.loads(stdout.strip().splitlines()[-1])
    return np.load(out / "sim" / "trajectory.npz"), np.load(out / "run" / "trajectory.npz"), metrics


def assert_same_trajectory(a, b):
    for key in ("t", "x", "y", "theta", "ref"):
        assert a[key].shape == b[key].shape, key
        assert np.abs(a[key] - b[key]).max() <= 1e-9, (key, np.abs(a[key] - b[key]).max())


@pytest.fixture(scope="module")
def switching_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("switching")
    sim, run, metrics = run_both("paper-switching", out, 3.0)
    reports = json.loads((out / "run" / "reports.json").read_text())
    return sim, run, metrics, reports


def test_lockstep_paper_switching_equals_simulate(switching_run):
    sim, run, metrics, _ = switching_run
    assert_same_trajectory(sim, run)
    assert metrics["mode"] == "lockstep" and metrics["steps"] == 3000
    # one process per robot, none of them this one, none still alive
    pids = [int(p) for p in metrics["robot_pids"].values()]
    assert len(set(pids)) == 5 and os.getpid() not in pids
    assert metrics["max_robot_rss_mb"] < 50.0
    assert metrics["dropped_messages"] == 0


def test_lockstep_robots_hold_no_consumed_messages(switching_run):
    """Every step's messages are let go once used (a leak here grew robots by 0.7 kB per step)."""
    *_, reports = switching_run
    assert all(r["held"] <= 1 for r in reports), [r["held"] for r in reports]


def test_topology_switch_changes_the_subscriptions(switching_run):
    """Robot 1's neighbours: robot 2 in Fig. 2 ([0, 0.5) s of every second), robot 3 in Fig. 7. It subscribes to a
    coming neighbour 200 steps ahead and unsubscribes when the neighbour leaves, so it hears robot 2 in
    [0, 500) and again from step 800 (for [1000, 1500)), and never in between."""
    *_, reports = switching_run
    heard = {int(k): v for k, v in next(r for r in reports if r["robot_id"] == 1)["received"].items()}
    assert set(heard) == {2, 3}

    def heard_in(runs, lo, hi):
        return any(a <= hi and b >= lo for a, b in runs)

    assert heard_in(heard[2], 0, 499) and heard_in(heard[2], 1000, 1499) and heard_in(heard[2], 2000, 2499)
    assert not heard_in(heard[2], 510, 790) and not heard_in(heard[2], 1510, 1790)
    assert heard_in(heard[3], 500, 999) and not heard_in(heard[3], 0, 290) and not heard_in(heard[3], 1010, 1290)


def test_lockstep_seven_robots_three_graphs_equals_simulate(tmp_path):
    f = tmp_path / "seven.toml"
    f.write_text(scenario_to_toml(parse_scenario_data(seven_robot_doc(3.0))))
    sim, run, metrics = run_both(str(f), tmp_path, 3.0)
    assert_same_trajectory(sim, run)
    assert metrics["robots"] == 7 and len(set(metrics["robot_pids"].values())) == 7


def assert_within_realtime_bounds(m):
    for key, bound in REALTIME_BOUNDS.items():
        assert m["final"][key] < bound, (key, m["final"])


@pytest.mark.realtime
def test_realtime_converges_at_the_wall_clock_pace(realtime_runs):
    """Each robot steps at 1/dt: the run takes the scenario's duration (never less: it does not race ahead), and
    the formation converges within the suite's bounds. The pace margin is safe on any machine of our kind: at
    dt = 10 ms the swarm needs under half of one core here (see conftest), so a machine twice as slow or one whose
    cores are busy still keeps it; 10 % of the run covers the VM's stalls and the start-up lead."""
    m, run_dir = realtime_runs("plain")
    duration = m["duration"]
    assert duration <= m["wall_seconds"] <= 1.1 * duration
    assert_within_realtime_bounds(m)
    assert 0 <= m["late_steps"] <= 5 * m["steps"]
    ages = m["neighbour_age_ms"]
    assert set(ages) == {"median", "p90", "p99", "max"}
    assert 0.0 <= ages["median"] <= ages["p90"] <= ages["p99"] <= ages["max"]
    assert 0.0 <= m["stale_fraction"] <= 1.0
    assert m["max_robot_rss_mb"] < 50.0
    reports = json.loads((run_dir / "reports.json").read_text())
    assert all(r["wall_seconds"] >= 0.99 * duration for r in reports)  # every robot kept the pace, none ran ahead
    # the pace (the slowest robot's simulated time over its wall time from its first tick) is never above real time:
    # a robot does not start a step before its tick (its last step starts at its tick, hence steps / (steps - 1);
    # 1e-4 for a sleep timed on the monotonic clock ending a few microseconds before a tick of the wall clock)
    assert 0.0 < m["pace"] <= m["steps"] / (m["steps"] - 1) + 1e-4
    assert f"pace {m['pace']:.3f} of real time (slowest robot)" in summary_table(m)


@pytest.mark.realtime
def test_realtime_holds_late_neighbours_data(realtime_runs):
    """With a receive window of 0 a robot never waits: it uses each neighbour's newest message, which is mostly
    the previous step's (zero-order hold, zhat1 shifted). Most data is held, and the formation converges anyway."""
    m, _ = realtime_runs("receive window 0")
    assert m["stale_fraction"] > 0.5
    assert m["neighbour_age_ms"]["p90"] >= 10.0  # a step of 10 ms old, at least
    assert_within_realtime_bounds(m)


# a paper scenario's run: topology, reference, 5 robots, and the fork server that started them (agents.runtime.forkserver)
RUN_PROCESSES = (["agent (forked)"] * 5 + ["agents.runtime.forkserver", "reference (forked)", "topology (forked)"]
                 if kernel_has_pidfds() else ["agent"] * 5 + ["reference", "topology"])
# ... and, without --connect, the run's own router (started with --for-run NAMESPACE)
WITH_ROUTER = sorted(RUN_PROCESSES + ["router (forked)" if kernel_has_pidfds() else "router"])


def _run_processes(p: Proc, ns: str) -> list[str]:
    """What the processes of the run in namespace `ns` other than its launcher `p` are, from their command lines;
    a process the fork server started is marked by the NUL padding of the room its command line was written into."""
    roles = []
    for q in pids_with(ns):
        if q != p.p.pid:
            with open(f"/proc/{q}/cmdline", "rb") as f:
                raw = f.read()
            words = raw.replace(b"\0", b" ").decode().split(" -m ", 1)[1].split()[:2]
            role = words[1] if words[0] == "swarm" else words[0]
            roles.append(role + (" (forked)" if raw.endswith(b"\0\0") else ""))
    return sorted(roles)


def _started(*args: str) -> tuple[Proc, str]:
    ns = f"t{secrets.token_hex(4)}"
    p = Proc("run", "--viewer", "none", *args, "--namespace", ns)
    p.wait_for_line("processes joined")
    return p, ns


@pytest.mark.parametrize("to_group", [True, False], ids=["ctrl-c to the process group", "sigterm to the launcher"])
def test_interrupting_the_launcher_stops_every_process(tmp_path, to_group):
    p, ns = _started("paper-fixed", "--out", tmp_path)
    try:
        assert _run_processes(p, ns) == WITH_ROUTER
        if to_group:
            os.killpg(p.p.pid, signal.SIGINT)  # what a terminal does on Ctrl-C
        else:
            os.kill(p.p.pid, signal.SIGTERM)  # the launcher alone: it must stop its children itself
        # the launcher gives its children TERMINATE_GRACE_S, then kills them (KILL_WAIT_S at most for each)
        code, _, err = p.finish(timeout_s=TERMINATE_GRACE_S + KILL_WAIT_S + LOADED_MARGIN_S)
        assert code == 130, err
        assert "error: interrupted; every process of the run was stopped" in err
        wait_until(lambda: not pids_with(ns), TERMINATE_GRACE_S + LOADED_MARGIN_S, "every child to exit")
    finally:
        p.kill_group()


@pytest.mark.parametrize("external", [False, True], ids=["own router", "external router"])
def test_a_killed_launcher_not_resumed_leaves_nothing_behind(tmp_path, request, external):
    """SIGKILLed, the launcher can stop no one: its children (and the run's own router) hold for --launcher-grace
    for a `swarm run --resume` that does not come, then stop by themselves, each with one line saying why."""
    grace = 2.0
    extra = ["--connect", request.getfixturevalue("router")] if external else []
    p, ns = _started("paper-fixed", "--out", tmp_path, "--launcher-grace", str(grace), *extra)
    try:
        assert _run_processes(p, ns) == (RUN_PROCESSES if external else WITH_ROUTER)
        # killed while it leads the run, not between the joins and its start signal (a loaded machine showed that
        # window: the robots then end saying the launcher went away before the start, which is another test's)
        wait_until(lambda: journal_step(tmp_path) > 100, 90, "the run to start")
        os.kill(p.p.pid, signal.SIGKILL)
        p.finish(timeout_s=10)
        try:
            wait_until(lambda: not pids_with(ns), MOVE_GRACE_S + grace + ROUTER_LINGER_S + TERMINATE_GRACE_S
                       + LOADED_MARGIN_S, "every child to stop by itself")
        except AssertionError:
            raise AssertionError(f"still there: {[_cmdline(q)[:80] for q in pids_with(ns)]}") from None
        log = (tmp_path / "logs" / "robot-3.log").read_text()
        assert f"no launcher led the run for {grace:g} s (--launcher-grace); resume it with: swarm run --resume" \
            in log, log
    finally:
        p.kill_group()


def test_with_on_failure_fail_a_killed_agent_fails_the_run_fast_with_its_name(tmp_path):
    p, ns = _started("paper-fixed", "--out", tmp_path, "--on-failure", "fail")
    try:
        (victim,) = [pid for pid in pids_with(ns) if "--robot-id 3 " in _cmdline(pid)]
        t0 = time.monotonic()
        os.kill(victim, signal.SIGKILL)
        code, _, err = p.finish(timeout_s=30)
        # seen at the launcher's next poll, then every child gets TERMINATE_GRACE_S before SIGKILL; LOADED_MARGIN_S
        # for the interpreters' exits on a busy machine
        assert time.monotonic() - t0 < SUPERVISE_POLL_S + TERMINATE_GRACE_S + LOADED_MARGIN_S
        assert code == 1
        assert f"error: robot 3 (pid {victim}) was killed by signal 9" in err
        wait_until(lambda: not pids_with(ns), TERMINATE_GRACE_S + LOADED_MARGIN_S, "every child to exit")
    finally:
        p.kill_group()


def test_with_on_failure_fail_a_hung_agent_ends_the_run_naming_it(tmp_path):
    """SIGSTOP: the process is alive but silent. Its liveliness lease (1 s) runs out and the launcher calls it
    hung, or its neighbours give up after --step-timeout first; either way the run fails naming robot 3, and
    nothing hangs."""
    p, ns = _started("paper-fixed", "--out", tmp_path, "--step-timeout", "2", "--on-failure", "fail")
    try:
        (victim,) = [pid for pid in pids_with(ns) if "--robot-id 3 " in _cmdline(pid)]
        os.kill(victim, signal.SIGSTOP)
        t0 = time.monotonic()
        code, _, err = p.finish(timeout_s=60)
        # noticed by its lease (+ the hang grace) or by the neighbours' step timeout (2 s), whichever is first, then
        # stopped as above
        assert time.monotonic() - t0 < max(LEASE_MS / 1000 + HANG_GRACE_S, 2.0) + TERMINATE_GRACE_S + LOADED_MARGIN_S
        assert code == 1
        assert "robot 3" in err.splitlines()[-1], err
        wait_until(lambda: not pids_with(ns), TERMINATE_GRACE_S + LOADED_MARGIN_S, "every child to exit")
    finally:
        p.kill_group()
        try:
            os.kill(victim, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _cmdline(pid: int) -> str:
    with open(f"/proc/{pid}/cmdline", "rb") as f:
        return f.read().replace(b"\0", b" ").decode() + " "


def test_live_topology_change_and_refusal(tmp_path, router):
    """A live change takes effect from the first step not yet handed out. It is asked for as soon as the run says
    its processes have joined, from this test's own process (no interpreter to start: `swarm topology set` takes
    1-3 s to start, and a loaded machine once let the 10 s run plan to its end first), so it lands well inside the
    run; the refusal goes through the command line."""
    from agents.topology_manager import set_topology

    ns = f"t{secrets.token_hex(4)}"
    p = Proc("run", "--viewer", "none", "paper-fixed", "--duration", "10", "--connect", router, "--namespace", ns,
             "--out", tmp_path, "--json")
    try:
        p.wait_for_line("processes joined")
        ack = set_topology(endpoint=router, namespace=ns, graph=None, edges=[(1, 3), (3, 5), (5, 2), (2, 4)])
        from_step = ack.from_step
        bad = Proc("topology", "set", "--connect", router, "--namespace", ns, "--edges", "1-2,3-4,4-5")
        code, _, err = bad.finish(timeout_s=20)
        assert code == 2
        assert err.startswith("error: refused: graph live-2: graph 'live-2' is disconnected (2 components): robots "
                              "1, 2 are cut off"), err
        watch = Proc("topology", "watch", "--connect", router, "--namespace", ns)  # a schedule: nothing to watch
        code, _, err = watch.finish(timeout_s=20)
        assert code == 2 and err.startswith("error: paper-fixed: its graph is the scenario's [topology] schedule, "
                                            "not the robots' own"), err
        code, _, err = p.finish(timeout_s=60)
    finally:
        p.kill_group()
    assert code == 0, err
    assert 0 < from_step < 10000, f"the change took effect from step {from_step} of 10000"
    reports = {r["robot_id"]: r for r in json.loads((tmp_path / "reports.json").read_text())}
    heard = {int(k): v for k, v in reports[1]["received"].items()}
    # robot 1 had only robot 2 (chain 1-2-3-4-5); from the change on only robot 3 (1-3-5-2-4)
    assert heard[3][0][0] >= from_step - 210 and heard[3][-1][1] >= 9999  # subscribed 200 steps ahead
    assert heard[2][-1][1] <= from_step + 1
