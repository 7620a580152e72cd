"""Large valid scenarios for scale work: a ring lattice, a random centred pattern, a few informed robots."""

from __future__ import annotations

import numpy as np

from swarm.graph import ring_lattice

DENSE_SPACING_M = 1.0  # --safety: the grid the pattern and the starts are drawn on
DENSE_JITTER_M = 0.12  # ... each point moved by up to this along x and y
DENSE_SAFETY = {"radius": 0.3, "sensing_range": 0.8}  # Burger-sized robots (lookahead: radius / 4)
DENSE_LIMITS = {"v_max": 1.0, "omega_max": 4.0}
DENSE_REFERENCE = {"v0": 0.3, "omega0": 0.05, "initial": [0.0, 0.0, 0.0]}


def generate_scenario_data(
    n_robots: int, *, seed: int = 0, duration_s: float = 2.0, dt_s: float = 0.001, informed_count: int = 3,
    record_interval_s: float | None = None,
) -> dict:
    """A scenario document (the dict a TOML file parses to) with `n_robots` robots.

    Pattern: uniform in a disk of radius 2 sqrt(n) m, centred. Start: each robot 1-3 m from its vertex around the
    reference's start, heading off by up to 1 rad. Graph: ring lattice of degree 4 (connected, sparse). Informed:
    `informed_count` robots spread evenly over the ring, a_j = 2. Reference and gains: the paper's. Sampled every
    `record_interval_s` (default: every 10 ms, or every step if dt is longer).
    """
    rng = np.random.default_rng(seed)
    n = n_robots
    radius = 2.0 * np.sqrt(n)
    r = radius * np.sqrt(rng.uniform(0.0, 1.0, n))
    phi = rng.uniform(0.0, 2 * np.pi, n)
    offsets = np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)
    offsets -= offsets.mean(axis=0)
    start = np.array([0.0, -12.0])
    dist = rng.uniform(1.0, 3.0, n)
    bearing = rng.uniform(0.0, 2 * np.pi, n)
    pos = start + offsets + np.stack([dist * np.cos(bearing), dist * np.sin(bearing)], axis=1)
    heading = rng.uniform(-1.0, 1.0, n)
    informed = set(np.linspace(0, n, num=min(informed_count, n), endpoint=False).astype(int).tolist())
    robots = []
    for k in range(n):
        robot = {
            "id": k + 1,
            "offset": [float(offsets[k, 0]), float(offsets[k, 1])],
            "initial": [float(pos[k, 0]), float(pos[k, 1]), float(heading[k])],
        }
        if k in informed:
            robot["informed"] = 2.0
        robots.append(robot)
    edges = ring_lattice(n, 2) + 1
    doc = {
        "name": f"generated-{n}",
        "duration": duration_s,
        "dt": dt_s,
        "record_interval": max(dt_s, 0.01) if record_interval_s is None else record_interval_s,
        "gains": {},
        "reference": {"v0": 6.0, "omega0": 0.5, "initial": [0.0, -12.0, 0.0]},
        "robots": robots,
        "topology": {"weight": 2.0, "graphs": {"ring": edges.tolist()}},
    }
    return doc


def dense_scenario_data(n_robots: int, *, seed: int = 0, duration_s: float = 2.0, dt_s: float = 0.01,
                        record_interval_s: float | None = None) -> dict:
    """A crowd that needs the safety filter: the pattern on a jittered grid DENSE_SPACING_M apart, centred; each
    robot starts at the grid point of another robot of its 4 x 4 block (so paths cross everywhere, and no two
    start closer than the filter allows), heading anywhere. `[safety]` for Burger-sized robots, limits and a slow
    reference to match, the ring lattice of `generate_scenario_data`."""
    rng = np.random.default_rng(seed)
    n = n_robots
    side = int(np.ceil(np.sqrt(n)))
    gx, gy = np.meshgrid(np.arange(side), np.arange(side))
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)[:n] * DENSE_SPACING_M
    pattern = grid + rng.uniform(-DENSE_JITTER_M, DENSE_JITTER_M, (n, 2))
    pattern -= pattern.mean(axis=0)
    block = (grid // (4 * DENSE_SPACING_M)).astype(np.int64)
    key = block[:, 0] * (side + 1) + block[:, 1]
    order = np.arange(n)
    for b in np.unique(key):  # shuffle the starts within each block
        members = np.flatnonzero(key == b)
        order[members] = rng.permutation(members)
    start = pattern[order] + np.array(DENSE_REFERENCE["initial"][:2])
    heading = rng.uniform(-np.pi, np.pi, n)
    doc = generate_scenario_data(n, seed=seed, duration_s=duration_s, dt_s=dt_s,
                                 record_interval_s=record_interval_s)
    doc["name"] = f"generated-dense-{n}"
    for k, robot in enumerate(doc["robots"]):
        robot["offset"] = [float(pattern[k, 0]), float(pattern[k, 1])]
        robot["initial"] = [float(start[k, 0]), float(start[k, 1]), float(heading[k])]
    doc.update(reference=dict(DENSE_REFERENCE), limits=dict(DENSE_LIMITS), safety=dict(DENSE_SAFETY),
               gains={"boundary_layer": 0.05})
    return doc
