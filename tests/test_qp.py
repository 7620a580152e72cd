"""The safety filter's QP in its two forms: on arrays (a row per robot, swarm.qp.nearest_feasible) and on one
robot's floats (nearest_one, what a robot process and a small swarm's simulator use). They must give the same
bits, or a robot process would no longer equal the simulator; and a small swarm filtered a robot at a time must
give the bits of the arrays."""

from __future__ import annotations

import math

import numpy as np
import pytest

import swarm.safety as safety_module
from swarm.qp import essential, essential_one, nearest_feasible, nearest_one
from swarm.safety import Safety, filter_commands, lookahead_points, near_pairs, sensed_arrays

BOX_V, BOX_W = 0.3, 0.5


def random_rows(rng, r: int):
    """One robot's rows: the actuator box, then r - 4 random half-planes, some of them parallel copies, some of
    them zero (a barrier whose gradient vanishes), some padding."""
    g1, g2 = rng.normal(size=r), rng.normal(size=r)
    b = rng.normal(size=r) * rng.choice([0.05, 0.3, 1.0])
    g1[:4], g2[:4], b[:4] = [-1.0, 1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 1.0], [-BOX_V, -BOX_V, -BOX_W, -BOX_W]
    if r > 5 and rng.random() < 0.3:  # a line parallel to another: no vertex
        g1[5], g2[5], b[5] = 2.0 * g1[4], 2.0 * g2[4], 2.0 * b[4] + rng.choice([0.0, 0.1])
    if r > 6 and rng.random() < 0.2:
        g1[6] = g2[6] = 0.0
    real = rng.random(r) < 0.85
    real[:4] = True
    return np.where(real, g1, 0.0), np.where(real, g2, 0.0), np.where(real, b, -1.0), real


def test_one_robots_qp_on_floats_gives_the_arrays_bits():
    """20,000 random robots (z0 anywhere, most of them outside their polygon, some polygons empty): the same
    (z1, z2) bit for bit and the same feasibility from nearest_one as from nearest_feasible's row."""
    rng = np.random.default_rng(7)
    paths = {"projection": 0, "vertex": 0, "infeasible": 0}
    for _ in range(20_000):
        g1, g2, b, real = random_rows(rng, int(rng.integers(4, 14)))
        z01, z02 = rng.normal(scale=0.4, size=2)
        a1, a2, ok = nearest_feasible(*essential(g1[None], g2[None], b[None], real[None], BOX_V, BOX_W),
                                      np.array([z01]), np.array([z02]))
        rows = [(p, q, c) for p, q, c, keep in zip(g1.tolist(), g2.tolist(), b.tolist(), real.tolist()) if keep]
        o1, o2, one_ok = nearest_one(essential_one(rows, BOX_V, BOX_W, 4), float(z01), float(z02))
        assert one_ok == bool(ok[0])
        if one_ok:
            assert (o1, o2) == (a1[0], a2[0])
            d = [(c - p * o1 - q * o2) for p, q, c in rows]
            paths["projection" if sum(abs(x) < 1e-12 for x in d) == 1 else "vertex"] += 1
        else:
            paths["infeasible"] += 1
    assert min(paths.values()) > 200, paths  # every way out is exercised


def test_a_nan_command_is_infeasible_on_floats_as_on_arrays():
    rows = [(-1.0, 0.0, -BOX_V), (1.0, 0.0, -BOX_V), (0.0, -1.0, -BOX_W), (0.0, 1.0, -BOX_W), (1.0, 1.0, 0.1)]
    assert nearest_one(rows, math.nan, 0.0)[2] is False
    g = [np.array([[r[q] for r in rows]]) for q in range(3)]
    assert not nearest_feasible(*g, np.ones((1, 5), dtype=bool), np.array([math.nan]), np.array([0.0]))[2][0]


@pytest.mark.parametrize("keep", [0.0, 0.9])
def test_a_small_swarm_filtered_a_robot_at_a_time_gives_the_arrays_bits(monkeypatch, keep):
    """Ten robots (at most FLOATS_UP_TO: filtered one by one on floats), in crowded random poses, with walls
    and, with `keep`, kept edges: the same commands and the same acting / infeasible flags as the array path."""
    safety = Safety(radius=0.3, sensing_range=0.8, gain=2.0, lookahead=0.075, arena=(-1.0, 1.0, -1.0, 1.0),
                    keep=keep)
    rng = np.random.default_rng(13)
    acted = 0
    for _ in range(200):
        n = 10
        x, y = rng.uniform(-1.0, 1.0, n), rng.uniform(-1.0, 1.0, n)
        theta = rng.uniform(-math.pi, math.pi, n)
        v, omega = rng.uniform(-0.22, 0.22, n), rng.uniform(-2.84, 2.84, n)
        c, s = np.cos(theta), np.sin(theta)
        px, py = lookahead_points(x, y, c, s, safety.lookahead)
        i, j, _ = near_pairs(x, y, safety.sensing_range)
        runs = []
        for each in (16, 0):
            monkeypatch.setattr(safety_module, "FLOATS_UP_TO", each)
            sensed = sensed_arrays(n, i, j, px, py)
            if keep:
                ki, kj, _ = near_pairs(x, y, 0.7)
                sensed.keep_points(sensed_arrays(n, ki, kj, px, py))
            runs.append((*filter_commands(np, safety, 0.22, 2.84, x, y, c, s, v, omega, sensed), sensed.acting,
                         sensed.infeasible))
        for a, b in zip(*runs):
            assert np.array_equal(a, b)
        acted += int(runs[0][2].sum())
    assert acted > 500  # the filter acted on many of the 2,000 robot-steps
