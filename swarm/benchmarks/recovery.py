"""Benchmark: how long a lockstep swarm stands still when a robot is killed, measured here, now.

    python -m swarm.benchmarks.recovery [--kills 10] [--robot 3] [--scenario paper-fixed]

One lockstep run with the robot SIGKILLed once per simulated second (`--fault kill:robot-N@T`); for each kill the
launcher records how long it took to notice (`detected_after_s`) and how long the restarted robot took to have
re-run the lost steps and go past where it had been (`resumed_after_s`): their sum is the time from the kill to
the swarm's next step. Prints the median and the maximum over the kills, next to the same run without kills
(its steps/s, so the stall can be read against the step rate), and checks the run against `swarm simulate`.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

import numpy as np

from agents.kinds import ProcessId
from agents.launcher.config import RunConfig
from agents.launcher.launcher import Launcher
from agents.supervision.faults import Fault
from swarm.metrics import run_metrics
from swarm.scenarios import load_scenario
from swarm.simulator import simulate


def lockstep(scn, faults=(), max_restarts: int = 3) -> tuple[dict, object]:
    with tempfile.TemporaryDirectory() as d:
        launcher = Launcher(RunConfig(scn, Path(d), faults=tuple(faults), max_restarts=max_restarts))
        traj, wall, extras = launcher.run()
    return run_metrics(scn, traj, mode="lockstep", wall_seconds=wall, **extras), traj


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--kills", type=int, default=10)
    p.add_argument("--robot", type=int, default=3)
    p.add_argument("--scenario", default="paper-fixed")
    a = p.parse_args(argv)
    scn = load_scenario(a.scenario).with_duration(float(a.kills + 1))
    clean, _ = lockstep(scn)
    faults = [Fault("kill", ProcessId.robot(a.robot), float(t)) for t in range(1, a.kills + 1)]
    m, traj = lockstep(scn, faults, max_restarts=a.kills)
    ref, _ = simulate(scn)
    diff = max(float(np.abs(getattr(traj, k) - getattr(ref, k)).max()) for k in ("x", "y", "theta"))
    stall = [r["detected_after_s"] + r["resumed_after_s"] for r in m["restarts"]]
    detect = [r["detected_after_s"] for r in m["restarts"]]
    print(f"{a.scenario}, {scn.steps} lockstep steps, robot {a.robot} killed {len(stall)} times")
    print(f"  without kills: {clean['steps_per_second']:,.0f} steps/s, {clean['wall_seconds']:.2f} s")
    print(f"  with kills:    {m['steps_per_second']:,.0f} steps/s, {m['wall_seconds']:.2f} s")
    print(f"  kill -> next step: median {statistics.median(stall):.3f} s, max {max(stall):.3f} s "
          f"(of which detection: median {statistics.median(detect) * 1e3:.1f} ms)")
    print(f"  trajectory against swarm simulate: max difference {diff:.1e}")


if __name__ == "__main__":
    main()
