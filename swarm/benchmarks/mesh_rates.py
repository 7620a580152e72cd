"""Benchmark: the message rates of a swarm over a mesh of routers, modelled and measured in the same run.

    python -m swarm.benchmarks.mesh_rates [--sites 3] [--robots-per-site 10] [--rate 20] [--seconds 30]

S sites, each a host (network namespace) with a router and M robots, the routers meshed (each linked to the
sites before it); the launcher (with the topology manager and the reference) on a host of its own, joined to
site 1's router first; a generated scenario (ring lattice of degree 4, robots in ring order, site by site) in
realtime at RATE Hz, sampled every step. The model (`model`, docs/scale.md) counts the messages each host's link
carries per second from the scenario's graph, the sites and the subscriptions the processes make, and prices each
at its encoded size plus zenoh's framing; nftables counts the bytes and packets that crossed each host's link (IP
packets: TCP/IP headers and acknowledgements included). Needs root, `ip` and `nft`.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from agents.launcher.journal import JOURNAL_NAME, JournalError, Kind, read
from swarm.benchmarks.netns import NetnsHosts
from swarm.generate import generate_scenario_data
from swarm.scenarios import load_scenario, parse_scenario_data, scenario_to_toml
from swarm.wire import messages as msg

ZENOH_FRAMING_B = 12  # a message's header inside a zenoh batch (key id, flags, lengths), measured on loopback
PROGRESS_HZ = 20.0  # the launcher's progress put (SUPERVISE_POLL_S), every robot subscribes
WARM_S = 8.0  # seconds after the start before counting (joins, plans, the first reference batches)


def sizes(scn) -> dict[str, int]:
    """Encoded sizes of the per-step messages [bytes], plus framing."""
    state = msg.RobotState.pack(1, 10_000, [0.123456789] * 4, [1.23456789] * 3, 0.5, [0.0, 0.0])
    sample = msg.Sample.pack(1, 10_000, [1.23456789] * 3, [0.1, 0.2], [0.123456789] * 7, 0, True, False)
    return {"state": len(state) + ZENOH_FRAMING_B, "sample": len(sample) + ZENOH_FRAMING_B,
            "progress": len(msg.TeamProgress(10_000).encode()) + ZENOH_FRAMING_B}


def model(scn, site_of: dict[int, int], rate_hz: float, launcher_site: int = 0) -> dict[str, dict[str, float]]:
    """Messages per second on each host's link, out and in: {"site-k" | "launcher": {"out", "in", "out_B",
    "in_B"}}. A router forwards one copy of a message to each router or client that subscribed to it; a site's
    link carries its router's traffic to the other routers and the launcher's (site `launcher_site`'s router holds
    the launcher's host's sessions: the launcher and the reference)."""
    size = sizes(scn)
    sites = sorted(set(site_of.values()))
    hosts = {f"site-{s + 1}": {"out": 0.0, "in": 0.0, "out_B": 0.0, "in_B": 0.0} for s in sites}
    hosts["launcher"] = {"out": 0.0, "in": 0.0, "out_B": 0.0, "in_B": 0.0}

    def flow(src: str, dst: str, per_s: float, kind: str) -> None:
        hosts[src]["out"] += per_s
        hosts[src]["out_B"] += per_s * size[kind]
        hosts[dst]["in"] += per_s
        hosts[dst]["in_B"] += per_s * size[kind]

    lsite = f"site-{launcher_site + 1}"
    first = scn.topology.schedule[0][1]
    (graph,) = [g for g in scn.topology.graphs if g.name == first]
    neighbours: dict[int, set[int]] = {r: set() for r in scn.robot_ids}
    for a, b, _ in graph.edges:
        neighbours[a].add(b)
        neighbours[b].add(a)
    informed = {r.id for r in scn.robots if r.informed > 0}
    for rid in scn.robot_ids:
        here = f"site-{site_of[rid] + 1}"
        for there in sorted({f"site-{site_of[j] + 1}" for j in neighbours[rid]} - {here}):
            flow(here, there, rate_hz, "state")  # one copy per router that has a subscriber
        copies = 1 + (rid in informed)  # the launcher's sample subscriber, and the reference's (informed robots)
        if here != lsite:
            flow(here, lsite, rate_hz, "sample")
        hosts[lsite]["out"] += copies * rate_hz
        hosts[lsite]["out_B"] += copies * rate_hz * size["sample"]
        hosts["launcher"]["in"] += copies * rate_hz
        hosts["launcher"]["in_B"] += copies * rate_hz * size["sample"]
    flow("launcher", lsite, PROGRESS_HZ, "progress")
    for s in sites:
        if f"site-{s + 1}" != lsite:
            flow(lsite, f"site-{s + 1}", PROGRESS_HZ, "progress")
    return hosts


def _scenario(n: int, rate_hz: float, seconds: float, out: Path) -> Path:
    doc = generate_scenario_data(n, duration_s=seconds, dt_s=1.0 / rate_hz, record_interval_s=1.0 / rate_hz)
    doc["name"] = f"mesh-{n}"
    path = out / "mesh.toml"
    path.write_text(scenario_to_toml(parse_scenario_data(doc)))
    return path


def _started(run_dir: Path) -> bool:
    """The journal holds the start signal."""
    try:
        return bool(read(run_dir / JOURNAL_NAME).of(Kind.START))
    except JournalError:
        return False


def measure(n_sites: int, per_site: int, rate_hz: float, seconds: float) -> tuple[dict, dict, dict]:
    """(modelled, measured per second, metrics.json of the run)."""
    swarm = [sys.executable, "-m", "swarm"]
    names = [f"site-{k + 1}" for k in range(n_sites)]
    hosts = NetnsHosts([*names, "launcher"])
    procs: list[subprocess.Popen] = []
    try:
        with tempfile.TemporaryDirectory() as d:
            scenario = _scenario(n_sites * per_site, rate_hz, seconds, Path(d))
            scn = load_scenario(str(scenario))
            ep = {name: f"tcp/{hosts.addr[name]}:7447" for name in names}
            for k, name in enumerate(names):
                peers = ["--peer", ",".join(ep[x] for x in names[:k])] if k else []
                procs.append(subprocess.Popen([*hosts.prefix(name), *swarm, "router", "--listen", "tcp/0.0.0.0:7447",
                                               *peers], stderr=subprocess.DEVNULL))
            for h in [*names, "launcher"]:
                hosts.count(h)
            run_dir = Path(d) / "run"
            launcher = subprocess.Popen([*hosts.prefix("launcher"), *swarm, "run", str(scenario), "--mode", "realtime",
                                         "--connect", f"{ep[names[0]]},{ep[names[1 % n_sites]]}", "--namespace",
                                         "mesh", "--external-agents", "--out", str(run_dir), "--json", "--viewer",
                                         "none"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
            site_of = {}
            for j, rid in enumerate(scn.robot_ids):
                k = j // per_site
                site_of[rid] = k
                own, other = ep[names[k]], ep[names[(k + 1) % n_sites] if k else names[1 % n_sites]]
                procs.append(subprocess.Popen([*hosts.prefix(names[k]), *swarm, "agent", "--robot-id", str(rid),
                                               "--connect", f"{own},{other}", "--namespace", "mesh"],
                                              stderr=subprocess.DEVNULL))
            deadline = time.monotonic() + 120
            while not _started(run_dir):
                if time.monotonic() > deadline:
                    raise RuntimeError("the run did not start within 120 s")
                time.sleep(0.2)  # ok-sleep: polling the run folder's journal for the start, bounded
            time.sleep(WARM_S)  # ok-sleep: the window starts once the run is in its steady state
            t0, c0 = time.monotonic(), {h: hosts.counted(h) for h in [*names, "launcher"]}
            time.sleep(max(1.0, seconds - WARM_S - 4.0))  # ok-sleep: the measuring window itself
            t1, c1 = time.monotonic(), {h: hosts.counted(h) for h in [*names, "launcher"]}
            out, _ = launcher.communicate(timeout=seconds + 120)
            metrics = json.loads(out.strip().splitlines()[-1])
        measured = {h: {d: ((c1[h][d][0] - c0[h][d][0]) / (t1 - t0), (c1[h][d][1] - c0[h][d][1]) / (t1 - t0))
                        for d in ("out", "in")} for h in c0}
        return model(scn, site_of, rate_hz), measured, metrics
    finally:
        for p in procs:
            p.kill()
            p.wait(timeout=10)
        hosts.close()


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sites", type=int, default=3)
    p.add_argument("--robots-per-site", type=int, default=10)
    p.add_argument("--rate", type=float, default=20.0, help="Hz (dt = 1/rate, a sample every step)")
    p.add_argument("--seconds", type=float, default=30.0)
    a = p.parse_args(argv)
    modelled, measured, metrics = measure(a.sites, a.robots_per_site, a.rate, a.seconds)
    print(f"{a.sites} sites x {a.robots_per_site} robots at {a.rate:g} Hz: pace {metrics.get('pace', float('nan')):.3f}, "
          f"final formation error {metrics['final']['formation_error']:.3f} m")
    print(f"{'link':>9} {'dir':>4} {'model msg/s':>12} {'model kB/s':>11} {'packets/s':>10} {'kB/s':>8} {'ratio':>6}")
    for host in modelled:
        for d in ("out", "in"):
            mm, mb = modelled[host][d], modelled[host][f"{d}_B"]
            pk, by = measured[host][d]
            print(f"{host:>9} {d:>4} {mm:>12,.0f} {mb / 1e3:>11.1f} {pk:>10,.0f} {by / 1e3:>8.1f} "
                  f"{by / mb if mb else float('nan'):>6.2f}")


if __name__ == "__main__":
    main()
