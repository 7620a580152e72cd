"""The distributed swarm from Python: one OS process per robot over zenoh, in lockstep, against the simulation.

    python examples/distributed_run.py [--duration 5] [--out runs/example]

`swarm.run` starts a zenoh router on a free loopback port, the reference, the topology manager and five robot
processes, and blocks until the run ends; its Result is the simulation's, bit for bit (lockstep), and its folder
keeps every process's log, the metrics and the journal. A failed run raises swarm.RunError naming the process.
"""

import argparse
from pathlib import Path

import numpy as np

import swarm


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=5.0)
    parser.add_argument("--out", type=Path, default=None, help="the run folder (default: runs/<time>-paper-switching)")
    args = parser.parse_args()

    scn = swarm.scenario("paper-switching")
    distributed = swarm.run(scn, mode="lockstep", duration=args.duration, out=args.out)
    simulated = swarm.simulate(scn, duration=args.duration)
    same = all(np.array_equal(getattr(distributed, k), getattr(simulated, k)) for k in ("x", "y", "theta"))
    print(f"distributed: {len(distributed.t)} samples of {distributed.x.shape[1]} robots in "
          f"{distributed.wall_seconds:.1f} s wall ({distributed.run_dir})")
    print(f"final formation error: distributed {distributed.final_formation_error:.6f} m, simulated "
          f"{simulated.final_formation_error:.6f} m; equal bit for bit: {same}")
    raise SystemExit(0 if same else 1)


if __name__ == "__main__":  # the sweep's worker processes import this file: run only as a script
    main()
