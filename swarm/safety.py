"""The safety filter: control barrier functions on look-ahead points, the least change to the law's (v, omega)
that keeps every barrier non-negative, and the cell list that finds who is near whom (numpy only, no I/O).

docs/safety.md has the equations. In short: robot i's look-ahead point p_i = (x_i, y_i) + l (cos theta_i,
sin theta_i) moves as p_i' = v_i e_i + (l omega_i) e_i^perp, which (v, l omega) sets directly. Each pair of robots
within sensing range has the barrier h_ij = |p_i - p_j|^2 - D^2, D = radius + 2 l (then the centres stay at least
`radius` apart), and each robot takes its half of h_ij' >= -gain h_ij:  2 (p_i - p_j) . p_i' >= -gain h_ij / 2.
Each wall of the arena has h = (distance of p_i to the wall) - (radius / 2 + l), and p_i' along the wall's normal
>= -gain h. Over z = (v, l omega) these are half-planes; with the actuator limits as a box, the filter solves

    min |z - z0|^2  over the intersection of the half-planes,  z0 = the law's command after the limits,

exactly, by enumeration (swarm.qp): the optimum of a strictly convex quadratic over a polygon in the plane is z0,
the projection of z0 on one constraint's line, or a vertex where two lines cross; the filter takes the feasible
candidate nearest z0 (the first of them in a fixed order on a tie). If there is none (a barrier already broken, a
squeeze), the robot stops: v = omega = 0, counted as infeasible. A robot whose z0 is feasible keeps it unchanged,
bit for bit.

One body for every caller: arrays have a row per robot and a column per sensed robot, padded at the end; every
operation is element by element, so a robot process filtering its own command on a one-row array gets the bits
of its row in the simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from swarm.qp import bounded, column, essential, essential_one, holds, nearest_feasible, nearest_one, of

DEFAULT_GAIN = 2.0  # [1/s] barrier rate: two robots close in at most about gain x (gap to the barrier)
DEFAULT_LOOKAHEAD_FRACTION = 0.25  # lookahead l = this x radius when a scenario does not set it
FLOATS_UP_TO = 12  # robots: up to this many, their pairs, what they sense and their filter are worked out on Python
# floats, a robot at a time (numpy's cost per call is most of the time on arrays this small; the same bits)

@dataclass(frozen=True)
class Safety:
    """A scenario's `[safety]`: the least centre-to-centre distance `radius` [m], the `sensing_range` [m] within
    which a robot takes another into account, the barrier `gain` [1/s], the `lookahead` distance l [m] of the
    point the barriers are put on, and the `arena` walls (xmin, xmax, ymin, ymax) [m] or None."""

    radius: float
    sensing_range: float
    gain: float = DEFAULT_GAIN
    lookahead: float = 0.0  # 0: DEFAULT_LOOKAHEAD_FRACTION x radius
    arena: tuple[float, float, float, float] | None = None
    keep: float = 0.0  # [communication] maintain: look-ahead points of a kept edge stay this close (0: none)

    def __post_init__(self):
        if self.lookahead <= 0.0:  # the point must be ahead of the centre: the filter divides by it
            object.__setattr__(self, "lookahead", DEFAULT_LOOKAHEAD_FRACTION * self.radius)

    @property
    def barrier(self) -> float:
        """D: the least distance between two look-ahead points that keeps the centres `radius` apart."""
        return self.radius + 2.0 * self.lookahead

    @property
    def wall_margin(self) -> float:
        """How far a look-ahead point stays from a wall: the centre then stays radius / 2 from it."""
        return 0.5 * self.radius + self.lookahead


def lookahead_points(x, y, cos_t, sin_t, lookahead: float):
    """The point the barriers are put on, `lookahead` ahead of the robot's centre (arrays or floats)."""
    return x + lookahead * cos_t, y + lookahead * sin_t


