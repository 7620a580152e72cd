"""The paper's claims (4)-(7) as error signals over a sampled trajectory, and the metrics of a run."""

from __future__ import annotations

import math

import numpy as np

from swarm.membership import shifted_offsets
from swarm.safety import SafetyLog, team_near_pairs
from swarm.scenarios import Scenario
from swarm.simulator import Trajectory

SETTLING_THRESHOLDS = {"centroid": 0.05, "heading": 0.01, "formation": 0.05}  # m, rad, m


def wrap_angle(a):
    """Angles wrapped to (-pi, pi]."""
    return a - 2.0 * np.pi * np.ceil((a - np.pi) / (2.0 * np.pi))


def error_series(x, y, theta, ref, px, py, active=None) -> dict[str, np.ndarray]:
    """The errors of (4)-(7) at every sample, over the robots in the team: x, y, theta (n, m) [m, m, rad], ref
    (n, 3) = x0, y0, theta0, the pattern offsets px, py in use ((m,) or (n, m), centred over the active robots),
    `active` (n, m) bool or None for everyone. Also what the viewer logs frame by frame (n = 1)."""
    x, y, theta, ref = (np.asarray(a, dtype=np.float64) for a in (x, y, theta, ref))
    on = np.ones(x.shape, dtype=bool) if active is None else np.asarray(active, dtype=bool)
    count = on.sum(axis=1)
    cx = np.where(on, x, 0.0).sum(axis=1) / count
    cy = np.where(on, y, 0.0).sum(axis=1) / count
    centroid = np.hypot(cx - ref[:, 0], cy - ref[:, 1])  # (6)-(7)
    heading = np.where(on, np.abs(wrap_angle(theta - ref[:, 2:3])), 0.0).max(axis=1)  # (5)
    # (4): mean over the team of (x_i - p_ix) = its centroid, since the offsets in use are centred over it
    formation = np.where(on, np.hypot(x - px - cx[:, None], y - py - cy[:, None]), 0.0).max(axis=1)
    return {"centroid": centroid, "heading": heading, "formation": formation}


