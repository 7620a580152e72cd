"""Benchmark: what the safety filter costs, measured here, now, against the same runs without it.

    python -m swarm.benchmarks.safety_speed [--robots 10000] [--steps 50] [--rounds 3] [--seconds 20] [--small-s 10]

1. The simulator: a dense generated crowd (`swarm scenario generate --safety`: a grid 1 m apart, starts shuffled
   within 4 x 4 blocks, Burger-sized robots, dt = 10 ms) for `--steps` steps, with its `[safety]` and without it,
   alternating, the best round of each: robot-steps/s, and how many robot-steps the filter acted on. Proximity is
   a cell list, so the cost per robot does not grow with the swarm.
2. A small swarm in the simulator: `turtlebot` (5 robots) and `crossing` (6) for `--small-s` seconds, with and
   without `[safety]`, alternating, the best round of each: steps/s and the cost per step against the plain law.
3. A robot process at 50 Hz: the `crossing` scenario in realtime for `--seconds`, with and without `[safety]`:
   CPU time per robot-step of the run's whole process tree (launcher, router, robots; /proc, a window in the
   middle of the run), and the pace of the slowest robot.
"""

from __future__ import annotations

import argparse
import dataclasses

from swarm.benchmarks.realtime_speed import measured_run
from swarm.generate import dense_scenario_data
from swarm.metrics import run_metrics
from swarm.scenarios import load_scenario, parse_scenario_data
from swarm.simulator import simulate


def simulator(robots: int, steps: int, rounds: int) -> None:
    scn = parse_scenario_data(dense_scenario_data(robots, duration_s=steps * 0.01, dt_s=0.01))
    free = dataclasses.replace(scn, safety=None)
    on, off, acting = [], [], 0
    for _ in range(rounds):
        traj, wall = simulate(free)
        off.append(run_metrics(free, traj, mode="simulate", wall_seconds=wall)["robot_steps_per_second"])
        traj, wall = simulate(scn)
        m = run_metrics(scn, traj, mode="simulate", wall_seconds=wall)
        on.append(m["robot_steps_per_second"])
        acting = sum(m["safety"]["filter_active_steps"].values())
    print(f"simulator, {robots} robots (dense), {steps} steps of 10 ms, best of {rounds}:")
    print(f"  filter off: {max(off) / 1e6:6.3f} M robot-steps/s  (rounds: {', '.join(f'{v / 1e6:.3f}' for v in off)})")
    print(f"  filter on : {max(on) / 1e6:6.3f} M robot-steps/s  (rounds: {', '.join(f'{v / 1e6:.3f}' for v in on)})"
          f"; acting in {acting / (robots * steps):.0%} of robot-steps, least distance "
          f"{m['safety']['min_distance']:.3f} m (radius {scn.safety.radius:g})")
    print(f"  cost: {max(off) / max(on):.2f} x the time per robot-step")


def small(seconds: float, rounds: int) -> None:
    print(f"a small swarm in the simulator, {seconds:g} s, best of {rounds}, alternating:")
    for name in ("turtlebot", "crossing"):
        scn = load_scenario(name).with_duration(seconds)
        free = dataclasses.replace(scn, safety=None)
        best = {"off": 0.0, "on": 0.0}
        for _ in range(rounds):
            for label, s in (("off", free), ("on", scn)):
                best[label] = max(best[label], scn.steps / simulate(s)[1])
        print(f"  {name} ({len(scn.robots)} robots): filter off {best['off']:,.0f} steps/s, on {best['on']:,.0f}: "
              f"{best['off'] / best['on']:.2f} x the time per step")


def robot_cpu(seconds: float, rounds: int) -> None:
    scn = load_scenario("crossing").with_duration(seconds)
    free = dataclasses.replace(scn, safety=None)
    cpu = {"off": [], "on": []}
    pace = {"off": [], "on": []}
    for _ in range(rounds):
        for label, s in (("off", free), ("on", scn)):
            m, c = measured_run(s, "realtime", warm_s=0.25 * seconds)
            if c is not None:
                cpu[label].append(c)
                pace[label].append(m["pace"])
    print(f"a robot at 50 Hz (crossing, 6 robots, realtime, {seconds:g} s, {rounds} rounds each, alternating):")
    for label in ("off", "on"):
        if cpu[label]:
            print(f"  filter {label:3s}: {min(cpu[label]) * 1e6:6.0f} us CPU per robot-step of the whole run "
                  f"(rounds: {', '.join(f'{v * 1e6:.0f}' for v in cpu[label])}), pace "
                  f"{min(pace[label]):.3f}")
    if cpu["off"] and cpu["on"]:
        print(f"  cost: +{(min(cpu['on']) - min(cpu['off'])) * 1e6:.0f} us CPU per robot-step, of a 20,000 us period")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", type=int, default=10_000)
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--small-s", type=float, default=10.0)
    a = p.parse_args(argv)
    simulator(a.robots, a.steps, a.rounds)
    small(a.small_s, a.rounds)
    robot_cpu(a.seconds, max(1, a.rounds - 1))


if __name__ == "__main__":
    main()
