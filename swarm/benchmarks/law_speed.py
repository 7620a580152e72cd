"""Benchmark: `swarm simulate`'s robot-steps per second against a straightforward numpy implementation of the same
law (`swarm.benchmarks.naive`), both measured here, now, on the same scenario.

    python -m swarm.benchmarks.law_speed [--robots 100000] [--steps 30] [--rounds 3]

Runs alternate (naive, simulator, naive, ...) and the best round of each is reported, so load on a noisy machine
hits both alike. The simulator steps a swarm this large in one block of robots per core (`swarm.simulator.
BlockStepper`); the transcription runs on one. The target is a ratio of at least 3.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from swarm.benchmarks.naive import naive_step
from swarm.generate import generate_scenario_data
from swarm.law import initial_state
from swarm.metrics import run_metrics
from swarm.reference import OMEGA0, THETA0, reference_table, z20_series
from swarm.scenarios import parse_scenario_data
from swarm.simulator import BlockStepper, simulate


def naive_run(scn) -> float:
    """Robot-steps/s of the plain transcription over the whole scenario (same steps, same reference)."""
    steps = scn.steps
    table = reference_table(scn.reference, scn.dt, steps)
    z20 = z20_series(table, scn.gains.k3)
    nb = scn.neighbourhood(scn.schedule.graph_at(0))
    dst = np.repeat(np.arange(nb.n), np.diff(nb.indptr))
    px, py = scn.offsets
    state = initial_state(*scn.initial_poses, scn.gains)
    started = time.perf_counter()
    for k in range(steps):
        state, _, _ = naive_step(state, dst, nb.src, nb.weight, scn.informed, table[k, THETA0], table[k, OMEGA0],
                                 z20[k], px, py, scn.gains, scn.dt)
    return steps * len(scn.robots) / (time.perf_counter() - started)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", type=int, default=100_000)
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args(argv)
    scn = parse_scenario_data(generate_scenario_data(args.robots, duration_s=args.steps * 0.001))
    naive, fast = [], []
    for _ in range(args.rounds):
        naive.append(naive_run(scn))
        traj, wall = simulate(scn)
        fast.append(run_metrics(scn, traj, mode="simulate", wall_seconds=wall)["robot_steps_per_second"])
    best_naive, best_fast = max(naive), max(fast)
    blocks = len(BlockStepper(args.robots).bounds)
    print(f"robots={args.robots} steps={args.steps} rounds={args.rounds} simulator blocks (cores)={blocks}")
    print(f"straightforward numpy : {best_naive / 1e6:6.2f} M robot-steps/s  (rounds: "
          + ", ".join(f"{v / 1e6:.2f}" for v in naive) + ")")
    print(f"swarm simulate        : {best_fast / 1e6:6.2f} M robot-steps/s  (rounds: "
          + ", ".join(f"{v / 1e6:.2f}" for v in fast) + ")")
    print(f"ratio                 : {best_fast / best_naive:6.2f}x  (target >= 3x)")


if __name__ == "__main__":
    main()
