"""The paper's claims (4)-(7) as error signals over a sampled trajectory, and the metrics of a run."""

from __future__ import annotations

import numpy as np

from swarm.scenario import Scenario
from swarm.simulate import Trajectory

SETTLING_THRESHOLDS = {"centroid": 0.05, "heading": 0.01, "formation": 0.05}  # m, rad, m


def wrap_angle(a):
    """Angles wrapped to (-pi, pi]."""
    return a - 2.0 * np.pi * np.ceil((a - np.pi) / (2.0 * np.pi))


def error_series(x, y, theta, ref, px, py) -> dict[str, np.ndarray]:
    """The errors of (4)-(7) at every sample: x, y, theta (n, m) [m, m, rad], ref (n, 3) = x0, y0, theta0, and the
    pattern offsets px, py (m,), centred. Also what the viewer logs frame by frame (n = 1)."""
    x, y, theta, ref = (np.asarray(a, dtype=np.float64) for a in (x, y, theta, ref))
    cx, cy = x.mean(axis=1), y.mean(axis=1)
    centroid = np.hypot(cx - ref[:, 0], cy - ref[:, 1])  # (6)-(7)
    heading = np.abs(wrap_angle(theta - ref[:, 2:3])).max(axis=1)  # (5)
    # (4): mean_i (x_i - p_ix) = mean_i x_i since the offsets are centred
    formation = np.hypot(x - px - cx[:, None], y - py - cy[:, None]).max(axis=1)
    return {"centroid": centroid, "heading": heading, "formation": formation}


def errors(scn: Scenario, traj: Trajectory) -> dict[str, np.ndarray]:
    """centroid_error (6)-(7), heading_error (5) and formation_error (4) at every sample of a run."""
    px, py = scn.offsets
    return error_series(traj.x, traj.y, traj.theta, traj.ref, px, py)


def settling_time(t: np.ndarray, err: np.ndarray, threshold: float) -> float | None:
    """The earliest sample time after which `err` stays within `threshold`; None if it never settles."""
    above = np.flatnonzero(~(err <= threshold))
    if len(above) == 0:
        return float(t[0])
    if above[-1] == len(err) - 1:
        return None
    return float(t[above[-1] + 1])


def run_metrics(scn: Scenario, traj: Trajectory, *, mode: str, wall_seconds: float, **extra) -> dict:
    """The metrics object of `swarm simulate --json` and `swarm run --json` (extra keys are appended)."""
    err = errors(scn, traj)
    steps = scn.steps
    rate = steps / wall_seconds if wall_seconds > 0 else None
    out = {
        "scenario": scn.name,
        "mode": mode,
        "robots": len(scn.robots),
        "dt": scn.dt,
        "duration": scn.duration,
        "steps": steps,
        "wall_seconds": wall_seconds,
        "steps_per_second": rate,
        "robot_steps_per_second": None if rate is None else rate * len(scn.robots),
        "final": {f"{k}_error": float(v[-1]) for k, v in err.items()},
        "settling_time": {k: settling_time(traj.t, err[k], SETTLING_THRESHOLDS[k]) for k in err},
    }
    out.update(extra)
    return out
