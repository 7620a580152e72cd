"""Three sites, for real: five hosts made of network namespaces (sites a, b and c, each a router and robots; the
launcher's host; a standby host), each running exactly the command lines of deploy/README.md's several-sites
recipe (read from it, words in capitals replaced). The routers form a mesh; each robot joins its own site's router
first and another site's second.

Lockstep: across the sites it equals `swarm simulate`, also when site b's router is killed mid-run (its robots
move to site a's router: no restart, no second process) and then the launcher is SIGKILLed and the run resumed
on the standby host. Realtime: site b's uplink cut for 3 s (its robots hold, the partition is reported and heals),
then site b's router killed (its robots move), then the launcher killed and resumed; the formation converges.
Skipped, with one line saying why, where namespaces cannot be made.
"""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import numpy as np
import pytest
from conftest import builtin_doc, realtime_doc
from hosts import Hosts, skip_reason, swarm_line, watch_step
from procs import wait_until
from test_distributed import assert_within_realtime_bounds
from test_faults import simulate_to
from test_hosts import cut_for, finish, what_the_others_said

from swarm.scenarios import parse_scenario_data, scenario_to_toml

pytestmark = pytest.mark.skipif(skip_reason() is not None, reason=skip_reason() or "")

DEPLOY = Path(__file__).resolve().parent.parent / "deploy" / "README.md"
SITES = {"site-a": (1, 2), "site-b": (3, 4), "site-c": (5,)}
OTHER = {"site-a": "site-b", "site-b": "site-a", "site-c": "site-a"}  # each site's robots' second router
NAMESPACE = "demo"


def recipe() -> list[str]:
    text = DEPLOY.read_text()
    section = text.split("## Several sites recipe", 1)[1].split("\n## ", 1)[0]
    return [line.strip() for line in section.splitlines() if line.strip().startswith("swarm ")]


def filled(command: str, hosts: Hosts, *, scenario: str = "", out: str = "", robot: int | None = None,
           site: str = "") -> list[str]:
    """One recipe line with its capitals replaced (the routers' addresses, a robot's own and other router), the
    scenario file, the run folder and the robot id."""
    for name in SITES:
        command = command.replace(f"ROUTER_{name[-1].upper()}", hosts.addr[name])
    if site:
        command = command.replace("OWN_ROUTER", hosts.addr[site]).replace("OTHER_ROUTER", hosts.addr[OTHER[site]])
    words = swarm_line(command)
    out_words = []
    for k, w in enumerate(words):
        option = words[k - 1] if k else ""
        w = {"my-scenario.toml": scenario, "runs/demo": out}.get(w, w)
        if robot is not None and option == "--robot-id":
            w = str(robot)
        out_words.append(w)
    return out_words


def test_the_recipe_reads_as_the_test_uses_it():
    kinds = [swarm_line(c)[0] for c in recipe()]
    assert kinds == ["router", "router", "router", "run", "agent", "run"], kinds
    assert swarm_line(recipe()[-1])[1] == "--resume"


@pytest.fixture
def hosts():
    h = Hosts([*SITES, "launcher", "standby"])
    try:
        yield h
    finally:
        h.close()


