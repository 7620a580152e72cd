"""Benchmark: what a swarm costs per robot-step, in realtime and in lockstep, against the bare zenoh exchange, all
measured here, now; and the largest swarm that holds the wall-clock pace.

    python -m swarm.benchmarks.realtime_speed [--seconds 8] [--sizes 5 10 20 35 50 70 100] [--skip-search]

1. The baseline: the bare lockstep exchange (`swarm.benchmarks.exchange`) of 5 processes: its CPU time per
   process-step, router included, with its callbacks on zenoh's network thread (`direct`, the baseline the
   targets were set against), and beside it on callback threads (`thread`, as the swarm's processes subscribe).
   Then the floor: the same exchange paced at 1 kHz (`--rate 1000`), which is what any realtime robot of this
   design pays before it does anything (its messages, its wake-ups), with callback threads and with the `fifo`
   lower bound (no Python callback at all).
2. `paper-fixed` (5 robots, dt = 1 ms) in realtime, then in lockstep: CPU time per robot-step of the run's whole
   process tree (launcher with its router, topology manager, reference, robots), measured over a window in the
   middle of the run from /proc, beside the baseline's; the pace of the slowest robot (simulated time over its wall
   time, 1 = real time), the steps that ended after their next tick, and the p99 age of the neighbour data used.
3. The search: generated swarms (ring lattice of degree 4, `swarm scenario generate`) of growing size at
   dt = 10 ms and at dt = 1 ms in realtime, until one does not hold the pace: pace >= 0.98 and p99 neighbour age
   <= 2 periods. Prints each size tried and the largest that held; beside each, the bare exchange paced at the same
   rate on the same graph (the floor), and the largest of those that held.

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

from agents.launcher.config import RunConfig
from agents.launcher.launcher import Launcher
from swarm.benchmarks.exchange import bare_exchange_stats, exchange_run
from swarm.generate import generate_scenario_data
from swarm.metrics import run_metrics
from swarm.scenarios import load_scenario, parse_scenario_data

TICKS = os.sysconf("SC_CLK_TCK")
GENERATED_HALF_DEGREE = 2  # `swarm scenario generate` makes a ring lattice of degree 4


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


def measured_run(scn, mode: str, *, warm_s: float) -> tuple[dict, float | None]:
    """Run the scenario; returns its metrics and the CPU seconds per robot-step of its process tree while it
    stepped, from `warm_s` after the start to the last reading (every 0.2 s) before its last step (None if the run
    was too short for two readings)."""
    readings: list[tuple[float, int, float]] = []
    with tempfile.TemporaryDirectory() as d:
        launcher = Launcher(RunConfig(scn, Path(d), mode=mode))
        done = threading.Event()

        def sample() -> None:
            while not launcher.started and not done.wait(0.05):
                pass
            if done.wait(warm_s):
                return
            pids = [os.getpid(), *(c.proc.pid for c in launcher.supervisor.children.values())]
            while not done.wait(0.2):
                step = launcher.ctx.collected.team_step()
                if step >= scn.steps - 1:
                    return
                readings.append((cpu_seconds(pids), step, time.monotonic()))

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        try:
            traj, wall, extras = launcher.run()
        finally:
            done.set()
            sampler.join()
    m = run_metrics(scn, traj, mode=mode, wall_seconds=wall, **extras)
    if len(readings) < 2 or readings[-1][1] <= readings[0][1]:
        return m, None
    (c0, s0, t0), (c1, s1, t1) = readings[0], readings[-1]
    m["cores"] = (c1 - c0) / (t1 - t0)
    return m, (c1 - c0) / ((s1 - s0) * len(scn.robots))


def generated(n: int, dt: float, seconds: float):
    doc = generate_scenario_data(n, duration_s=seconds, dt_s=dt)
    return parse_scenario_data(doc)


def holds(pace: float | None, age_p99_ms: float, dt: float) -> bool:
    return pace is not None and pace >= 0.98 and age_p99_ms <= 2 * dt * 1e3


def floor_line(n: int, dt: float, seconds: float, half_degree: int, delivery: str = "thread") -> tuple[str, bool]:
    """The bare exchange of n processes paced at 1/dt on the swarm's graph: its figures and whether it held."""
    r = exchange_run(n, max(2, round(seconds / dt)), delivery, rate=1 / dt, half_degree=half_degree)
    ok = holds(r["pace"], r["age_p99_s"] * 1e3, dt)
    return (f"bare exchange paced ({delivery}): {r['cpu_per_step'] * 1e6:.0f} us CPU per process-step, "
            f"{r['cores']:.2f} cores, pace {r['pace']:.3f}, p99 age {r['age_p99_s'] * 1e3:.0f} ms"), ok


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=8.0, help="simulated (and wall) seconds of each realtime run")
    p.add_argument("--sizes", type=int, nargs="+", default=[5, 10, 20, 35, 50, 70, 100])
    p.add_argument("--skip-search", action="store_true")
    a = p.parse_args(argv)
    warm = 0.25 * a.seconds

    rate, bare = bare_exchange_stats(5, 4000)
    print(f"bare exchange, 5 processes: {rate:,.0f} steps/s, {bare * 1e6:.0f} us CPU per process-step (baseline)")
    rate_t, bare_t = bare_exchange_stats(5, 4000, "thread")
    print(f"bare exchange, thread delivery: {rate_t:,.0f} steps/s, {bare_t * 1e6:.0f} us CPU per process-step")
    floor = {}
    for delivery in ("thread", "fifo"):
        r = exchange_run(5, 4000, delivery, rate=1000)
        floor[delivery] = r["cpu_per_step"]
        print(f"floor: bare exchange paced at 1 kHz, {delivery} delivery: {r['cpu_per_step'] * 1e6:.0f} us CPU per "
              f"process-step = {r['cpu_per_step'] / bare:.2f} x baseline, {r['cores']:.2f} cores, pace "
              f"{r['pace']:.3f}", flush=True)
    for mode in ("realtime", "lockstep"):
        # lockstep runs faster than real time: five times the steps, so that it steps for a while too
        scn = load_scenario("paper-fixed").with_duration(a.seconds * (1 if mode == "realtime" else 5))
        m, cpu = measured_run(scn, mode, warm_s=warm if mode == "realtime" else 0.5)
        if cpu is None:
            print(f"paper-fixed {mode:8s}: too short to measure (more --seconds)")
            continue
        line = f"paper-fixed {mode:8s}: {cpu * 1e6:5.0f} us CPU per robot-step = {cpu / bare:.2f} x baseline " \
               f"({cpu / bare_t:.2f} x thread delivery), {m['cores']:.2f} cores"
        if mode == "realtime":
            line += f" = {cpu / floor['thread']:.2f} x the floor (thread), {cpu / floor['fifo']:.2f} x (fifo)"
            line += (f", pace {m['pace']:.3f}, late {m['late_fraction']:.0%}, p99 neighbour age "
                     f"{m['neighbour_age_ms']['p99']:.0f} ms")
        else:
            line += f", {m['steps_per_second']:,.0f} steps/s"
        print(line, flush=True)
    if a.skip_search:
        return
    for dt in (0.01, 0.001):
        largest = largest_floor = None
        swarm_on = floor_on = True
        for n in a.sizes:
            m, _ = measured_run(generated(n, dt, a.seconds), "realtime", warm_s=warm)
            ok = holds(m["pace"], m["neighbour_age_ms"]["p99"], dt)
            print(f"  dt {dt * 1e3:g} ms, {n:3d} robots: pace {m['pace']:.3f}, p99 age "
                  f"{m['neighbour_age_ms']['p99']:.0f} ms, late {m['late_fraction']:.0%}, "
                  f"{m.get('cores', float('nan')):.2f} cores, start-up {m['startup_seconds']:.1f} s: "
                  f"{'holds' if ok else 'does not hold'} the pace", flush=True)
            floor_text, floor_ok = floor_line(n, dt, a.seconds, GENERATED_HALF_DEGREE)
            print(f"  {'':19s}{floor_text}: {'holds' if floor_ok else 'does not hold'}", flush=True)
            # the largest of an unbroken run of sizes that held, from the smallest: for the swarm, and the floor's
            swarm_on, floor_on = swarm_on and ok, floor_on and floor_ok
            largest = n if swarm_on else largest
            largest_floor = n if floor_on else largest_floor
            if not swarm_on and not floor_on:
                break
        print(f"largest swarm holding the pace at {1 / dt:g} Hz: {largest or 'none tried'}"
              f"{' (every size tried)' if largest == a.sizes[-1] else ''}; the bare exchange's (the floor): "
              f"{largest_floor or 'none tried'}", flush=True)


if __name__ == "__main__":
    main()
