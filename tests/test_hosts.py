"""Many hosts, for real: four hosts made of network namespaces (the router, the launcher, two robot hosts with the
robots of paper-fixed split 1-3 and 4-5), each running exactly the command lines of deploy/README.md (read from
it, words in capitals replaced). Lockstep across hosts equals `swarm simulate`, through a 3 s cut of a robot
host's link and through 10 % packet loss; mutual TLS keeps forgers out. (A realtime cut, and the several-sites
recipe: tests/test_sites.py.) Skipped, with one line saying why, where namespaces cannot be made.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import builtin_doc, realtime_doc
from hosts import Hosts, ensure_nft, skip_reason, swarm_line, watch_step
from test_distributed import LOADED_MARGIN_S, assert_same_trajectory, assert_within_realtime_bounds
from test_faults import simulate_to

import swarm
from agents.defaults import MOVE_GRACE_S
from swarm.scenarios import parse_scenario_data, scenario_to_toml

pytestmark = pytest.mark.skipif(skip_reason() is not None, reason=skip_reason() or "")

DEPLOY = Path(__file__).resolve().parent.parent / "deploy" / "README.md"
ROBOT_HOSTS = {"robots-a": (1, 2, 3), "robots-b": (4, 5)}
NAMESPACE = "demo"  # as the recipe has it


def recipe(title: str) -> list[str]:
    """The `swarm ...` command lines of one recipe of deploy/README.md, in order."""
    text = DEPLOY.read_text()
    section = text.split(f"## {title}", 1)[1].split("\n## ", 1)[0]
    return [line.strip() for line in section.splitlines() if line.strip().startswith("swarm ")]


def filled(command: str, *, router: str, scenario: str, out: str, secure: str = "", robot: int | None = None):
    """One recipe line with its placeholders replaced: the router's address, the scenario file, the run folder,
    the certificates' folder and the robot id."""
    words = swarm_line(command.replace("ROUTER_HOST", router))
    out_words = []
    for k, w in enumerate(words):
        option = words[k - 1] if k else ""
        if w == "my-scenario.toml":
            w = scenario
        elif w == "runs/demo":
            w = out
        elif w == "secure" and option in ("--out", "--secure"):
            w = secure
        elif w.startswith("secure/"):
            w = f"{secure}/{w[len('secure/'):]}"
        if robot is not None:
            w = re.sub(r"^3$", str(robot), w) if option == "--robot-id" else w.replace("robot-3.", f"robot-{robot}.")
        out_words.append(w)
    return out_words


@pytest.fixture
def hosts():
    h = Hosts(["router", "launcher", *ROBOT_HOSTS])
    try:
        yield h
    finally:
        h.close()


def deploy(hosts: Hosts, tmp_path, scenario_doc, *, title: str = "Plain recipe", extra_run=()):
    """Run the recipe on the hosts: returns (launcher process, run folder, router endpoint, secure folder)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    scenario = tmp_path / "my-scenario.toml"
    scenario.write_text(scenario_to_toml(parse_scenario_data(scenario_doc)))
    out, secure = tmp_path / "run", tmp_path / "secure"
    router = hosts.addr["router"]
    kw = dict(router=router, scenario=str(scenario), out=str(out), secure=str(secure))
    lines = {swarm_line(c)[0]: c for c in recipe(title)}
    if "secure" in lines:
        code, _, err = hosts.run("launcher", *filled(lines["secure"], **kw)).finish(timeout_s=120)
        assert code == 0, err
    r = hosts.run("router", *filled(lines["router"], **kw))
    r.wait_for_line("zenoh router listening on")
    launcher = hosts.run("launcher", *filled(lines["run"], **kw), *extra_run)
    for host, ids in ROBOT_HOSTS.items():
        for rid in ids:
            hosts.run(host, *filled(lines["agent"], **kw, robot=rid))
    try:
        launcher.wait_for_line("processes joined", timeout_s=120)
    except AssertionError as exc:
        pytest.fail(f"{exc}\n{what_the_others_said(hosts, launcher)}")
    endpoint = filled(lines["agent"], **kw, robot=1)[filled(lines["agent"], **kw, robot=1).index("--connect") + 1]
    return launcher, out, endpoint, secure


def what_the_others_said(hosts, launcher) -> str:
    """The end of every other process's stderr, each under its command line: what each host said."""
    return "".join(f"--- {' '.join(p.p.args[-8:])}\n{''.join(p.err[-15:])}" for p in hosts.procs if p is not launcher)


