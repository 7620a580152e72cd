"""Adaptive sliding gains against gains tuned to Remark 2's bound, on two references whose bound is unknown.

    python examples/adaptive_gains.py [--duration 60]

Remark 2 asks rho1 >= max|theta0''| and rho2 >= max|z20'|. The two scenarios start every robot at rho = 0.1, far
below: fixed there, the swarm does not track; tuned (fixed at the bounds, which the robots are not told) it does;
`gains.rho_adaptive = true` (its defaults) adapts each robot's own rho from its own sliding variables. Printed: the
final errors and the largest over the last 10 s, and where rho2 ends; "rate 1, leak 0.01" is the sigma-modification
the defaults replaced (its leak holds rho below the bound). All eight runs go in one vectorised batch.
"""

import argparse

import numpy as np

import swarm
from swarm.batch import simulate_batch
from swarm.metrics import errors


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenarios', 60)")
    args = parser.parse_args()

    variants = []
    for name in ("adaptive-rho", "adaptive-wander"):
        scn = swarm.scenario(name).with_duration(args.duration)
        b = scn.reference_bounds
        variants += [(name, "fixed at 0.1", scn.replace("gains.rho_adaptive", False)),
                     (name, "tuned to the bound", scn.replace({"gains.rho_adaptive": False,
                                                               "gains.rho1": max(b.max_theta0_ddot, scn.gains.rho1),
                                                               "gains.rho2": b.max_z20_dot})),
                     (name, "rate 1, leak 0.01", scn.replace("gains.rho_adaptive", {"rate": 1.0, "leak": 0.01,
                                                                                    "dead_zone": 0.0})),
                     (name, "adaptive (defaults)", scn)]
    trajectories = simulate_batch([scn for _, _, scn in variants], track_commands=False)
    print(f"{'scenario':16s} {'gains':20s} {'centroid [m]':>20s} {'formation [m]':>20s}   rho2 at the end")
    print(f"{'':16s} {'':20s} {'final / last 10 s':>20s} {'final / last 10 s':>20s}")
    for (name, label, scn), traj in zip(variants, trajectories):
        err = errors(scn, traj)
        tail = traj.t >= traj.t[-1] - 10.0
        c, f = err["centroid"], err["formation"]
        rho = "" if traj.rho is None else (f"{traj.rho[1, -1].min():.2f} to {traj.rho[1, -1].max():.2f} (bound "
                                           f"{scn.reference_bounds.max_z20_dot:.2f})")
        if label.startswith("tuned"):
            rho = f"{scn.gains.rho2:.2f}"
        print(f"{name:16s} {label:20s} {c[-1]:9.4f} / {np.max(c[tail]):8.4f} {f[-1]:9.4f} / {np.max(f[tail]):8.4f}   {rho}")


if __name__ == "__main__":  # the sweep's worker processes import this file: run only as a script
    main()
