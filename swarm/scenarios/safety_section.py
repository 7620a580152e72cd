"""The `[safety]` section of a scenario: parsed and checked at the boundary, against the robots' starting poses
(swarm.safety has the filter itself; docs/safety.md the equations)."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from swarm.law import Limits
from swarm.safety import DEFAULT_GAIN, Safety, lookahead_points, near_pairs
from swarm.scenarios.model import SAFETY_FIELDS, RobotSpec, ScenarioError, number, positive


def parse_safety(t: dict, robots: tuple[RobotSpec, ...], limits: Limits, no_unknown) -> Safety:
    """A `[safety]` table -> Safety, checked against the limits and the robots' initial poses."""
    no_unknown(t, SAFETY_FIELDS, "safety")
    for key in ("radius", "sensing_range"):
        if key not in t:
            raise ScenarioError(f"safety.{key}: missing ([safety] needs radius and sensing_range, in m)")
    safety = Safety(  # an absent lookahead is the default's (Safety resolves it)
        radius=positive(t["radius"], "safety.radius"),
        sensing_range=positive(t["sensing_range"], "safety.sensing_range"),
        gain=positive(t.get("gain", DEFAULT_GAIN), "safety.gain"),
        lookahead=positive(t["lookahead"], "safety.lookahead") if "lookahead" in t else 0.0)
    least = safety.radius + 4.0 * safety.lookahead
    if safety.sensing_range <= least:
        raise ScenarioError(f"safety.sensing_range: {t['sensing_range']!r} m must be above radius + 4 lookahead = "
                            f"{least:g} m (a robot must be sensed before its look-ahead point can reach the barrier)")
    if "arena" in t:
        safety = replace(safety, arena=_arena(t["arena"], safety))
    if not math.isfinite(limits.v_max):
        raise ScenarioError("safety: needs limits.v_max (a robot's top speed bounds how far its neighbours may have "
                            "moved between two of their poses; set [limits] v_max in m/s)")
    check_start(safety, robots)
    return safety


def _arena(v: Any, safety: Safety) -> tuple[float, float, float, float]:
    if not isinstance(v, list) or len(v) != 4:
        raise ScenarioError(f"safety.arena: expected 4 numbers [xmin, xmax, ymin, ymax] in m, got {v!r}")
    xmin, xmax, ymin, ymax = (number(q, f"safety.arena[{k}]") for k, q in enumerate(v))
    room = 2.0 * safety.wall_margin
    if xmax - xmin <= room or ymax - ymin <= room:
        raise ScenarioError(f"safety.arena: {v!r} leaves no room: each side must be longer than radius + 2 lookahead "
                            f"= {room:g} m (xmin < xmax, ymin < ymax)")
    return xmin, xmax, ymin, ymax


def check_start(safety: Safety, robots: tuple[RobotSpec, ...]) -> None:
    """Every barrier holds at t = 0: centres at least `radius` apart, look-ahead points at least radius + 2
    lookahead apart, inside the arena. Raises naming the robots."""
    pose = np.array([r.initial for r in robots], dtype=np.float64).reshape(-1, 3).T
    x, y, theta = pose
    px, py = lookahead_points(x, y, np.cos(theta), np.sin(theta), safety.lookahead)
    i, j, d2 = near_pairs(x, y, safety.barrier)
    for a, b, dd in zip(i, j, d2):
        if a > b:
            continue
        ra, rb = robots[a].id, robots[b].id
        d = math.sqrt(dd)
        if d < safety.radius:
            raise ScenarioError(f"robots: robots {ra} and {rb} start {d:.4g} m apart centre to centre, closer than "
                                f"safety.radius = {safety.radius:g} m")
        dp = math.hypot(px[a] - px[b], py[a] - py[b])
        if dp < safety.barrier:
            raise ScenarioError(
                f"robots: robots {ra} and {rb} start with their look-ahead points {dp:.4g} m apart; the filter keeps "
                f"them at least radius + 2 lookahead = {safety.barrier:g} m apart (so that the centres stay radius "
                f"apart): start them further apart, or turn them away from each other")
    if safety.arena is None:
        return
    xmin, xmax, ymin, ymax = safety.arena
    for k, r in enumerate(robots):
        for what, qx, qy, m in (("centre", x[k], y[k], 0.5 * safety.radius),
                                ("look-ahead point", px[k], py[k], safety.wall_margin)):
            if not (xmin + m <= qx <= xmax - m and ymin + m <= qy <= ymax - m):
                raise ScenarioError(
                    f"robots: robot {r.id} starts with its {what} at ({qx:.4g}, {qy:.4g}) m, less than {m:g} m inside "
                    f"safety.arena = [{xmin:g}, {xmax:g}, {ymin:g}, {ymax:g}]")