@dataclass
class Sensed:
    """What the robots being stepped sense at this step: the look-ahead points of the robots within their sensing
    range, (n, K) with `valid` False on the padding (padding last in each row; rows in ascending robot order).
    The step writes back, per robot, whether the filter changed the command (`acting`) and whether no command
    kept every barrier (`infeasible`)."""

    px: np.ndarray
    py: np.ndarray
    valid: np.ndarray
    acting: np.ndarray | None = field(default=None)
    infeasible: np.ndarray | None = field(default=None)
    # [communication] maintain: the look-ahead points of the robots at the other end of each kept edge, (n, K')
    kx: np.ndarray | None = field(default=None)
    ky: np.ndarray | None = field(default=None)
    kvalid: np.ndarray | None = field(default=None)
    # the same points as lists of (x, y) floats per robot, when they were made so (a small swarm, `of_rows`)
    point_rows: list | None = field(default=None)
    kept_rows: list | None = field(default=None)

    @classmethod
    def empty(cls, n: int) -> Sensed:
        """n robots that sense nobody (no [safety]: only kept edges' points may be added, `keep_points`)."""
        return cls.of_rows([[] for _ in range(n)])

    @classmethod
    def of_rows(cls, rows: list[list[tuple[float, float]]]) -> Sensed:
        """Per robot, the points it senses [(x, y), ...] in ascending robot order: the arrays padded, and the
        lists kept for `lists`."""
        n, width = len(rows), max(map(len, rows), default=0)
        pad = [[(0.0, 0.0)] * (width - len(r)) for r in rows]
        arr = np.array([r + p for r, p in zip(rows, pad)], dtype=np.float64).reshape(n, width, 2)
        valid = np.array([[True] * len(r) + [False] * len(p) for r, p in zip(rows, pad)], dtype=bool)
        return cls(px=arr[:, :, 0], py=arr[:, :, 1], valid=valid.reshape(n, width), point_rows=rows)

    def keep_points(self, kept: Sensed) -> None:
        """With maintain: `kept`'s points (those at the other end of each robot's kept edges) as the kept ones."""
        self.kx, self.ky, self.kvalid, self.kept_rows = kept.px, kept.py, kept.valid, kept.point_rows

    def lists(self) -> list[tuple[list, list]]:
        """Per robot, the points it senses and those of its kept edges as lists of (x, y) floats, padding left
        out (what `filter_one` takes)."""
        def each(qx, qy, valid):
            return [[p for p, ok in zip(zip(xs, ys), oks) if ok]
                    for xs, ys, oks in zip(qx.tolist(), qy.tolist(), valid.tolist())]
        points = self.point_rows if self.point_rows is not None else each(self.px, self.py, self.valid)
        if self.kx is None:
            return [(p, []) for p in points]
        kept = self.kept_rows if self.kept_rows is not None else each(self.kx, self.ky, self.kvalid)
        return list(zip(points, kept))

    def block(self, lo: int, hi: int) -> Sensed:
        """Rows lo..hi-1 alone (one core's block of robots)."""
        kept = {} if self.kx is None else {"kx": self.kx[lo:hi], "ky": self.ky[lo:hi], "kvalid": self.kvalid[lo:hi]}
        return Sensed(px=self.px[lo:hi], py=self.py[lo:hi], valid=self.valid[lo:hi], **kept)

    @classmethod
    def of_one(cls, points, kept=None) -> Sensed:
        """One robot sensing the look-ahead points `points` [(px, py), ...] (already in ascending robot order);
        `kept`: those of the robots at the other end of its kept edges (maintain), likewise, or None."""
        px, py = _one_row(points)
        if kept is None:
            return cls(px=px, py=py, valid=np.ones(px.shape, dtype=bool), point_rows=[list(points)])
        kx, ky = _one_row(kept)
        return cls(px=px, py=py, valid=np.ones(px.shape, dtype=bool), kx=kx, ky=ky,
                   kvalid=np.ones(kx.shape, dtype=bool), point_rows=[list(points)], kept_rows=[list(kept)])


def _one_row(points) -> tuple[np.ndarray, np.ndarray]:
    k = len(points)
    arr = np.array(points, dtype=np.float64).reshape(1, k, 2) if k else np.zeros((1, 0, 2))
    return arr[:, :, 0].copy(), arr[:, :, 1].copy()


def _point_rows(px: float, py: float, cos_t: float, sin_t: float, points, sign: float, d2: float, gain: float):
    """One half-plane (g1, g2, b) per point (qx, qy): sign +1 keeps p at least sqrt(d2) from it (a collision
    barrier h = |p - q|^2 - d2), sign -1 within it (a kept edge, h = d2 - |p - q|^2); this robot takes half of
    h' >= -gain h. One robot's floats; `_point_block` is the same arithmetic on arrays."""
    rows = []
    for qx, qy in points:
        dx, dy = px - qx, py - qy
        h = sign * (dx * dx + dy * dy - d2)
        rows.append(((2.0 * sign) * (dx * cos_t + dy * sin_t), (2.0 * sign) * (dy * cos_t - dx * sin_t),
                     (-0.5 * gain) * h))
    return rows


