"""Benchmark: how long a swarm takes from launch to its first step, and that it starts every time.

    python -m swarm.benchmarks.startup [--robots 50 100] [--launches 10] [--baseline-launches 2]

For each size: `--launches` lockstep launches in a row of a generated swarm (ring lattice of degree 4, dt = 10 ms,
half a second), each printing the time from launch to the start signal (every process joined: the robots step
from then on) or its error; then, as the baseline measured in the same run, `--baseline-launches` launches with
every process started by exec as before the fork server (SWARM_FORKSERVER=0). Targets (issue "Speed"): 50 robots
stepping within 3 s of launch; 100 start every time.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

from agents.launcher.config import RunConfig
from agents.launcher.launcher import Launcher, LaunchError
from swarm.generate import generate_scenario_data
from swarm.scenarios import parse_scenario_data


def launch(scn, env: dict | None) -> tuple[float | None, str]:
    with tempfile.TemporaryDirectory() as d:
        launcher = Launcher(RunConfig(scn, Path(d), extra_env=env))
        try:
            launcher.run()
        except LaunchError as exc:
            return None, str(exc)
        return launcher.startup_s, ""


def series(scn, n: int, env: dict | None, label: str) -> None:
    times = []
    for i in range(n):
        t, err = launch(scn, env)
        if t is None:
            print(f"    {label} launch {i + 1}: FAILED: {err}", flush=True)
        else:
            times.append(t)
            print(f"    {label} launch {i + 1}: stepping {t:.2f} s after launch", flush=True)
    spread = f"; median {statistics.median(times):.2f} s, max {max(times):.2f} s" if times else ""
    print(f"  {label}: {len(times)}/{n} started{spread}", flush=True)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", type=int, nargs="+", default=[50, 100])
    p.add_argument("--launches", type=int, default=10)
    p.add_argument("--baseline-launches", type=int, default=2)
    a = p.parse_args(argv)
    for n in a.robots:
        scn = parse_scenario_data(generate_scenario_data(n, duration_s=0.5, dt_s=0.01))
        print(f"{n} robots (+ topology manager and reference):", flush=True)
        series(scn, a.launches, None, "fork server")
        series(scn, a.baseline_launches, {"SWARM_FORKSERVER": "0"}, "exec (baseline)")


if __name__ == "__main__":
    main()
