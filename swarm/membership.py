"""Who is in the team when (numpy and the standard library only): robots that leave and join.

Theorem 2 lets the communication graph switch as long as each graph is connected. A team that loses or gains
members is a switching graph too, over the robots present: an inactive robot takes no part (no edges, no
messages, its whole state frozen where it left), and the graph in use is restricted to the active robots.

Two things change with the team, the same way in the simulator and in every robot process:

* the pattern: the paper's centroid claim (6)-(7) needs the offsets of the robots present to sum to zero, so from
  every membership change each active robot's offset is the scenario's minus the mean over the active robots
  (`shift`);
* the estimator start of a robot that joins (any time after t = 0): its estimates (zeta1, zhat1, zhat2, the
  uhat1 its first message carries, zhat3) start at the mean of those of its neighbours that were already active
  the step before (`seed`), added in the order the law sums them. They are what the consensus estimators
  converge to, so the joiner starts in agreement with the team instead of at 0 (zhat1 = 0 against
  theta0 = omega0 t: a transient of many radians). With no such neighbour it starts at 0, as at t = 0.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

SEEDED_ROWS = 5  # swarm.law rows ZETA1 .. ZHAT3: the estimates a joiner takes from its neighbours


@dataclass(frozen=True)
class Membership:
    """Each robot's active intervals in steps, [start, end), in file order; `steps` is the run's length."""

    intervals: tuple[tuple[tuple[int, int], ...], ...]
    steps: int

    @classmethod
    def always(cls, robots: int, steps: int) -> Membership:
        return cls(tuple(((0, steps),) for _ in range(robots)), steps)

    @property
    def m(self) -> int:
        return len(self.intervals)

    def active_at(self, step: int) -> tuple[bool, ...]:
        """Who is active at `step` (the final sample, at step `steps`, shows the team of the last step)."""
        step = min(step, self.steps - 1)
        return tuple(any(a <= step < b for a, b in iv) for iv in self.intervals)

    def change_steps(self) -> list[int]:
        """Steps > 0 at which the active set changes (joins and leaves), sorted."""
        out = {s for iv in self.intervals for ab in iv for s in ab if 0 < s < self.steps}
        return sorted(out)

    def next_change(self, step: int) -> int | None:
        changes = self.change_steps()
        i = bisect.bisect_right(changes, step)
        return changes[i] if i < len(changes) else None

    def last_change(self) -> int:
        """The last step at which the active set changed (0 if it never does)."""
        changes = self.change_steps()
        return changes[-1] if changes else 0

    def mask(self, steps: np.ndarray) -> np.ndarray:
        """(len(steps), m) bool: who is active at each of `steps`."""
        steps = np.minimum(np.asarray(steps), self.steps - 1)
        out = np.zeros((len(steps), self.m), dtype=bool)
        for j, iv in enumerate(self.intervals):
            for a, b in iv:
                out[:, j] |= (steps >= a) & (steps < b)
        return out

    @property
    def always_all(self) -> bool:
        return all(iv == ((0, self.steps),) for iv in self.intervals)


def shift(offsets: np.ndarray, active) -> tuple[float, float]:
    """The vector subtracted from every active robot's offset so that those of the active robots sum to zero:
    their mean. `offsets` (2, m) as the scenario centres them (their mean over all robots is 0)."""
    a = np.asarray(active, dtype=bool)
    if a.all() or not a.any():
        return 0.0, 0.0
    cx, cy = (float(v) for v in offsets[:, a].mean(axis=1))
    return cx, cy


def shifted_offsets(offsets: np.ndarray, active) -> np.ndarray:
    """(2, m): the offsets in use with this active set."""
    cx, cy = shift(offsets, active)
    return np.stack([offsets[0] - cx, offsets[1] - cy])


def seed_sources(neighbours, was_active, active) -> dict[int, list[int]]:
    """For each robot joining at a step (active now, not the step before): the neighbours it takes its estimates
    from, in summing order. Joiners are seeded in layers, outwards from the team: a joiner takes from its
    neighbours that were already active, or that joined in an earlier layer (whose estimates are seeded by
    then), so a chain of robots joining together is seeded end to end instead of the far ones starting at 0.
    `neighbours(j)` gives robot j's neighbour indices in summing order. A joiner with no such neighbour (a new
    component of joiners only) starts at 0."""
    joiners = [j for j, (a, w) in enumerate(zip(active, was_active)) if a and not w]
    ready = {j for j, w in enumerate(was_active) if w and active[j]}
    out: dict[int, list[int]] = {}
    while True:
        layer = {j: [i for i in neighbours(j) if i in ready] for j in joiners if j not in out}
        layer = {j: src for j, src in layer.items() if src}
        if not layer:
            break
        out.update(layer)
        ready |= set(layer)
    for j in joiners:
        out.setdefault(j, [])
    return out


def seed(neighbour_values) -> list[float]:
    """A joiner's estimates: the mean of its established neighbours' rows 0..SEEDED_ROWS-1, added left to right in
    the order given (the order the law sums them; each item a sequence of at least SEEDED_ROWS values), or zeros
    with no neighbour. The simulator and a robot process both call it on Python floats: the same bits."""
    acc = [0.0] * SEEDED_ROWS
    n = 0
    for values in neighbour_values:
        n += 1
        for q in range(SEEDED_ROWS):
            acc[q] += float(values[q])
    return [v / n for v in acc] if n else acc