def finish(launcher, hosts, timeout_s=180):
    """The launcher's exit; on failure its stderr and every other process's together."""
    code, _, err = launcher.finish(timeout_s=timeout_s)
    if code != 0:
        pytest.fail(f"the launcher exited with {code}:\n{err}\n{what_the_others_said(hosts, launcher)}")
    return err


def fixed(duration):
    return builtin_doc("paper-fixed", duration)


def test_the_recipes_read_as_the_tests_use_them():
    secure = [swarm_line(c)[0] for c in recipe("Secure recipe")]
    assert secure == ["secure", "router", "run", "agent", "standby"], secure
    plain = [swarm_line(c)[0] for c in recipe("Plain recipe")]
    assert plain == ["router", "run", "agent", "standby"], plain


def cut_for(hosts, host: str, seconds: float) -> None:
    hosts.cut(host)
    time.sleep(seconds)  # ok-sleep: how long the link is down is the fault itself
    hosts.restore(host)


def test_a_3_s_link_cut_in_lockstep_loses_nothing(hosts, tmp_path):
    """robots-b (robots 4 and 5) loses its link for 3 s mid-run: both sides notice a lease later, the clients
    reconnect once it is back, what was lost is fetched again; the run equals swarm simulate."""
    launcher, out, endpoint, _ = deploy(hosts, tmp_path, fixed(4.0))
    w = watch_step(hosts, "launcher", endpoint, NAMESPACE, 1000)
    assert w.stdout.readline().startswith("reached"), "the swarm never reached step 1000"
    cut_for(hosts, "robots-b", 3.0)
    err = finish(launcher, hosts)
    assert_same_trajectory(simulate_to(tmp_path / "sim", "paper-fixed", 4.0), np.load(out / "trajectory.npz"))
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["restarts"] == [] and metrics["resent_messages"] > 0, err
    assert any(p["unheard"] == [4, 5] for p in metrics["partitions"]), metrics["partitions"]


def test_a_link_that_stays_down_ends_the_run_naming_the_robots_and_their_host(hosts, tmp_path):
    launcher, _, endpoint, _ = deploy(hosts, tmp_path, fixed(60.0))
    w = watch_step(hosts, "launcher", endpoint, NAMESPACE, 500)
    assert w.stdout.readline().startswith("reached"), "the swarm never reached step 500"
    hosts.cut("robots-b")
    code, _, err = launcher.finish(timeout_s=120)
    assert code == 1, err
    assert err.strip().splitlines()[-1] == (
        f"error: robots 4, 5 could not be reached for 10 s (--step-timeout), from the router at {endpoint}: joined "
        f"from {hosts.addr['robots-b']} (robots 4, 5)"), err


@pytest.fixture
def hosts_and_standby():
    h = Hosts(["router", "launcher", "standby", *ROBOT_HOSTS])
    try:
        yield h
    finally:
        h.close()


def _standby_takes_over(hosts, tmp_path, doc, *, step: int, extra_run=()) -> tuple[dict, Path]:
    """The plain recipe, a `swarm standby` on a host of its own; at `step` the launcher's host (the launcher, its
    topology manager and reference) is cut off for good: the standby takes over. Its metrics and folder."""
    launcher, _, endpoint, _ = deploy(hosts, tmp_path, doc, extra_run=extra_run)
    standby_dir = tmp_path / "standby"
    line = next(c for c in recipe("Plain recipe") if swarm_line(c)[0] == "standby")  # the recipe's, as it is
    words = [str(standby_dir) if w == "runs/demo-standby" else w for w in filled(line, router=hosts.addr["router"],
                                                                                  scenario="", out="")]
    standby = hosts.run("standby", *words, "--json")
    standby.wait_for_line("standing by", timeout_s=60)
    w = watch_step(hosts, "standby", endpoint, NAMESPACE, step)
    assert w.stdout.readline().startswith("reached"), f"the swarm never reached step {step}"
    hosts.cut("launcher")  # for good: its processes live on, cut off
    code, stdout, err = standby.finish(timeout_s=240)
    if code != 0:
        pytest.fail(f"the standby exited with {code}:\n{err}\n{what_the_others_said(hosts, standby)}")
    assert "taking the run over" in err and "started again" in err, err
    m = json.loads(stdout.strip().splitlines()[-1])
    (outage,) = m["launcher_outages"]
    assert outage["taken_over_by"].startswith("standby ") and outage["held_processes"], outage
    print(f"takeover after the launcher's host was cut off: {outage['takeover_s']:.2f} s after the standby saw its "
          f"token go")
    return m, standby_dir


