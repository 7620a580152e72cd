"""The crossing with and without its safety filter: six robots swap sides through the middle of a small arena.

    python examples/crossing_safety.py [--duration 90]

With `[safety]` each robot changes its own command as little as keeps every robot it senses (and the walls) at the
scenario's radius; `scn.replace("safety", None)` is the same scenario without the filter. Printed: the least
distance between two robots and the final errors of each.
"""

import argparse

import numpy as np

import swarm
from swarm.metrics import least_distance_series


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")
    args = parser.parse_args()

    guarded = swarm.scenario("crossing")
    radius, reach = guarded.safety.radius, guarded.safety.sensing_range
    for label, scn in (("with the filter", guarded), ("without it", guarded.replace("safety", None))):
        result = swarm.simulate(scn, duration=args.duration)
        least = least_distance_series(result.trajectory, reach)
        closest = float(np.nanmin(least))
        below = int(np.sum(least < radius))
        print(f"{label:16s} least distance {closest:.3f} m (radius {radius:g} m; {below} samples closer), final "
              f"formation error {result.final_formation_error:.4f} m")


if __name__ == "__main__":  # the sweep's worker processes import this file: run only as a script
    main()
