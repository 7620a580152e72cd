"""A gain study over random starts: how the heading gain k1 changes the final formation error, over seeds.

    python examples/gain_study.py [--seeds 8] [--duration 30]

`swarm.sweep` runs every variant (k1 x seed) batched and vectorised on every core; each robot's start is moved by
normal noise drawn from the seed (the same noise for every k1, so the gains are compared on the same starts).
The rows are plain dicts (`rows.dataframe()` gives pandas, if you have it).
"""

import argparse
import statistics

import swarm


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument("--workers", type=int, default=None, help="local processes (default: every usable core)")
    args = parser.parse_args()

    gains = [0.5, 1.0, 2.0, 4.0]
    rows = swarm.sweep("paper-fixed", duration=args.duration, vary={"gains.k1": gains}, seeds=args.seeds,
                       perturb_initial=(1.0, 0.5), workers=args.workers)
    print(f"{'k1':>5} {'mean':>10} {'stdev':>10} {'worst':>10}   final formation error [m] over {args.seeds} seeds")
    for k1 in gains:
        errors = [r["final_formation_error"] for r in rows if r["gains.k1"] == k1 and r["status"] == "ok"]
        spread = statistics.stdev(errors) if len(errors) > 1 else 0.0
        print(f"{k1:5g} {statistics.mean(errors):10.4f} {spread:10.4f} {max(errors):10.4f}")


if __name__ == "__main__":  # the sweep's worker processes import this file: run only as a script
    main()