def test_the_launchers_host_cut_off_for_good_a_standby_on_a_third_host_takes_over(hosts_and_standby, tmp_path):
    """Lockstep: the launcher's host loses its link for good at step 2000; the standby on a host of its own, which
    mirrored the journal over zenoh (no shared folder), starts the topology manager and the reference again on its
    host and leads the robots, which held, to the end: the run, in the standby's folder, equals simulate."""
    m, standby_dir = _standby_takes_over(hosts_and_standby, tmp_path, fixed(5.0), step=2000)
    assert_same_trajectory(simulate_to(tmp_path / "sim", str(tmp_path / "my-scenario.toml"), 5.0),
                           np.load(standby_dir / "trajectory.npz"))
    assert {r["process"] for r in m["restarts"]} <= {"topology", "reference"}, m["restarts"]


@pytest.mark.realtime
def test_realtime_the_launchers_host_cut_off_for_good_a_standby_takes_over_and_it_converges(hosts_and_standby,
                                                                                              tmp_path):
    """Realtime, 100 Hz: the launcher's host (with the topology manager and the reference) cut off for good at 8 s
    of 40; the standby takes over and the formation converges within the suite's bounds, the outage in
    metrics.json. This needs the router to let go of the cut-off host's sessions at once and side by side
    (swarm.wire.transport: ROUTER_RUNTIME, BLOCK_WAIT_BEFORE_CLOSE_MS): before, the launcher's token stayed 21.7 s
    after the cut and the robots' sessions went down with it (1 of 5 runs converged). The robots that held while
    no launcher led fall behind the reference (it runs at about 6 m/s here): a 1.2 s hold left the centroid 2.7 m
    off, taken back with the law's time constant (about 6 s), so 30 s runs ended 0.02-0.05 m off in 8 of 10 tries
    and 0.20-0.24 m in 2; 40 s give it the time."""
    m, _ = _standby_takes_over(hosts_and_standby, tmp_path, realtime_doc(40.0), step=800,
                               extra_run=("--mode", "realtime"))
    print(f"final errors after a realtime takeover: {m['final']}; recoveries: {m.get('recoveries')}")
    assert_within_realtime_bounds(m)
    (outage,) = m["launcher_outages"]
    assert outage["takeover_s"] < MOVE_GRACE_S + 3.0 + LOADED_MARGIN_S, outage


# what 10 % packet loss on TCP gave the realtime robots here: 29 % of their data stale, in bursts (p90 age 130 ms)
TCP_LOSS_10 = {"loss": 0.0, "bursts": {"enter": 0.031, "leave": 0.077}}  # bad share 0.29, mean burst 13 steps


