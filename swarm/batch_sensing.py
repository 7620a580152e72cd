"""What the robots of variants side by side (swarm.batch) sense and hear, each variant's alone: with `[safety]`
the robots of its own variant within its sensing range (`BatchSensing`), with `[communication]` its own proximity
graph step by step (`BatchLinks`). Both find the pairs, distances and order, and make the comparisons, that
swarm.simulator finds and makes for the variant alone (every pair of a variant up to ALL_PAIRS_UP_TO robots, else
its cell list), so each variant's numbers are its run's alone, bit for bit (numpy only, no I/O)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm.communication import GraphLog, both_ways, formation_within, next_edges
from swarm.law import THETA, Neighbourhood, X, Y
from swarm.safety import (
    ALL_PAIRS_UP_TO,
    Safety,
    SafetyLog,
    Sensed,
    lookahead_points,
    near_pairs,
    sensed_arrays,
)
from swarm.scenarios import Scenario


@dataclass(frozen=True)
class SafetyColumns:
    """Variants' `[safety]` side by side (swarm.batch): every parameter one value per column (robot), read by the
    filter as Safety's own with the same arithmetic, element by element. `barrier` and `wall_margin` are each
    variant's own Safety's, repeated (so their bits are that variant's); the walls are all there or all absent."""

    radius: np.ndarray
    sensing_range: np.ndarray
    gain: np.ndarray
    lookahead: np.ndarray
    barrier: np.ndarray
    wall_margin: np.ndarray
    xmin: np.ndarray | None = None
    xmax: np.ndarray | None = None
    ymin: np.ndarray | None = None
    ymax: np.ndarray | None = None
    keep: np.ndarray | float = 0.0

    @classmethod
    def of(cls, safeties: list[Safety], m: int) -> SafetyColumns:
        """m columns for each variant's Safety, in order (their arenas all given or all None)."""
        def col(values):
            return np.repeat(np.asarray(values, dtype=np.float64), m)

        walls = {} if safeties[0].arena is None else {
            name: col([s.arena[q] for s in safeties]) for q, name in enumerate(("xmin", "xmax", "ymin", "ymax"))}
        return cls(*(col([getattr(s, name) for s in safeties]) for name in
                     ("radius", "sensing_range", "gain", "lookahead", "barrier", "wall_margin")), **walls,
                   keep=col([s.keep for s in safeties]))

    @property
    def arena(self):
        return None if self.xmin is None else (self.xmin, self.xmax, self.ymin, self.ymax)


def _pairs(m: int, b: int, upper: bool):
    """Every ordered pair of robots (i != j; i < j if `upper`) of each of b variants of m robots, in near_pairs'
    order (rows i, then j), variant after variant; None past ALL_PAIRS_UP_TO robots (the cell list then)."""
    if m > ALL_PAIRS_UP_TO:
        return None, None
    i, j = np.nonzero(np.triu(np.ones((m, m), dtype=bool), 1) if upper else ~np.eye(m, dtype=bool))
    offset = (np.arange(b) * m)[:, None]
    return (i + offset).ravel(), (j + offset).ravel()


def _near(x, y, m: int, reach: list[float], reach2: np.ndarray, pairs, upper: bool):
    """(i, j, d2) of every variant's pairs within its reach, sorted by i then j."""
    i, j = pairs
    if i is not None:
        dx, dy = x[i] - x[j], y[i] - y[j]
        d2 = dx * dx + dy * dy
        keep = d2 <= reach2[i]
        return i[keep], j[keep], d2[keep]
    parts = []
    for v, r in enumerate(reach):
        i, j, d2 = near_pairs(x[v * m:(v + 1) * m], y[v * m:(v + 1) * m], r, upper=upper)
        parts.append((i + v * m, j + v * m, d2))
    return tuple(np.concatenate(p) for p in zip(*parts))


class BatchSensing:
    """What the robots of variants side by side sense with [safety]: the robots of their own variant within its
    sensing range, the same pairs, distances and order as `swarm.simulator.sense` finds for the variant alone
    (every pair of a variant up to ALL_PAIRS_UP_TO robots, else its cell list); each variant's SafetyLog."""

    def __init__(self, scns: list[Scenario]):
        self.m, self.b = m, b = len(scns[0].robots), len(scns)
        self.reach = [s.safety.sensing_range for s in scns]
        self.reach2 = np.repeat(np.array([r * r for r in self.reach]), m)
        self.logs = [SafetyLog(m) for _ in scns]
        self.pairs = _pairs(m, b, upper=False)

    def near(self, x: np.ndarray, y: np.ndarray):
        """(i, j, d2) of every variant's pairs within its range, sorted by i then j (variant by variant)."""
        return _near(x, y, self.m, self.reach, self.reach2, self.pairs, upper=False)

    def sense(self, step: int, x: np.ndarray, y: np.ndarray, px: np.ndarray, py: np.ndarray) -> Sensed:
        """The look-ahead points each robot senses at `step` (its variant's least distance logged)."""
        i, j, d2 = self.near(x, y)
        if len(d2):  # each variant's least distance: looked into where it may have gone down
            m = self.m
            starts = np.flatnonzero(np.r_[True, (i[1:] // m) != (i[:-1] // m)])
            ends = np.r_[starts[1:], len(i)]
            for lo, hi, least in zip(starts, ends, np.minimum.reduceat(d2, starts)):
                v = int(i[lo]) // m
                if math.sqrt(float(least)) < self.logs[v].min_distance:
                    self.logs[v].near(step, i[lo:hi] - v * m, j[lo:hi] - v * m, d2[lo:hi])
        return sensed_arrays(len(x), i, j, px, py)


class BatchLinks:
    """[communication] of variants side by side: each variant's edges of each step (i < j, over the batch's
    columns, sorted), decided by `swarm.communication.Links`' rule from the same pairs and squared distances;
    each variant's edges added and removed, its GraphLog, and with maintain its kept edges."""

    def __init__(self, scns: list[Scenario]):
        self.m, self.b = m, b = len(scns[0].robots), len(scns)
        comms = [s.communication for s in scns]
        self.n = m * b
        self.reach = [c.range for c in comms]
        self.reach2 = np.repeat(np.array([r * r for r in self.reach]), m)  # near_pairs' reach * reach
        self.appear_d2 = np.repeat(np.array([c.appear_d2 for c in comms]), m)
        self.range_d2 = np.repeat(np.array([c.range_d2 for c in comms]), m)
        self.maintain = comms[0].maintain  # a batch's are all on or all off (swarm.batch.batch_key)
        self.weights = [c.weight for c in comms]
        self.weight = np.repeat(np.array(self.weights), m)
        self.ox = np.concatenate([s.offsets[0] for s in scns])
        self.oy = np.concatenate([s.offsets[1] for s in scns])
        self.pairs = _pairs(m, b, upper=True)
        self.i = self.j = np.zeros(0, dtype=np.int64)
        self.added, self.removed = np.zeros(b, dtype=np.int64), np.zeros(b, dtype=np.int64)
        self.logs = [GraphLog() for _ in scns]

    def update(self, x: np.ndarray, y: np.ndarray) -> bool:
        """The edges of a step from its poses and the edges of the step before; whether any variant's changed."""
        i, j, d2 = _near(x, y, self.m, self.reach, self.reach2, self.pairs, upper=True)
        decided = next_edges(i, j, d2, self.i, self.j, self.n, self.appear_d2[i], self.range_d2[i])
        if decided is None:
            return False
        on, was = decided
        count = np.bincount
        kept = count(i[on][was[on]] // self.m, minlength=self.b)
        self.added += count(i[on] // self.m, minlength=self.b) - kept
        self.removed += count(self.i // self.m, minlength=self.b) - kept
        self.i, self.j = i[on], j[on]
        return True

    def neighbourhood(self) -> Neighbourhood:
        """The batch's graph: each variant's edges with its weight (a block each, in its summing order)."""
        return Neighbourhood.from_edges(self.n, self.i, self.j, self.weight[self.i])

    def _variant(self, v: int) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = np.searchsorted(self.i, [v * self.m, (v + 1) * self.m])
        return self.i[lo:hi] - v * self.m, self.j[lo:hi] - v * self.m

    def record(self, t: float) -> None:
        """Every variant's graph at a recorded step."""
        for v, log in enumerate(self.logs):
            log.record(t, self.m, *self._variant(v), self.weights[v])

    def kept(self) -> tuple[np.ndarray, np.ndarray]:
        """The edges maintenance keeps (swarm.communication.Links.kept, per variant's own distance)."""
        i, j = self.i, self.j
        keep = formation_within(self.ox[i] - self.ox[j], self.oy[i] - self.oy[j], self.appear_d2[i])
        return i[keep], j[keep]

    def log_of(self, v: int) -> GraphLog:
        """Variant v's GraphLog, as its run alone keeps it."""
        log = self.logs[v]
        log.added, log.removed = int(self.added[v]), int(self.removed[v])
        return log


def batch_sensed(step: int, state: np.ndarray, safety: SafetyColumns, sensing: BatchSensing | None,
                 links: BatchLinks | None) -> Sensed:
    """What every robot's filter senses at a step, as swarm.simulator.sense gives it for its variant alone: with
    [safety] the look-ahead points of its variant's robots within range; with [communication] maintain, those at
    the other end of its kept edges."""
    x, y, theta = state[X], state[Y], state[THETA]
    n = len(x)
    px, py = lookahead_points(x, y, np.cos(theta), np.sin(theta), safety.lookahead)
    if sensing is not None:
        sensed = sensing.sense(step, x, y, px, py)
    else:
        sensed = Sensed.empty(n)
    if links is not None and links.maintain:
        kept = sensed_arrays(n, *both_ways(*links.kept()), px, py)
        sensed.keep_points(kept)
    return sensed
