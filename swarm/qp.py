"""The safety filter's quadratic program in the plane (numpy only, no I/O): the least change to a command
z0 = (v, l omega) that keeps every half-plane g1 z1 + g2 z2 >= b, solved exactly by enumeration.

The optimum of a strictly convex quadratic over a polygon in the plane is z0, the projection of z0 on one
constraint's line, or a vertex where two lines cross; the nearest feasible candidate is taken (the first of them
in a fixed order on a tie). Rows come as (n, R) arrays, a robot per row, padded (0 >= -1, never a candidate); every
operation is element by element, so one robot's row gives the bits it gives among many (swarm.safety's callers).
`nearest_one` is the same QP for one robot on Python floats (the same operations, the same choice): numpy's cost
per call is most of the time on a few rows, so a robot process, and a simulator with few robots, use it.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

FEASIBLE_TOL = 1e-9  # a candidate breaking a half-plane by less than this (relative) still counts as on it
PARALLEL_TOL = 1e-12  # two constraint lines this close to parallel (relative |det|) do not give a vertex
BROADCAST_MAX = 1 << 20  # the QP checks every candidate against every row at once up to this many (robot, row,
# candidate) triples (8 MB a float array), a row at a time beyond


def bounded(omega_max) -> bool:
    """Whether omega is limited: a float, or a column per robot (a batch's are all limited or none)."""
    return bool(np.isfinite(omega_max).all()) if isinstance(omega_max, np.ndarray) else omega_max < math.inf


def column(value):
    """A per-robot parameter against (n, R) rows: a scalar as it is, an array (n,) as a column (n, 1)."""
    return value[:, None] if isinstance(value, np.ndarray) else value


def of(value, rows):
    """A per-robot parameter at robots `rows`: a scalar as it is."""
    return value[rows] if isinstance(value, np.ndarray) else value


def holds(g1, g2, b, z1, z2):
    """Whether z = (z1, z2) keeps the half-plane (to FEASIBLE_TOL), element by element."""
    return g1 * z1 + g2 * z2 - b >= -FEASIBLE_TOL * (1.0 + abs(b))


def essential(g1, g2, b, real, box_v: float, box_w: float):
    """The rows that can bind: a barrier kept at every corner of the actuator box holds wherever the box does, so
    it becomes padding (0 >= -1, never a candidate), and a column that is padding for every robot goes; the others
    keep their order (so does every robot's choice among its candidates)."""
    keep = real & ~(-np.abs(g1) * column(box_v) - np.abs(g2) * column(box_w) - b >= 0.0)
    keep[:, :4 if bounded(box_w) else 2] = True  # the box itself
    used = keep.any(axis=0)
    if not used.all():  # a column no robot keeps goes (the others keep their order)
        g1, g2, b, keep = g1[:, used], g2[:, used], b[:, used], keep[:, used]
    return np.where(keep, g1, 0.0), np.where(keep, g2, 0.0), np.where(keep, b, -1.0), keep


@lru_cache(maxsize=128)
def _row_pairs(r: int) -> tuple[np.ndarray, np.ndarray]:
    """Every pair of r rows (a < b), in lexicographic order: made once per r (read only)."""
    pairs = np.triu_indices(r, 1)
    for a in pairs:
        a.flags.writeable = False
    return pairs


def holds_each(g1, g2, b, floor, z1, z2):
    """(n, C): whether each candidate z = (z1, z2) (n, C) keeps every row (n, R) of its robot; `floor` the rows'
    tolerance, -FEASIBLE_TOL (1 + |b|): `holds`' comparison, row against candidate."""
    n, r = g1.shape
    if n * r * z1.shape[1] <= BROADCAST_MAX:  # every row against every candidate at once
        return np.all(g1[:, :, None] * z1[:, None, :] + g2[:, :, None] * z2[:, None, :] - b[:, :, None]
                      >= floor[:, :, None], axis=1)
    ok = np.ones(z1.shape, dtype=bool)  # a row at a time: memory n x candidates, not n x rows x candidates
    for q in range(r):
        ok &= g1[:, q:q + 1] * z1 + g2[:, q:q + 1] * z2 - b[:, q:q + 1] >= floor[:, q:q + 1]
    return ok


def nearest_feasible(g1, g2, b, real, z01, z02):
    """The QP by enumeration over (n, R) rows: (z1, z2, feasible) of the nearest feasible candidate. A robot for
    which the projection of z0 on a row it breaks keeps every other row takes the nearest such (it is the optimum:
    no point nearer z0 keeps that row), and needs no vertex; the others enumerate every candidate. A command that
    is not finite (a diverged law) has no feasible candidate."""
    n, r = g1.shape
    viol = b - (g1 * z01[:, None] + g2 * z02[:, None])
    norm2 = g1 * g1 + g2 * g2
    ok1 = real & (norm2 > 0.0)
    t = np.where(ok1, viol / np.where(ok1, norm2, 1.0), 0.0)
    c1 = [z01[:, None] + t * g1, z02[:, None] + t * g2]
    floor = -FEASIBLE_TOL * (1.0 + np.abs(b))
    ok1 &= holds_each(g1, g2, b, floor, *c1)
    d1, d2 = c1[0] - z01[:, None], c1[1] - z02[:, None]
    dist1 = np.where(ok1, d1 * d1 + d2 * d2, np.inf)
    rows = np.arange(n)
    near = np.argmin(np.where(viol > 0.0, dist1, np.inf), axis=1)
    projected = ok1[rows, near] & (viol[rows, near] > 0.0)
    z1, z2 = c1[0][rows, near], c1[1][rows, near]
    if projected.all():
        return z1, z2, projected
    ia, ib = _row_pairs(r)  # every pair of rows, in lexicographic order
    at = np.stack((g1, g2, b, norm2))
    (g1a, g2a, ba, na), (g1b, g2b, bb, nb) = at[:, :, ia], at[:, :, ib]
    det = g1a * g2b - g2a * g1b
    ok2 = real[:, ia] & real[:, ib] & (np.abs(det) > PARALLEL_TOL * np.sqrt(na * nb))
    safe_det = np.where(ok2, det, 1.0)
    c2 = [(ba * g2b - bb * g2a) / safe_det, (g1a * bb - g1b * ba) / safe_det]
    ok2 &= holds_each(g1, g2, b, floor, *c2)
    d1, d2 = c2[0] - z01[:, None], c2[1] - z02[:, None]
    dist = np.concatenate([dist1, np.where(ok2, d1 * d1 + d2 * d2, np.inf)], axis=1)
    best = np.argmin(dist, axis=1)  # the first nearest: the same choice whatever padding follows
    feasible = np.concatenate([ok1, ok2], axis=1)[rows, best]
    w1, w2 = np.concatenate([c1[0], c2[0]], axis=1), np.concatenate([c1[1], c2[1]], axis=1)
    finite = np.isfinite(z01) & np.isfinite(z02)  # a diverged command: every distance NaN, argmin's first
    return (np.where(projected, z1, w1[rows, best]), np.where(projected, z2, w2[rows, best]),
            projected | (feasible & finite))


def essential_one(rows, box_v: float, box_w: float, box: int) -> list:
    """`essential` for one robot's rows [(g1, g2, b), ...], the first `box` of them the actuator box: the rows
    that can bind, in their order (a row left out is never a candidate and every finite candidate keeps it, so the
    choice among the others is the same)."""
    return [(g1, g2, b) for q, (g1, g2, b) in enumerate(rows)
            if q < box or not -abs(g1) * box_v - abs(g2) * box_w - b >= 0.0]


def nearest_one(rows, z01: float, z02: float) -> tuple[float, float, bool]:
    """`nearest_feasible` for one robot, on Python floats: the same operations in the same order on each element
    (IEEE arithmetic gives the same bits) and the same choice (numpy's argmin: the first least), without an array.
    `rows`: what `essential_one` keeps, the actuator box first (so a feasible candidate is finite). A candidate's
    rows are checked only if it is nearer than the best found so far (the choice is the same, the work less). A
    robot process filters its own command with it; the simulator too while few robots need the QP
    (tests/test_qp.py holds it equal to `nearest_feasible` bit for bit)."""
    if not (math.isfinite(z01) and math.isfinite(z02)):  # a diverged command: no candidate is nearest
        return z01, z02, False
    checks = [(g1, g2, b, -FEASIBLE_TOL * (1.0 + abs(b))) for g1, g2, b in rows]

    def keeps(z1, z2):
        for g1, g2, b, floor in checks:
            if not g1 * z1 + g2 * z2 - b >= floor:
                return False
        return True

    proj = []  # (dist, row, z1, z2, broken) of the projection of z0 on each line, in row order (broken: z0 breaks it)
    for q, (g1, g2, b) in enumerate(rows):
        norm2 = g1 * g1 + g2 * g2
        if norm2 > 0.0:
            viol = b - (g1 * z01 + g2 * z02)
            t = viol / norm2
            z1, z2 = z01 + t * g1, z02 + t * g2
            d1, d2 = z1 - z01, z2 - z02
            dist = d1 * d1 + d2 * d2
            if dist == dist:  # NaN: not a candidate (it keeps no row), nor a key to sort on
                proj.append((dist, q, z1, z2, viol > 0.0))
    for _, _, z1, z2, broken in sorted(proj):  # the nearest feasible projection on a line z0 breaks, if any
        if broken and keeps(z1, z2):
            return z1, z2, True
    best = None, math.inf  # else the first nearest feasible candidate: projections, then vertices
    for dist, _, z1, z2, broken in proj:
        if dist < best[1] and not broken and keeps(z1, z2):
            best = (z1, z2), dist
    for a, (g1a, g2a, ba) in enumerate(rows):
        na = g1a * g1a + g2a * g2a
        for g1b, g2b, bb in rows[a + 1:]:
            det = g1a * g2b - g2a * g1b
            if abs(det) > PARALLEL_TOL * math.sqrt(na * (g1b * g1b + g2b * g2b)):
                z1, z2 = (ba * g2b - bb * g2a) / det, (g1a * bb - g1b * ba) / det
                d1, d2 = z1 - z01, z2 - z02
                dist = d1 * d1 + d2 * d2
                if dist < best[1] and keeps(z1, z2):
                    best = (z1, z2), dist
    if best[0] is None:
        return z01, z02, False
    return best[0][0], best[0][1], True