def deploy(hosts: Hosts, tmp_path, scenario_doc, extra_run=()):
    """Routers, launcher and agents as the recipe has them: returns (launcher, run folder, routers, agents)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    scenario = tmp_path / "my-scenario.toml"
    scenario.write_text(scenario_to_toml(parse_scenario_data(scenario_doc)))
    out = tmp_path / "run"
    lines = recipe()
    routers = {}
    for site, line in zip(SITES, lines[:3]):
        routers[site] = hosts.run(site, *filled(line, hosts))
        routers[site].wait_for_line("zenoh router listening on")
    launcher = hosts.run("launcher", *filled(lines[3], hosts, scenario=str(scenario), out=str(out)), *extra_run)
    agents = {rid: hosts.run(site, *filled(lines[4], hosts, robot=rid, site=site))
              for site, ids in SITES.items() for rid in ids}
    try:
        launcher.wait_for_line("processes joined", timeout_s=120)
    except AssertionError as exc:
        pytest.fail(f"{exc}\n{what_the_others_said(hosts, launcher)}")
    return launcher, out, routers, agents


def _moves_of(metrics, robots, from_site, hosts):
    return sorted(m["process"] for m in metrics["router_moves"]
                  if m["from"].startswith(f"tcp/{hosts.addr[from_site]}:") and m["process"] in robots)


def test_lockstep_across_sites_through_a_dead_router_and_a_dead_launcher_equals_simulate(hosts, tmp_path):
    launcher, out, routers, agents = deploy(hosts, tmp_path, builtin_doc("paper-fixed", 4.0))
    a = f"tcp/{hosts.addr['site-a']}:7447"
    _reach(hosts, a, 1000)
    routers["site-b"].kill_group()  # robots 3 and 4 move to site a's router
    _reach(hosts, a, 2500)
    os.kill(launcher.p.pid, signal.SIGKILL)  # the launcher alone: its topology manager and reference go on
    launcher.finish(timeout_s=10)
    wait_until(lambda: all("no launcher leads the run" in "".join(p.err) for p in agents.values()), 30,
               "every robot to hold")
    resumed = hosts.run("standby", *filled(recipe()[5], hosts, out=str(out)))
    err = finish(resumed, hosts)
    sim = simulate_to(tmp_path / "sim", "paper-fixed", 4.0)
    run = np.load(out / "trajectory.npz")
    for key in ("t", "x", "y", "theta", "ref"):
        assert np.array_equal(run[key], sim[key]), key
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["restarts"] == [], err
    assert _moves_of(metrics, {"robot 3", "robot 4"}, "site-b", hosts) == ["robot 3", "robot 4"], metrics["router_moves"]
    assert all(m["to"] == a for m in metrics["router_moves"] if m["process"] in ("robot 3", "robot 4"))
    (outage,) = metrics["launcher_outages"]
    assert outage["held_processes"] == [f"robot {r}" for r in range(1, 6)], outage
    wait_until(lambda: all(p.p.poll() is not None for p in agents.values()), 30, "the agents to end")
    assert all(p.p.returncode == 0 for p in agents.values()), what_the_others_said(hosts, resumed)


@pytest.mark.realtime
def test_realtime_across_sites_through_a_cut_a_dead_router_and_a_dead_launcher_converges(hosts, tmp_path):
    """Site b's uplink cut for 3 s at t = 10 s (robots 3 and 4 hold, cut off from the launcher, and the partition
    is reported and heals), site b's router killed at 20 s (they move), the launcher SIGKILLed at 25 s and
    resumed on the standby host once every robot holds (their clocks go on: they jump to it after): the formation
    converges, with no restart, both moves and the outage in metrics.json."""
    launcher, out, routers, agents = deploy(hosts, tmp_path, realtime_doc(), extra_run=("--mode", "realtime"))
    a = f"tcp/{hosts.addr['site-a']}:7447"
    _reach(hosts, a, 1000)
    cut_for(hosts, "site-b", 3.0)  # site b with its router and robots 3, 4 alone for 3 s
    _reach(hosts, a, 2000)
    for rid in (3, 4):  # cut off from the launcher, they held, and said so
        assert "no launcher leads the run" in "".join(agents[rid].err), agents[rid].err
    routers["site-b"].kill_group()
    _reach(hosts, a, 2500)
    os.kill(launcher.p.pid, signal.SIGKILL)
    launcher.finish(timeout_s=10)
    wait_until(lambda: all("".join(p.err).count("no launcher leads the run") >= (2 if rid in (3, 4) else 1)
                           for rid, p in agents.items()), 30, "every robot to hold")
    err = finish(hosts.run("standby", *filled(recipe()[5], hosts, out=str(out))), hosts)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["restarts"] == [], err
    (partition,) = [p for p in metrics["partitions"] if p["unheard"] == [3, 4]]
    assert partition["healed_at_step"] is not None, metrics["partitions"]
    assert _moves_of(metrics, {"robot 3", "robot 4"}, "site-b", hosts) == ["robot 3", "robot 4"], metrics["router_moves"]
    (outage,) = metrics["launcher_outages"]
    assert outage["held_processes"] == [f"robot {r}" for r in range(1, 6)] and outage["steps_held"] > 0, outage
    assert_within_realtime_bounds(metrics)


def _reach(hosts, endpoint: str, step: int) -> None:
    watch = watch_step(hosts, "launcher", endpoint, NAMESPACE, step)
    assert watch.stdout.readline().startswith("reached"), f"the swarm never reached step {step}"