@pytest.mark.realtime
def test_10_percent_loss_on_every_robot_host(hosts, tmp_path):
    """10 % of the packets in and out of each robot host dropped at random: TCP delivers everything, later (each
    loss waits for a retransmission, so lockstep runs at a few tens of steps per second; 300 steps here). Lockstep
    still equals simulate; the realtime run converges within the suite's bounds, and its final errors are no worse
    than the modelled network that TCP makes of the loss: not independent losses (each packet is retransmitted),
    but bursts of stale data while a retransmission is awaited (29-33 % of the data used was stale here, up to
    1 s), `[network]`'s Gilbert-Elliott model with that share and a mean burst of 13 steps, in simulate over eight
    seeds. Two runs fell between that model's spread and independent loss at 0.1 (docs/network.md)."""
    if ensure_nft() is None:
        pytest.skip("nftables (nft) is not installed and cannot be installed here: no loss to put on a link")
    for host in ROBOT_HOSTS:
        hosts.loss(host, 10)
    lockstep = tmp_path / "lockstep"
    launcher, out, _, _ = deploy(hosts, lockstep, realtime_doc(3.0))
    finish(launcher, hosts)
    assert_same_trajectory(simulate_to(tmp_path / "sim", str(lockstep / "my-scenario.toml"), 3.0),
                           np.load(out / "trajectory.npz"))
    assert all(hosts.dropped(h) > 0 for h in ROBOT_HOSTS)  # the loss was real
    hosts.stop_processes()
    launcher, out, _, _ = deploy(hosts, tmp_path / "realtime", realtime_doc(30.0), extra_run=("--mode", "realtime"))
    finish(launcher, hosts)
    metrics = json.loads((out / "metrics.json").read_text())
    assert_within_realtime_bounds(metrics)
    base = swarm.scenario(str(tmp_path / "realtime" / "my-scenario.toml"))
    seeds = {"network.seed": list(range(8))}
    independent = swarm.sweep(base.replace("network", {"loss": 0.1}), vary=seeds, workers=1)
    bursts = swarm.sweep(base.replace("network", TCP_LOSS_10), vary=seeds, workers=1)
    for key in ("centroid_error", "formation_error", "heading_error"):
        spread = [row[f"final_{key}"] for row in bursts]
        assert metrics["final"][key] <= 2 * max(spread) + 0.01, (key, metrics["final"][key], spread)
        print(f"final {key} with 10 % packet loss: realtime {metrics['final'][key]:.4f}; simulate over 8 seeds, "
              f"bursts {min(spread):.4f}-{max(spread):.4f}, independent loss 0.1 "
              f"{min(r[f'final_{key}'] for r in independent):.4f}-{max(r[f'final_{key}'] for r in independent):.4f}")
    print("neighbour age with 10 % loss [ms]:", metrics["neighbour_age_ms"], "stale", metrics["stale_fraction"])


def test_the_secure_recipe_across_hosts_keeps_forgers_out(hosts, tmp_path):
    """The secure recipe: a process on a robot host that holds robot 3's identity floods forged robot-2 states and
    reference batches; a process there without a certificate is refused. Lockstep still equals simulate."""
    launcher, out, endpoint, secure = deploy(hosts, tmp_path, fixed(3.0), title="Secure recipe")
    refused = hosts.run("robots-b", "agent", "--robot-id", "9", "--connect", endpoint, "--namespace", NAMESPACE)
    forger = subprocess.Popen(["ip", "netns", "exec", hosts.ns["robots-a"], sys.executable, "-c",
                               FORGE.format(root=str(Path(__file__).resolve().parent.parent)), endpoint,
                               str(secure / "robot-3.json5"), NAMESPACE], stdout=subprocess.PIPE, text=True)
    try:
        assert forger.stdout.readline().startswith("forging"), "the forger did not join"
        finish(launcher, hosts)
    finally:
        forger.kill()
        forger.wait(timeout=10)
    assert_same_trajectory(simulate_to(tmp_path / "sim", "paper-fixed", 3.0), np.load(out / "trajectory.npz"))
    code, _, err = refused.finish(timeout_s=60)
    assert code == 1 and "cannot join the zenoh router at" in err and "it refused this process" in err, err


FORGE = """
import sys, time
sys.path.insert(0, {root!r})
from swarm.wire import messages as msg
from swarm.wire.keys import Keys
from swarm.wire.transport import open_client
endpoint, config, ns = sys.argv[1:4]
keys = Keys(ns)
with open_client(endpoint, config_file=config) as s:
    print("forging", flush=True)
    k = 0
    while True:
        s.put(keys.robot_state(2), msg.RobotState.pack(2, k % 3000, [9.0] * 4, [9.0] * 3, 9.0, [9.0] * 2))
        s.put(keys.reference_state, msg.ReferenceBatch.pack(k % 3000, [[9.0] * 3], [[9.0, 9.0]], [9.0]))
        k += 1
        time.sleep(0.001)  # ok-sleep: the flood's pace
"""