def constraint_rows(safety: Safety, v_max: float, omega_max: float, px: float, py: float, cos_t: float,
                    sin_t: float, points, kept=()) -> list[tuple[float, float, float]]:
    """One robot's half-planes g1 z1 + g2 z2 >= b over z = (v, l omega) on its floats, as (g1, g2, b): the
    actuator box, then the walls, then one per point it senses, then one per kept edge's point (maintain);
    `constraint_arrays` gives the same values for a row per robot."""
    ell, gain = safety.lookahead, safety.gain
    limits = (v_max, v_max, ell * omega_max, ell * omega_max)
    rows = [(g1, g2, -limit) for (g1, g2), limit in zip(BOX[:4 if bounded(omega_max) else 2], limits)]
    if safety.arena is not None:
        # p' = z1 e + z2 e_perp, e = (cos, sin), e_perp = (-sin, cos): the wall normal n gives (n.e, n.e_perp)
        for (nx, ny), h in zip(WALL_NORMALS, _wall_gaps(safety, px, py)):
            rows.append((nx * cos_t + ny * sin_t, ny * cos_t - nx * sin_t, -gain * h))
    rows += _point_rows(px, py, cos_t, sin_t, points, 1.0, safety.barrier * safety.barrier, gain)
    rows += _point_rows(px, py, cos_t, sin_t, kept, -1.0, safety.keep * safety.keep, gain)
    return rows


def _point_block(px, py, cos_t, sin_t, qx, qy, valid, sign: float, d2, gain):
    """`_point_rows` on arrays (a row per robot), every column of points at once: (g1, g2, b) of shape (n, K),
    the same values (the same operations, element by element)."""
    dx, dy = px[:, None] - qx, py[:, None] - qy
    c, s = cos_t[:, None], sin_t[:, None]
    h = sign * (dx * dx + dy * dy - column(d2))
    return (np.where(valid, (2.0 * sign) * (dx * c + dy * s), 0.0),
            np.where(valid, (2.0 * sign) * (dy * c - dx * s), 0.0),
            np.where(valid, column(-0.5 * gain) * h, -1.0))


def _fixed_block(safety: Safety, v_max, omega_max, px, py, cos_t, sin_t) -> list:
    """`constraint_rows`' actuator box and walls on arrays, every row at once: (n, F) arrays g1, g2, b, real with
    the same values (the same operations, element by element, as its row-by-row arithmetic)."""
    n, ell, gain = len(px), safety.lookahead, safety.gain
    box = 4 if bounded(omega_max) else 2
    walls = 0 if safety.arena is None else 4
    g1, g2, b = (np.empty((n, box + walls)) for _ in range(3))
    g1[:, :box], g2[:, :box] = _BOX_ARRAY[:box, 0], _BOX_ARRAY[:box, 1]
    b[:, 0] = b[:, 1] = -v_max
    if box == 4:
        b[:, 2] = b[:, 3] = -(ell * omega_max)
    if walls:
        h = np.stack(_wall_gaps(safety, px, py), axis=1)
        c, s = cos_t[:, None], sin_t[:, None]
        nx, ny = _WALL_ARRAY[:, 0], _WALL_ARRAY[:, 1]
        g1[:, box:] = nx * c + ny * s
        g2[:, box:] = ny * c - nx * s
        b[:, box:] = column(-gain) * h
    return [g1, g2, b, np.ones((n, box + walls), dtype=bool)]


BOX = ((-1.0, 0.0), (1.0, 0.0), (0.0, -1.0), (0.0, 1.0))  # the actuator box over z: v >= -v_max, ... (g1, g2)
WALL_NORMALS = ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0))  # the arena's walls: xmin, xmax, ymin, ymax
_BOX_ARRAY, _WALL_ARRAY = np.array(BOX), np.array(WALL_NORMALS)


def _wall_gaps(safety: Safety, px, py) -> tuple:
    """How far a look-ahead point is inside each wall's margin (xmin, xmax, ymin, ymax): floats or arrays."""
    xmin, xmax, ymin, ymax = safety.arena
    m = safety.wall_margin
    return px - (xmin + m), (xmax - m) - px, py - (ymin + m), (ymax - m) - py


