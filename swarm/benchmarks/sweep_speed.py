"""Benchmark: `swarm sweep`'s batches against looping `swarm simulate` over the same variants in one process.

    python -m swarm.benchmarks.sweep_speed [--variants 10000] [--loop-sample 40] [--workers 2] [--duration 10]
                                           [--scenario paper-fixed]

The variants: `--scenario` (paper-fixed) over `--duration` s with k1, k2, k3 and rho1 each on a grid (10 values
each for 10,000 variants); a scenario with `[safety]` (crossing) varies its radius, barrier gain, v_max and k1
instead (its filter batches too). The sweep runs them all, batched and on `--workers` processes, as `swarm sweep` does (its
figures written per chunk); the loop runs `--loop-sample` of the same variants one after another with
`swarm.simulator.simulate` (as a shell loop over `swarm simulate` would, without the interpreter's start-up), and
its time for all of them is that sample's per-variant time times their number, which the output says. Peak
memory is that of this process and of its workers (ru_maxrss).
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

from swarm.metrics import run_metrics
from swarm.scenarios import load_scenario
from swarm.simulator import simulate
from swarm.sweeps.run import run_rows
from swarm.sweeps.spec import define


def grid_side(variants: int) -> int:
    return max(1, round(variants ** 0.25))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--variants", type=int, default=10_000)
    p.add_argument("--loop-sample", type=int, default=40)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--scenario", default="paper-fixed")
    a = p.parse_args(argv)
    base = load_scenario(a.scenario).with_duration(a.duration)
    n = grid_side(a.variants)
    vary = ([f"gains.{g}=1:3:{n}" for g in ("k1", "k2", "k3", "rho1")] if base.safety is None else
            [f"safety.radius=0.2:0.3:{n}", f"safety.gain=1:3:{n}", f"limits.v_max=0.18:0.3:{n}", f"gains.k1=1:3:{n}"])
    sweep = define(base, vary, zipped=False, seeds=1, perturb_text=None)
    rows = len(sweep.rows)
    results = []
    started = time.perf_counter()
    run_rows(sweep, list(range(rows)), workers=a.workers, done=results.extend)
    batched = time.perf_counter() - started
    rng = np.random.default_rng(0)
    sample = sorted(rng.choice(rows, size=min(a.loop_sample, rows), replace=False).tolist())
    started = time.perf_counter()
    for i in sample:
        scn = sweep.scenario_of(sweep.rows[i])
        traj, wall = simulate(scn, track_commands=True)
        run_metrics(scn, traj, mode="simulate", wall_seconds=wall)
    per_variant = (time.perf_counter() - started) / len(sample)
    mine = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    workers = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    ok = sum(r["status"] == "ok" for r in results)
    steps = base.steps * rows * len(base.robots)
    print(f"{rows} variants of {a.scenario} over {a.duration:g} s ({base.steps} steps, {len(base.robots)} robots), "
          f"{ok} ran")
    print(f"sweep, batched on {a.workers} workers: {batched:8.1f} s  ({steps / batched / 1e6:.1f} M robot-steps/s)")
    print(f"loop of simulate, one process     : {per_variant * rows:8.1f} s  (extrapolated: {per_variant:.3f} s per "
          f"variant over a sample of {len(sample)})")
    print(f"speed-up: {per_variant * rows / batched:.1f} x  (target >= 3 on 2 cores)")
    print(f"peak memory: {mine:.0f} MB this process, {workers:.0f} MB the largest worker")


if __name__ == "__main__":
    main()
