"""Range-limited communication: the graph of a step is the proximity graph of that step's poses, with hysteresis,
and what connectivity maintenance keeps (numpy and the standard library only, no I/O).

An edge between robots i and j is decided from one number both ends compute alike: d2 = dx * dx + dy * dy with
dx = x_i - x_j, dy = y_i - y_j of their step-k poses (negation is exact, so j gets the same bits from x_j - x_i).
It appears when d2 <= (range - hysteresis)^2 and stays while d2 <= range^2 (`linked`): the hysteresis state is
the edge set of the step before. The simulator decides every pair at once through a cell list (`Links`); a robot
process decides its own pairs from what it senses on the pose cells (agents.robot.sensing), with this module's
`linked` on floats; both give the same edges.

With `maintain`, the safety filter (swarm.safety) keeps the look-ahead points of the ends of every *kept* edge
within `keep` = range - hysteresis / 2 (a barrier row per kept edge, docs/communication.md): the current edges
whose two robots are also neighbours in the formation (their pattern offsets within range - hysteresis). Those
hold the formation's own graph, so keeping them never fights convergence, and the scenario checks at load that
they connect the robots at t = 0; a kept edge never breaks, so the graph stays connected.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from swarm.graph import components
from swarm.safety import DEFAULT_GAIN, near_pairs

DEFAULT_COMM_WEIGHT = 1.0  # b_ji of every edge of a proximity graph
LOOKAHEAD_OF_HYSTERESIS = 0.125  # maintain without [safety]: the look-ahead l = this x hysteresis
LAMBDA2_MAX_ROBOTS = 400  # lambda2 by a dense eigenvalue solve up to this many robots; beyond, connectivity only


@dataclass(frozen=True)
class Communication:
    """A scenario's `[communication]`: the `range` [m] (centre to centre) within which two robots hear each other,
    the `hysteresis` [m] (an edge appears at range - hysteresis, goes beyond range), whether the safety filter
    `maintain`s connectivity, the edges' weight b_ji, and (with maintain) the barrier's `lookahead` [m] and `gain`
    [1/s] ([safety]'s when the scenario has one)."""

    range: float
    hysteresis: float = 0.0
    maintain: bool = False
    weight: float = DEFAULT_COMM_WEIGHT
    lookahead: float = 0.0
    gain: float = DEFAULT_GAIN

    @property
    def appear(self) -> float:
        """The centre distance within which an edge appears [m]."""
        return self.range - self.hysteresis

    @property
    def appear_d2(self) -> float:
        return self.appear * self.appear

    @property
    def range_d2(self) -> float:
        return self.range * self.range

    @property
    def keep(self) -> float:
        """With maintain: the distance the filter keeps the look-ahead points of a kept edge's ends within [m]
        (then the centres stay within range - hysteresis / 2 + 2 l <= range, since hysteresis >= 4 l)."""
        return self.range - 0.5 * self.hysteresis


def linked(d2, was, comm: Communication):
    """Whether two robots at squared centre distance `d2` are linked at a step, `was` whether they were at the
    step before: floats and bools (a robot) or arrays (every pair at once), the same comparisons."""
    return linked_within(d2, was, comm.appear_d2, comm.range_d2)


def linked_within(d2, was, appear_d2, range_d2):
    """`linked` with the squared distances given (scalars, or one per pair: a sweep's batch of variants)."""
    return (d2 <= appear_d2) | (was & (d2 <= range_d2))


def formation_linked(dox, doy, comm: Communication):
    """Whether two robots are neighbours in the formation: their pattern offsets (dox, doy apart) within the
    distance at which an edge appears. Maintenance keeps only these edges."""
    return formation_within(dox, doy, comm.appear_d2)


def formation_within(dox, doy, appear_d2):
    """`formation_linked` with the squared distance given (a scalar, or one per pair)."""
    return dox * dox + doy * doy <= appear_d2


def next_edges(i: np.ndarray, j: np.ndarray, d2: np.ndarray, old_i: np.ndarray, old_j: np.ndarray, n: int,
               appear_d2, range_d2) -> tuple[np.ndarray, np.ndarray] | None:
    """The edges of a step among the near pairs (i, j) at squared distances d2 (sorted by i then j, over n
    robots), given the edges of the step before (old_i, old_j, sorted alike): (linked, linked before), masks over
    the pairs; None when the edge set did not change."""
    old = old_i * n + old_j
    keys = i * n + j
    if len(old):
        was = old[np.minimum(np.searchsorted(old, keys), len(old) - 1)] == keys
    else:
        was = np.zeros(len(keys), dtype=bool)
    on = linked_within(d2, was, appear_d2, range_d2)
    new = keys[on]
    if len(new) == len(old) and np.array_equal(new, old):
        return None
    return on, was


@dataclass
class Links:
    """The simulator's edge set, step by step: (i, j) with i < j over robot indices, sorted, and what changed."""

    comm: Communication
    m: int
    offsets: np.ndarray  # (2, m) the pattern offsets (centred)
    i: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    j: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    added: int = 0
    removed: int = 0

    def update(self, x: np.ndarray, y: np.ndarray, active: np.ndarray | None = None) -> bool:
        """The edges of a step from its poses (the robots in the team only) and the edges of the step before;
        whether they changed."""
        i, j, d2 = near_pairs(x, y, self.comm.range, active, upper=True)  # sorted by i then j
        decided = next_edges(i, j, d2, self.i, self.j, self.m, self.comm.appear_d2, self.comm.range_d2)
        if decided is None:
            return False
        on, was = decided
        kept = int(was[on].sum())
        self.added += int(on.sum()) - kept
        self.removed += len(self.i) - kept
        self.i, self.j = i[on], j[on]
        return True

    def kept(self) -> tuple[np.ndarray, np.ndarray]:
        """The edges maintenance keeps: those whose ends are also neighbours in the formation."""
        ox, oy = self.offsets
        keep = formation_linked(ox[self.i] - ox[self.j], oy[self.i] - oy[self.j], self.comm)
        return self.i[keep], self.j[keep]


def both_ways(i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Undirected edges (i < j) as ordered pairs both ways, sorted by the first then the second."""
    a, b = np.concatenate([i, j]), np.concatenate([j, i])
    order = np.lexsort((b, a))
    return a[order], b[order]


def _restricted(m: int, i: np.ndarray, j: np.ndarray, among: np.ndarray | None):
    """The robots in `among` (None: all) numbered 0..n-1, and the edges between them in those numbers."""
    idx = np.arange(m) if among is None else np.flatnonzero(among)
    where = np.full(m, -1, dtype=np.int64)
    where[idx] = np.arange(len(idx))
    a, b = where[i], where[j]
    ok = (a >= 0) & (b >= 0)
    return len(idx), a[ok], b[ok]


def lambda2(m: int, i: np.ndarray, j: np.ndarray, weight: float, among: np.ndarray | None = None) -> float | None:
    """The algebraic connectivity (second least eigenvalue of the Laplacian) of the graph over the robots in
    `among` (None: all): 0 when it is disconnected. None for fewer than 2 robots, or a swarm too large for a dense
    solve."""
    n, a, b = _restricted(m, i, j, among)
    if not 2 <= n <= LAMBDA2_MAX_ROBOTS:
        return None
    lap = np.zeros((n, n))
    np.add.at(lap, (a, b), -weight)
    np.add.at(lap, (b, a), -weight)
    lap[np.diag_indices(n)] = -lap.sum(axis=1)
    return max(0.0, float(np.linalg.eigvalsh(lap)[1]))


def connected(m: int, i: np.ndarray, j: np.ndarray, among: np.ndarray | None = None) -> bool:
    """Whether the graph over the robots in `among` (None: all) is connected (its components counted)."""
    n, a, b = _restricted(m, i, j, among)
    return n < 2 or len(components(n, a, b)) == 1


@dataclass
class GraphLog:
    """The graph at every recorded step: its edge count, lambda2 (None past LAMBDA2_MAX_ROBOTS) and whether it
    is connected; and the edges added and removed over every step of the run."""

    t: list[float] = field(default_factory=list)
    edges: list[int] = field(default_factory=list)
    lambda2: list[float | None] = field(default_factory=list)
    connected: list[bool] = field(default_factory=list)
    added: int = 0
    removed: int = 0
    one_sided: int | None = None  # a distributed realtime run: robot-steps an edge was decided by one end only
    _last: tuple = field(default=(None, None, None), repr=False)  # the edges lambda2 was last computed for
    pairs: list | None = field(default_factory=list)  # each sample's edges [(i, j)] up to LAMBDA2_MAX_ROBOTS, else None

    def record(self, t: float, m: int, i: np.ndarray, j: np.ndarray, weight: float,
               among: np.ndarray | None = None) -> None:
        same = self._last[0] == len(i) and np.array_equal(i, self._last[1]) and np.array_equal(j, self._last[2])
        if same:
            lam, ok = self.lambda2[-1], self.connected[-1]
        else:
            ok = connected(m, i, j, among)  # exactly, by components (lambda2 of a split graph is only near 0)
            lam = lambda2(m, i, j, weight, among) if ok else 0.0
            self._last = (len(i), i.copy(), j.copy())
        self.t.append(t)
        if m > LAMBDA2_MAX_ROBOTS:
            self.pairs = None
        elif self.pairs is not None:  # the viewer draws them (a sample's edges, as tuples of robot indices)
            self.pairs.append(self.pairs[-1] if same and self.pairs else list(zip(i.tolist(), j.tolist())))
        self.edges.append(len(i))
        self.lambda2.append(lam)
        self.connected.append(bool(ok))

    def figures(self) -> dict:
        """metrics.json's `communication`."""
        lam = [(v, t) for v, t in zip(self.lambda2, self.t) if v is not None]
        least = min(lam, default=(None, None))
        return {"edges_added": self.added, "edges_removed": self.removed,
                "min_lambda2": least[0], "min_lambda2_t": least[1],
                "disconnected_steps": sum(1 for ok in self.connected if not ok),
                "recorded_steps": len(self.connected),
                "min_edges": min(self.edges, default=0), "max_edges": max(self.edges, default=0),
                **({} if self.one_sided is None else {"one_sided_steps": self.one_sided})}


def edges_at(comm: Communication, m: int, x: np.ndarray, y: np.ndarray, links: dict, index_of: dict[int, int],
             *, decide: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The edges of a step from a distributed run's samples of it: its poses and the links each robot carried in
    (those of the step before: the hysteresis state), by `Links`' rule and arithmetic; `decide` False: the links
    as carried (the final sample, after the last step). `links`: robot id -> the ids it was linked with. An edge
    carried in is one both ends list (in realtime one end may decide an edge the other has not: neither uses it;
    in lockstep both always agree); one whose other end has no sample here, as its one end lists it."""
    pairs = sorted({(min(index_of[a], index_of[b]), max(index_of[a], index_of[b]))
                    for a, ids in links.items() for b in ids
                    if a in index_of and b in index_of and (b not in links or a in links[b])})
    before = Links(comm, m, np.zeros((2, m)), np.array([p[0] for p in pairs], dtype=np.int64),
                   np.array([p[1] for p in pairs], dtype=np.int64))
    if decide:
        before.update(x, y)
    return before.i, before.j


def sampled_graph(comm: Communication, m: int, t: np.ndarray, x: np.ndarray, y: np.ndarray, links: dict,
                  index_of: dict[int, int]) -> GraphLog:
    """The graph at each recorded step of a distributed run, from its samples alone (`edges_at`); `links`: row
    -> {robot id -> the ids it was linked with}."""
    log = GraphLog()
    for row in range(len(t)):
        i, j = edges_at(comm, m, x[row], y[row], links.get(row, {}), index_of, decide=row < len(t) - 1)
        log.record(float(t[row]), m, i, j, comm.weight)
    return log


def initial_edges(comm: Communication, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The edges of step 0 (no edge before it): robots within range - hysteresis."""
    links = Links(comm, len(x), np.zeros((2, len(x))))
    links.update(x, y)
    return links.i, links.j