def constraint_arrays(safety: Safety, v_max, omega_max, px, py, cos_t, sin_t, sensed: Sensed) -> list:
    """`constraint_rows` on arrays as four (n, R) arrays g1, g2, b, real: the same values in the same columns,
    made a block of columns at a time (the box and walls, the robots sensed, the kept edges)."""
    head = _fixed_block(safety, v_max, omega_max, px, py, cos_t, sin_t)
    blocks = [head]
    points = [(sensed.px, sensed.py, sensed.valid, 1.0, safety.barrier * safety.barrier)]
    if sensed.kx is not None:
        points.append((sensed.kx, sensed.ky, sensed.kvalid, -1.0, safety.keep * safety.keep))
    for qx, qy, valid, sign, d2 in points:
        if qx.shape[1]:
            blocks.append([*_point_block(px, py, cos_t, sin_t, qx, qy, valid, sign, d2, safety.gain), valid])
    return head if len(blocks) == 1 else [np.concatenate(parts, axis=1) for parts in zip(*blocks)]


def filter_commands(xp, safety: Safety, v_max: float, omega_max: float, x, y, cos_t, sin_t, v, omega,
                    sensed: Sensed):
    """The least change to (v, omega) that keeps every barrier non-negative, within the actuator limits (v,
    omega are the law's commands after them). Arrays (n,) with xp = numpy, or one robot's floats with xp =
    ScalarOps. Returns (v, omega) and writes `sensed.acting` and `sensed.infeasible` (one entry per robot).
    Up to FLOATS_UP_TO robots (one variant), each robot is filtered on its floats (`filter_one`, what a
    robot process does): cheaper than arrays this small, the same bits."""
    if xp is not np:
        v, omega, acting, infeasible = filter_one(safety, v_max, omega_max, x, y, cos_t, sin_t, v, omega,
                                                  *sensed.lists()[0])
        sensed.acting, sensed.infeasible = np.array([acting]), np.array([infeasible])
        return v, omega
    if len(v) <= FLOATS_UP_TO and isinstance(safety, Safety) and not isinstance(v_max, np.ndarray) \
            and not isinstance(omega_max, np.ndarray):
        return _filter_each(safety, v_max, omega_max, x, y, cos_t, sin_t, v, omega, sensed)
    ell = safety.lookahead
    px, py = lookahead_points(x, y, cos_t, sin_t, ell)
    z02 = ell * omega
    n = len(v)
    g1, g2, b, real = constraint_arrays(safety, v_max, omega_max, px, py, cos_t, sin_t, sensed)
    need = np.flatnonzero(~np.all(holds(g1, g2, b, v[:, None], z02[:, None]), axis=1))
    acting = np.zeros(n, dtype=bool)
    infeasible = np.zeros(n, dtype=bool)
    v_out, omega_out = v.copy(), omega.copy()
    if len(need):
        binding = essential(g1[need], g2[need], b[need], real[need], of(v_max, need), of(ell * omega_max, need))
        z1, z2, ok = nearest_feasible(*binding, v[need], z02[need])
        v_out[need] = np.where(ok, z1, 0.0)
        omega_out[need] = np.where(ok, z2 / of(ell, need), 0.0)
        acting[need] = True
        infeasible[need] = ~ok
    sensed.acting, sensed.infeasible = acting, infeasible
    return v_out, omega_out


def filter_one(safety: Safety, v_max: float, omega_max: float, x: float, y: float, cos_t: float, sin_t: float,
               v: float, omega: float, points, kept=()) -> tuple[float, float, bool, bool]:
    """One robot's filter on its floats: `points` the look-ahead points [(px, py), ...] it senses, `kept` those
    at the other end of its kept edges (maintain), each in ascending robot order. Returns (v, omega, acting,
    infeasible); a robot whose command keeps every barrier keeps it (no QP)."""
    ell = safety.lookahead
    px, py = lookahead_points(x, y, cos_t, sin_t, ell)
    z02 = ell * omega
    rows = constraint_rows(safety, v_max, omega_max, px, py, cos_t, sin_t, points, kept)
    if all(holds(g1, g2, b, v, z02) for g1, g2, b in rows):
        return v, omega, False, False
    z1, z2, ok = nearest_one(essential_one(rows, v_max, ell * omega_max, 4 if bounded(omega_max) else 2), v, z02)
    return (z1, z2 / ell, True, False) if ok else (0.0, 0.0, True, True)


