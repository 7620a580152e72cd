"""Benchmark: what a swarm costs per robot-step, in realtime and in lockstep, against the bare zenoh exchange, all
measured here, now; and the largest swarm that holds the wall-clock pace.

    python -m swarm.benchmarks.realtime_speed [--seconds 8] [--sizes 5 10 20 35 50 70 100] [--skip-search]

1. The baseline: the bare lockstep exchange (`swarm.benchmarks.exchange`) of 5 processes: its CPU time per
   process-step, router included.
2. `paper-fixed` (5 robots, dt = 1 ms) in realtime, then in lockstep: CPU time per robot-step of the run's whole
   process tree (launcher with its router, topology manager, reference, robots), measured over a window in the
   middle of the run from /proc, beside the baseline's; the pace of the slowest robot (simulated time over its wall
   time, 1 = real time), the steps that ended after their next tick, and the p99 age of the neighbour data used.
3. The search: generated swarms (ring lattice of degree 4, `swarm scenario generate`) of growing size at
   dt = 10 ms and at dt = 1 ms in realtime, until one does not hold the pace: pace >= 0.98 and p99 neighbour age
   <= 2 periods. Prints each size tried and the largest that held.

Targets (issue "Speed"): at 1 kHz, CPU per robot-step at most 0.6 of the bare exchange's (half of 2 cores for
paper-fixed); 50 robots at 100 Hz hold the pace.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time
from pathlib import Path

from agents.launcher import Launcher
from swarm.benchmarks.exchange import bare_exchange_stats
from swarm.generate import generate_scenario_data
from swarm.metrics import run_metrics
from swarm.scenario import load_scenario, parse_scenario_data

TICKS = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pids) -> float:
    """User + system time of these processes (all their threads) so far."""
    total = 0
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat", encoding="ascii") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += int(fields[11]) + int(fields[12])
    return total / TICKS


def measured_run(scn, mode: str, *, warm_s: float, span_s: float) -> tuple[dict, float | None]:
    """Run the scenario; returns its metrics and the CPU seconds per robot-step of its process tree over a window
    of `span_s` that opens `warm_s` after the start (None if the run ended first)."""
    window: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as d:
        launcher = Launcher(scn, mode=mode, work_dir=Path(d))
        done = threading.Event()

        def sample() -> None:
            while not launcher.started and not done.wait(0.05):
                pass
            if done.wait(warm_s):
                return
            pids = [os.getpid(), *(c.proc.pid for c in launcher.supervisor.children.values())]
            c0, s0, t0 = cpu_seconds(pids), launcher.collected.team_step(), time.monotonic()
            if done.wait(span_s):
                return
            c1, s1, t1 = cpu_seconds(pids), launcher.collected.team_step(), time.monotonic()
            window.update(cpu=c1 - c0, steps=s1 - s0, wall=t1 - t0)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        try:
            traj, wall, extras = launcher.run()
        finally:
            done.set()
            sampler.join()
    m = run_metrics(scn, traj, mode=mode, wall_seconds=wall, **extras)
    per_step = window["cpu"] / (window["steps"] * len(scn.robots)) if window.get("steps") else None
    if window:
        m["cores"] = window["cpu"] / window["wall"]
    return m, per_step


def generated(n: int, dt: float, seconds: float):
    doc = generate_scenario_data(n, duration_s=seconds, dt_s=dt)
    return parse_scenario_data(doc)


def holds(m: dict, dt: float) -> bool:
    return m["pace"] is not None and m["pace"] >= 0.98 and m["neighbour_age_ms"]["p99"] <= 2 * dt * 1e3


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=8.0, help="simulated (and wall) seconds of each realtime run")
    p.add_argument("--sizes", type=int, nargs="+", default=[5, 10, 20, 35, 50, 70, 100])
    p.add_argument("--skip-search", action="store_true")
    a = p.parse_args(argv)
    warm, span = 0.25 * a.seconds, 0.5 * a.seconds

    rate, bare = bare_exchange_stats(5, 4000)
    print(f"bare exchange, 5 processes: {rate:,.0f} steps/s, {bare * 1e6:.0f} us CPU per process-step (baseline)")
    scn = load_scenario("paper-fixed").with_duration(a.seconds)
    for mode in ("realtime", "lockstep"):
        m, cpu = measured_run(scn, mode, warm_s=warm, span_s=span)
        line = f"paper-fixed {mode:8s}: {cpu * 1e6:5.0f} us CPU per robot-step = {cpu / bare:.2f} x baseline, " \
               f"{m['cores']:.2f} cores"
        if mode == "realtime":
            line += (f", pace {m['pace']:.3f}, late {m['late_fraction']:.0%}, p99 neighbour age "
                     f"{m['neighbour_age_ms']['p99']:.0f} ms")
        else:
            line += f", {m['steps_per_second']:,.0f} steps/s"
        print(line, flush=True)
    if a.skip_search:
        return
    for dt in (0.01, 0.001):
        largest = None
        for n in a.sizes:
            m, cpu = measured_run(generated(n, dt, a.seconds), "realtime", warm_s=warm, span_s=span)
            ok = holds(m, dt)
            print(f"  dt {dt * 1e3:g} ms, {n:3d} robots: pace {m['pace']:.3f}, p99 age "
                  f"{m['neighbour_age_ms']['p99']:.0f} ms, late {m['late_fraction']:.0%}, {m['cores']:.2f} cores, "
                  f"start-up {m['startup_seconds']:.1f} s: {'holds' if ok else 'does not hold'} the pace", flush=True)
            if not ok:
                break
            largest = n
        print(f"largest swarm holding the pace at {1 / dt:g} Hz: {largest if largest else 'none tried'}"
              f"{' (every size tried)' if largest == a.sizes[-1] else ''}", flush=True)


if __name__ == "__main__":
    main()