def team(scn: Scenario, traj: Trajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(active (n, m), px (n, m), py (n, m)) at every sample: who is in the team and the offsets it uses."""
    steps = np.rint(traj.t / scn.dt).astype(np.int64)
    active = scn.membership.mask(steps)
    px = np.empty(active.shape)
    py = np.empty(active.shape)
    for row in np.unique(active, axis=0):
        rows = (active == row).all(axis=1)
        px[rows], py[rows] = shifted_offsets(scn.offsets, row)
    return active, px, py


def errors(scn: Scenario, traj: Trajectory) -> dict[str, np.ndarray]:
    """centroid_error (6)-(7), heading_error (5) and formation_error (4) at every sample of a run, over the
    robots active at that sample."""
    active, px, py = team(scn, traj)
    return error_series(traj.x, traj.y, traj.theta, traj.ref, px, py, None if active.all() else active)


def settling_time(t: np.ndarray, err: np.ndarray, threshold: float, since: float = 0.0) -> float | None:
    """How long after `since` (the last membership change; 0 without one) the error comes to stay within
    `threshold`: the earliest sample time from `since` on after which it stays, minus `since`; None if it never
    settles."""
    keep = t >= since - 1e-12
    t, err = t[keep], err[keep]
    above = np.flatnonzero(~(err <= threshold))
    if len(above) == 0:
        return float(t[0] - since)
    if above[-1] == len(err) - 1:
        return None
    return float(t[above[-1] + 1] - since)


def residual_band(t: np.ndarray, err: np.ndarray, since: float = 0.0) -> tuple[float, float] | None:
    """For an error that does not settle within its tolerance but stops shrinking and growing: (band, from_s), a
    band a quarter above the largest error of the run's last quarter (after `since`), and the time (after `since`)
    from which the error stays in it. None if its last quarter rises above its third (still growing: not a band).
    The exact sign's limit cycle, first order in dt, leaves such a residue (docs/equations.md)."""
    keep = t >= since - 1e-12
    t, err = t[keep], err[keep]
    n = len(err)
    if n < 8:
        return None
    third, last = err[n // 2:3 * n // 4], err[3 * n // 4:]
    if last.max() > 1.1 * third.max():
        return None
    band = 1.25 * float(last.max())
    settles = settling_time(t, err, band, t[0])
    if settles is None or not np.isfinite(band):  # a run that diverged (NaN, inf) has no band
        return None
    return band, float(t[0] - since + settles)


def run_metrics(scn: Scenario, traj: Trajectory, *, mode: str, wall_seconds: float, **extra) -> dict:
    """The metrics object of `swarm simulate --json` and `swarm run --json` (extra keys are appended)."""
    err = errors(scn, traj)
    steps = scn.steps
    since = scn.membership.last_change() * scn.dt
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
        "settling_time": {k: settling_time(traj.t, err[k], SETTLING_THRESHOLDS[k], since) for k in err},
    }
    bands = {k: residual_band(traj.t, err[k], since) for k, s in out["settling_time"].items() if s is None}
    if any(b is not None for b in bands.values()):
        out["residual_band"] = {k: {"band": b[0], "from_s": b[1]} for k, b in bands.items() if b is not None}
    if not scn.membership.always_all:
        out["last_membership_change_s"] = since
    if scn.safety is not None and traj.safety is not None:
        out["safety"] = safety_figures(scn, traj.safety)
    if traj.graph is not None:
        out["communication"] = communication_figures(scn, traj)
    if traj.rho is not None:
        out["rho"] = rho_figures(scn, traj)
    if traj.network is not None:
        out["network"] = traj.network
    bad = ~(np.isfinite(traj.x) & np.isfinite(traj.y) & np.isfinite(traj.theta)).all(axis=1)
    if bad.any():  # the state left the floating-point range: every figure after it is NaN
        out["diverged_at_s"] = float(traj.t[int(np.argmax(bad))])
    out.update(extra)
    return out


def safety_figures(scn: Scenario, log: SafetyLog) -> dict:
    """metrics.json's `safety`: the least centre distance between two robots within sensing range (every step,
    not only the samples), when and which pair; the steps each robot's filter acted; the steps without a safe
    command."""
    ids = scn.robot_ids
    found = math.isfinite(log.min_distance)
    return {
        "radius": scn.safety.radius,
        "sensing_range": scn.safety.sensing_range,
        "min_distance": log.min_distance if found else None,
        "min_distance_time": log.min_step * scn.dt if found else None,
        "min_distance_pair": [ids[log.min_pair[0]], ids[log.min_pair[1]]] if found else None,
        "filter_active_steps": {str(rid): int(n) for rid, n in zip(ids, log.acting)},
        "infeasible_steps": int(log.infeasible.sum()),
    }


def communication_figures(scn: Scenario, traj: Trajectory) -> dict:
    """metrics.json's `communication`: the edges added and removed over the run, the least lambda2 of the
    recorded steps' graphs and when, how many of them were disconnected; with maintain and no [safety], what
    the connectivity filter did (with [safety] it is counted there)."""
    c = scn.communication
    out = {"range": c.range, "hysteresis": c.hysteresis, "maintain": c.maintain, **traj.graph.figures()}
    if c.maintain and scn.safety is None and traj.safety is not None:
        out["filter_active_steps"] = {str(rid): int(n) for rid, n in zip(scn.robot_ids, traj.safety.acting)}
        out["infeasible_steps"] = int(traj.safety.infeasible.sum())
    return out


def least_distance_series(traj: Trajectory, reach: float) -> np.ndarray:
    """The least centre distance between a robot of the team and another (in it, or stopped out of it) at each
    sample [m] (a cell list of `reach`;
    NaN where no two are within it)."""
    out = np.full(len(traj.t), np.nan)
    for k in range(len(traj.t)):
        among = None if traj.active is None else traj.active[k]
        d2 = team_near_pairs(traj.x[k], traj.y[k], reach, among)[2]
        if len(d2):
            out[k] = math.sqrt(float(d2.min()))
    return out


def rho_figures(scn: Scenario, traj: Trajectory) -> dict:
    """With adaptive sliding gains: each robot's rho1 and rho2 at the end and at their largest."""
    ids = scn.robot_ids
    last, peak = traj.rho[:, -1], np.nanmax(traj.rho, axis=1)
    return {"final": {str(r): [float(last[0, j]), float(last[1, j])] for j, r in enumerate(ids)},
            "max": {str(r): [float(peak[0, j]), float(peak[1, j])] for j, r in enumerate(ids)}}