def _filter_each(safety: Safety, v_max: float, omega_max: float, x, y, cos_t, sin_t, v, omega, sensed: Sensed):
    """`filter_commands` on arrays, a robot at a time through `filter_one`."""
    out = [filter_one(safety, v_max, omega_max, *values, *lists) for values, lists in
           zip(zip(x.tolist(), y.tolist(), cos_t.tolist(), sin_t.tolist(), v.tolist(), omega.tolist()),
               sensed.lists())]
    v_out, omega_out, acting, infeasible = (np.array(c) for c in zip(*out)) if out else (np.zeros(0),) * 4
    sensed.acting, sensed.infeasible = acting.astype(bool), infeasible.astype(bool)
    return v_out, omega_out


# ---- proximity: a cell list, no loop over all pairs ------------------------------------------------------------

CELLS_PER_ROBOT = 8  # a dense table of cells while it has at most this many cells per robot, else a sorted search
ALL_PAIRS_UP_TO = 48  # robots taking part: up to this many, every pair is looked at (cheaper than the cells)


def team_near_pairs(x: np.ndarray, y: np.ndarray, reach: float, active: np.ndarray | None = None):
    """`near_pairs` of robots in the team (`active`, None: all) with any robot: one out of the team stays where
    it stopped, an obstacle for the others, and filters nothing itself (it does not move)."""
    i, j, d2 = near_pairs(x, y, reach)
    if active is None:
        return i, j, d2
    keep = active[i]
    return i[keep], j[keep], d2[keep]


def near_pairs(x: np.ndarray, y: np.ndarray, reach: float, among: np.ndarray | None = None, *,
               upper: bool = False):
    """Every ordered pair (i, j), i != j, of robots whose centres are at most `reach` apart, found through a grid
    of cells `reach` wide (each robot looks in its own cell and the eight around it). `among`: a mask of the
    robots that take part (None: all); `upper`: the pairs with i < j only. Returns (i, j, d2) sorted by i then j,
    d2 = squared distance."""
    idx = np.arange(len(x)) if among is None else np.flatnonzero(among)
    if 2 <= len(idx) <= FLOATS_UP_TO:
        return _float_pairs(x.tolist(), y.tolist(), idx.tolist(), reach * reach, upper)
    if len(idx) < 2:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, np.zeros(0)
    xs, ys = x[idx], y[idx]
    if len(idx) <= ALL_PAIRS_UP_TO:  # the same pairs, d2 and order as the cells give (rows i, then j)
        i, j = np.nonzero(~np.eye(len(idx), dtype=bool))
    else:
        i, j = _cell_pairs(xs, ys, reach)
    if upper:
        i, j = i[i < j], j[i < j]
    dx, dy = xs[i] - xs[j], ys[i] - ys[j]
    d2 = dx * dx + dy * dy
    keep = d2 <= reach * reach
    i, j, d2 = i[keep], j[keep], d2[keep]
    order = np.argsort(i * len(idx) + j)  # by i then j: one key per pair (the keys are distinct)
    return idx[i[order]], idx[j[order]], d2[order]


def _float_pairs(xs: list, ys: list, idx: list, reach2: float, upper: bool):
    """`near_pairs` of a few robots on Python floats: the same pairs, d2 and order."""
    out_i, out_j, out_d2 = [], [], []
    for a in idx:
        xa, ya = xs[a], ys[a]
        for b in idx:
            if b > a or (b < a and not upper):
                dx, dy = xa - xs[b], ya - ys[b]
                d2 = dx * dx + dy * dy
                if d2 <= reach2:
                    out_i.append(a)
                    out_j.append(b)
                    out_d2.append(d2)
    return np.array(out_i, dtype=np.int64), np.array(out_j, dtype=np.int64), np.array(out_d2, dtype=np.float64)


