"""The distributed run's own figures, from the robots' end-of-run reports: memory, dropped and resent messages,
and in realtime the pace, late steps and the ages of the neighbour data the robots used.

Pure (numpy only): a report is anything with the fields of `swarm.wire.messages.Report`.
"""

from __future__ import annotations

import numpy as np

from swarm.safety import SafetyLog


def hist_quantile(hist: np.ndarray, bin_s: float, q: float) -> float:
    """The q-quantile [s] of a histogram of ages in bins of `bin_s`."""
    c = np.cumsum(hist)
    if c[-1] == 0:
        return 0.0
    return float(np.searchsorted(c, q * c[-1]) * bin_s)


def report_figures(reports: list, *, dropped_elsewhere: int = 0) -> dict:
    """What every run reports of its robots."""
    out = {
        "robot_pids": {str(r.robot_id): r.pid for r in reports},
        "max_robot_rss_mb": max(r.peak_rss_mb for r in reports),
        "dropped_messages": sum(r.dropped for r in reports) + dropped_elsewhere,
        "resent_messages": sum(r.pulls for r in reports),
    }
    if any(r.plant != "sim" for r in reports):
        out["plants"] = {str(r.robot_id): r.plant for r in reports}
        out["stale_pose_steps"] = {str(r.robot_id): r.stale_steps for r in reports if r.plant != "sim"}
    return out


def realtime_figures(reports: list, dt: float) -> dict:
    """A realtime run: its late steps, its pace (the slowest robot's simulated time over its wall time from its
    first tick: 1 = real time; a robot that falls behind its ticks catches up no faster than it can step) and the
    ages of the neighbour data used [ms]."""
    hist = np.sum([np.asarray(r.age_hist, dtype=np.int64) for r in reports], axis=0)
    bin_s = reports[0].age_bin_s
    total_steps = sum(r.steps for r in reports)
    late = sum(r.late_steps for r in reports)
    paces = [r.steps * dt / r.wall_seconds for r in reports if r.steps > 0 and r.wall_seconds > 0]
    return {
        "late_steps": late,
        "late_fraction": late / total_steps if total_steps else 0.0,
        "pace": min(paces) if paces else None,
        "neighbour_age_ms": {"median": hist_quantile(hist, bin_s, 0.5) * 1e3,
                             "p90": hist_quantile(hist, bin_s, 0.9) * 1e3,
                             "p99": hist_quantile(hist, bin_s, 0.99) * 1e3,
                             "max": float(np.flatnonzero(hist)[-1] * bin_s * 1e3) if hist.any() else 0.0},
        "stale_fraction": float(hist[1:].sum() / hist.sum()) if hist.sum() else 0.0,
        "recoveries": recoveries(reports, dt),
    }


def recoveries(reports: list, dt: float) -> list[dict]:
    """Each jump of a realtime robot to the wall clock (after a freeze, or its restart): the robot, the step its
    state was frozen at, the step it rejoined at, and how many steps behind the wall clock it was then."""
    out = [{"process": f"robot {r.robot_id}", "frozen_from_s": a * dt, "rejoined_at_s": b * dt,
            "steps_behind": b - a} for r in reports for a, b in r.rejoins]
    return sorted(out, key=lambda x: x["rejoined_at_s"])


def safety_log(reports: list, index_of: dict[int, int]) -> SafetyLog:
    """The run's safety filter as `swarm simulate` counts it, from what each robot saw of its own: the least
    distance any robot sensed (each pair is seen by both), and each robot's steps."""
    log = SafetyLog(len(index_of))
    for r in reports:
        s = r.safety or {}
        j = index_of[r.robot_id]
        log.acting[j] += s.get("acting", 0)
        log.infeasible[j] += s.get("infeasible", 0)
        d = s.get("min_distance")
        if d is not None and (d < log.min_distance or (d == log.min_distance and s["min_step"] < log.min_step)):
            other = index_of.get(s["min_with"], j)
            log.min_distance, log.min_step, log.min_pair = d, s["min_step"], (min(j, other), max(j, other))
    return log


def sensing_figures(reports: list, dt: float) -> dict:
    """What the robots' sensing did in a distributed run: robots first heard too late (lockstep: the run may then
    differ from simulate), and in realtime the poses dropped as too old and the oldest used [ms]."""
    safe = [r.safety or {} for r in reports]
    return {"sensing_misses": sum(s.get("misses", 0) for s in safe),
            "stale_poses": sum(s.get("stale", 0) for s in safe),
            "max_pose_age_ms": max((s.get("max_age_steps", 0) for s in safe), default=0) * dt * 1e3}
