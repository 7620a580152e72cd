"""Benchmark: what range-limited communication costs in the simulator, measured here, now, against the same runs
on a fixed graph.

    python -m swarm.benchmarks.communication_speed [--robots 10000] [--steps 50] [--rounds 3] [--small-s 10]

1. A large swarm: robots on a square grid 1 m apart (the pattern is the grid, each start within 0.1 m of its slot),
   range 1.5 m, hysteresis 0.3 m (each robot links with its four grid neighbours, and others as they pass), for
   `--steps` steps of 10 ms: [communication] without maintain, with maintain, and the law alone over the graph of
   step 0 fixed (the same edges, no per-step decision): robot-steps/s, alternating, the best round of each.
   Proximity is a cell list, so the cost per robot does not grow with the swarm.
2. A small swarm: `range-limited` (6 robots) for `--small-s` seconds, the same three, and `crossing` with and
   without [safety]: steps/s and the cost per step against the law alone.
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np

from swarm.scenarios import load_scenario, parse_scenario_data
from swarm.simulator import simulate


def grid_data(robots: int, steps: int, maintain: bool, seed: int = 0) -> dict:
    side = math.ceil(math.sqrt(robots))
    rng = np.random.default_rng(seed)
    k = np.arange(robots)
    ox, oy = (k % side) - (side - 1) / 2, (k // side) - (side - 1) / 2
    ox, oy = ox - ox.mean(), oy - oy.mean()
    jx, jy = rng.uniform(-0.1, 0.1, robots), rng.uniform(-0.1, 0.1, robots)
    return {
        "name": f"grid-{robots}", "duration": steps * 0.01, "dt": 0.01, "record_interval": steps * 0.01,
        "gains": {"k3": 10.0, "rho1": 1.0, "rho2": 1.0, "boundary_layer": 0.1},
        "limits": {"v_max": 1.0, "omega_max": 4.0},
        "reference": {"v0": 0.3, "omega0": 0.1, "initial": [0.0, 0.0, 0.0]},
        "robots": [{"id": int(q + 1), "offset": [float(ox[q]), float(oy[q])],
                    "initial": [float(ox[q] + jx[q]), float(oy[q] + jy[q]), 0.0], "informed": 2.0 if q == 0 else 0.0}
                   for q in range(robots)],
        "communication": {"range": 1.5, "hysteresis": 0.3, "maintain": maintain},
    }


def best_rates(variants: dict, rounds: int, steps: int, m: int) -> dict:
    best = {name: 0.0 for name in variants}
    for _ in range(rounds):
        for name, scn in variants.items():
            best[name] = max(best[name], steps * m / simulate(scn)[1])
    return best


def large(robots: int, steps: int, rounds: int) -> None:
    comm = parse_scenario_data(grid_data(robots, steps, False))
    kept = parse_scenario_data(grid_data(robots, steps, True))
    fixed = dataclasses.replace(comm, communication=None)  # its topology is the graph of step 0
    best = best_rates({"fixed graph": fixed, "[communication]": comm, "... maintain": kept}, rounds, steps, robots)
    print(f"simulator, {robots} robots on a grid, {steps} steps of 10 ms, best of {rounds}, alternating:")
    for name, rate in best.items():
        print(f"  {name:<16} {rate / 1e6:6.3f} M robot-steps/s  ({best['fixed graph'] / rate:.2f} x the time per "
              f"robot-step of the fixed graph)")


def small(seconds: float, rounds: int) -> None:
    rl = load_scenario("range-limited").with_duration(seconds)
    free = rl.replace("communication.maintain", False)
    fixed = dataclasses.replace(rl, communication=None)
    crossing = load_scenario("crossing").with_duration(seconds)
    variants = {"law alone": fixed, "[communication]": free, "... maintain": rl,
                "crossing alone": dataclasses.replace(crossing, safety=None), "crossing [safety]": crossing}
    best = {name: 0.0 for name in variants}
    for _ in range(rounds):
        for name, scn in variants.items():
            best[name] = max(best[name], scn.steps / simulate(scn)[1])
    print(f"a small swarm in the simulator, {seconds:g} s, best of {rounds}, alternating:")
    for name in ("law alone", "[communication]", "... maintain"):
        print(f"  range-limited, {name:<16} {best[name]:7,.0f} steps/s  ({best['law alone'] / best[name]:.2f} x the "
              f"time per step of the law alone)")
    print(f"  crossing: [safety] {best['crossing [safety]']:,.0f} steps/s against {best['crossing alone']:,.0f} alone "
          f"({best['crossing alone'] / best['crossing [safety]']:.2f} x)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", type=int, default=10_000)
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--small-s", type=float, default=10.0)
    a = p.parse_args()
    large(a.robots, a.steps, a.rounds)
    small(a.small_s, a.rounds)


if __name__ == "__main__":
    main()