def _cell_pairs(xs: np.ndarray, ys: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """Candidate pairs (i, j), i != j, of robots in the same or neighbouring cells `reach` wide."""
    cx = np.floor(xs / reach).astype(np.int64)
    cy = np.floor(ys / reach).astype(np.int64)
    cx -= cx.min() - 1  # a free ring of cells around the occupied ones
    cy -= cy.min() - 1
    width = int(cy.max()) + 2
    key = cx * width + cy
    order = np.argsort(key, kind="stable")
    cells = (int(cx.max()) + 2) * width
    if cells <= CELLS_PER_ROBOT * len(xs):  # start of each cell in `order`, by table
        first = np.zeros(cells + 1, dtype=np.int64)
        np.cumsum(np.bincount(key, minlength=cells), out=first[1:])

        def span(target):
            return first[target], first[target + 1]
    else:
        skey = key[order]

        def span(target):
            return np.searchsorted(skey, target, "left"), np.searchsorted(skey, target, "right")
    out_i, out_j = [], []
    for ox in (-1, 0, 1):
        for oy in (-1, 0, 1):
            lo, hi = span(key + (ox * width + oy))
            count = hi - lo
            for t in range(int(count.max()) if len(count) else 0):
                has = np.flatnonzero(count > t)
                out_i.append(has)
                out_j.append(order[lo[has] + t])
    i = np.concatenate(out_i)
    j = np.concatenate(out_j)
    keep = i != j
    return i[keep], j[keep]


def sensed_arrays(n: int, i: np.ndarray, j: np.ndarray, px: np.ndarray, py: np.ndarray) -> Sensed:
    """The (n, K) look-ahead points each robot senses from the pairs (i, j) sorted by i then j: row i holds its
    j's in ascending order, padding after."""
    if n <= FLOATS_UP_TO:  # a few robots: the rows as lists first (what their filter takes, `Sensed.lists`)
        xs, ys, rows = px.tolist(), py.tolist(), [[] for _ in range(n)]
        for a, b in zip(i.tolist(), j.tolist()):
            rows[a].append((xs[b], ys[b]))
        return Sensed.of_rows(rows)
    counts = np.bincount(i, minlength=n)
    width = int(counts.max()) if len(i) else 0
    starts = np.zeros(n, dtype=np.int64)
    np.cumsum(counts[:-1], out=starts[1:])
    col = np.arange(len(i)) - starts[i]
    spx, spy = np.zeros((n, width)), np.zeros((n, width))
    valid = np.zeros((n, width), dtype=bool)
    spx[i, col], spy[i, col], valid[i, col] = px[j], py[j], True
    return Sensed(px=spx, py=spy, valid=valid)


@dataclass
class SafetyLog:
    """What a run's safety filter did: the least centre distance seen between two robots within sensing range
    (at which step, which pair of robot indices), and per robot the steps the filter acted and those it found no
    safe command for."""

    m: int
    min_distance: float = math.inf
    min_step: int = -1
    min_pair: tuple[int, int] = (-1, -1)
    acting: np.ndarray = field(default=None)
    infeasible: np.ndarray = field(default=None)

    def __post_init__(self):
        self.acting = np.zeros(self.m, dtype=np.int64) if self.acting is None else self.acting
        self.infeasible = np.zeros(self.m, dtype=np.int64) if self.infeasible is None else self.infeasible

    def near(self, step: int, i: np.ndarray, j: np.ndarray, d2: np.ndarray) -> None:
        """The pairs within sensing range at `step` (squared centre distances)."""
        if len(d2):
            q = int(np.argmin(d2))
            d = math.sqrt(float(d2[q]))
            if d < self.min_distance:
                self.min_distance, self.min_step = d, step
                self.min_pair = (int(min(i[q], j[q])), int(max(i[q], j[q])))

    def filtered(self, sensed: Sensed, among: np.ndarray | None = None) -> None:
        """The filter's outcome at one step, counted for the robots in the team (`among`; None: all)."""
        acting, infeasible = sensed.acting, sensed.infeasible
        if among is not None:
            acting, infeasible = acting & among, infeasible & among
        self.acting += acting
        self.infeasible += infeasible


def discretisation_bound(safety: Safety, v_max: float, omega_max: float, dt: float) -> float:
    """How far below `radius` two centres (or below radius / 2 a centre and a wall) may come at most, because the
    commands are held over a step of `dt` while the barriers are kept in continuous time: a look-ahead point's
    velocity turns with omega over the step, so it strays from its straight-line prediction by at most
    dt^2 omega_max (v_max + l omega_max) / 2, which the barrier's gain takes back at rate gain (docs/safety.md)."""
    if not math.isfinite(omega_max):
        return math.inf  # a robot that may turn arbitrarily fast within a step has no such bound
    return dt * omega_max * (v_max + safety.lookahead * omega_max) / safety.gain
