"""The paper's control law as pure array functions: no I/O, numpy and the standard library only.

Everything here is written once and called two ways: by the in-process simulator over all robots at once, and by
each robot process for itself alone (a one-column state and the messages of its neighbours). Arrays have one
column per robot; graph sums run over directed edge lists in CSR form (`Neighbourhood`), never dense m x m
matrices.

Equation numbers refer to Dong, Ben Ghalia, Farrell, *Distributed Control of Multiple Wheeled Mobile Robots*, with
the misprints corrected (docs/equations.md lists them):

* (21), (22): the `a_j (...)` term inside `sign()` has a plus sign, as in the stacked form (23);
* (30) defines `u_2j`, and its term is `k3 u̇1j z3j` (it cancels the same term of (10));
* `u̇1j` is computed analytically (differentiating (29), with `dû1j/dt` from (20) and (21)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from swarm.safety import Safety, Sensed, filter_commands

# Rows of a robot state array (shape (N_STATE, n), one column per robot). The first N_EXCHANGED rows are exactly
# what a neighbour needs from a robot each step, in this order (see `neighbour_sums`). RHO1, RHO2: the robot's
# own sliding gains (constant, the scenario's rho1 and rho2, unless they adapt: gains.rho_rate > 0).
ZETA1, ZHAT1, ZHAT2, UHAT1_PREV, ZHAT3, X, Y, THETA, RHO1, RHO2 = range(10)
N_STATE = 10
N_EXCHANGED = 4


@dataclass(frozen=True)
class Gains:
    """Control gains of Lemma 4 and Theorem 1 (the paper's simulation uses 2.0 for each). A batch of variants
    (swarm.sweeps) holds one value per column (robot) instead: arrays the law broadcasts, element by element."""

    k1: float = 2.0  # heading tracking, eq. (29)
    k2: float = 2.0  # z2 tracking, eq. (30)
    k3: float = 2.0  # change of variables, eq. (8)
    rho1: float = 2.0  # sliding gain of the zeta1 estimator, eq. (21); Remark 2: rho1 >= max |theta0''|
    rho2: float = 2.0  # sliding gain of the zhat2 estimator, eq. (22); Remark 2: rho2 >= max |z20'|
    boundary_layer: float = 0.0  # 0: exact sign(); > 0: sat(s / boundary_layer)
    # adaptive sliding gains (Remark 2's open choice; docs/equations.md): each robot's own, from rho1 and rho2 at
    # t = 0, rho' = rho_rate (max(|s| - rho_dead_zone dt (d + a) rho, 0) - rho_leak rho); rho_rate = 0: the
    # fixed gains of the paper
    rho_rate: float = 0.0  # [1/s per unit of |s|]
    rho_leak: float = 0.0  # sigma of the sigma-modification: rho settles where |s| = rho_leak rho
    rho_dead_zone: float = 0.0  # in steps of the exact sign's chatter, dt (d + a) rho: no growth inside it

    @property
    def adaptive(self) -> bool:
        return bool(np.any(np.asarray(self.rho_rate) != 0.0))


@dataclass(frozen=True)
class Limits:
    """Actuator limits of the robots: the law's outputs are saturated, |v| <= v_max and |omega| <= omega_max,
    before they drive the robot (the simulator's unicycle, or a real one). The estimators do not see the
    saturation: they depend on the neighbours and the reference only. Infinite (the default): no saturation, and
    the law's numbers are exactly those of the paper's law."""

    v_max: float = math.inf  # [m/s] (a batch of variants: one per column)
    omega_max: float = math.inf  # [rad/s]

    @property
    def bounded(self) -> bool:
        return self.limits_v or self.limits_omega

    @cached_property
    def limits_v(self) -> bool:
        return bool(np.any(np.asarray(self.v_max) < math.inf))

    @cached_property
    def limits_omega(self) -> bool:
        return bool(np.any(np.asarray(self.omega_max) < math.inf))


NO_LIMITS = Limits()


@dataclass(frozen=True, eq=False)
class Neighbourhood:
    """Who each robot listens to, as CSR rows: robot j's neighbours are `src[indptr[j]:indptr[j+1]]`.

    `src` indexes the array the neighbour values are gathered from: all robots in the simulator, the stacked
    neighbour messages in a robot process. `weight` holds b_ji per directed edge, `degree` the row sums of B.
    """

    indptr: np.ndarray  # (n + 1,) int64
    src: np.ndarray  # (E,) int64
    weight: np.ndarray  # (E,) float64, b_ji > 0

    @property
    def n(self) -> int:
        return len(self.indptr) - 1

    @cached_property
    def degree(self) -> np.ndarray:
        """(n,) sum_i b_ji of each robot, added slot by slot like every other neighbour sum."""
        out = np.zeros(self.n)
        for rows, _, w in self.slots:
            if rows is None:
                out += w
            else:
                out[rows] += w
        return out

    def row(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        """Robot j's neighbours (indices into the source) and their weights b_ji, in summing order."""
        lo, hi = self.indptr[j], self.indptr[j + 1]
        return self.src[lo:hi], self.weight[lo:hi]

    @cached_property
    def slots(self) -> tuple[tuple[np.ndarray | None, np.ndarray, np.ndarray], ...]:
        """The CSR rows cut into slots: slot d holds the d-th neighbour of every robot with more than d of them,
        as (rows or None for all robots, neighbour index, weight)."""
        counts = np.diff(self.indptr)
        out = []
        for d in range(int(counts.max()) if len(counts) else 0):
            rows = np.flatnonzero(counts > d)
            pos = self.indptr[rows] + d
            out.append((None if len(rows) == self.n else rows, self.src[pos], self.weight[pos]))
        return tuple(out)

    def rows(self, lo: int, hi: int) -> Neighbourhood:
        """Robots lo..hi-1 alone, listening to the same sources: a block of columns the simulator steps on one
        core while another core steps the next block (each robot's sums add in the same order as in the whole)."""
        a, b = self.indptr[lo], self.indptr[hi]
        return Neighbourhood(indptr=self.indptr[lo:hi + 1] - a, src=self.src[a:b], weight=self.weight[a:b])

    @classmethod
    def from_edges(cls, n: int, i: np.ndarray, j: np.ndarray, w: np.ndarray) -> Neighbourhood:
        """Undirected weighted edges (i, j, w) between robot indices 0..n-1 -> both directions, rows sorted by
        destination then source, so that every robot sums its neighbours in ascending robot order."""
        i = np.asarray(i, dtype=np.int64)
        j = np.asarray(j, dtype=np.int64)
        w = np.asarray(w, dtype=np.float64)
        dst = np.concatenate([i, j])
        src = np.concatenate([j, i])
        ww = np.concatenate([w, w])
        order = np.lexsort((src, dst))
        dst, src, ww = dst[order], src[order], ww[order]
        counts = np.bincount(dst, minlength=n)
        indptr = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(counts, out=indptr[1:])
        return cls(indptr=indptr, src=src, weight=ww)

    @classmethod
    def stacked(cls, parts: list[Neighbourhood]) -> Neighbourhood:
        """Several swarms side by side as one (a batch of variants): part b's robots are columns after those of
        the parts before it, and each robot's neighbours (in its own part) keep their summing order."""
        indptr, src, weight, rows, cols = [np.zeros(1, dtype=np.int64)], [], [], 0, 0
        for p in parts:
            indptr.append(p.indptr[1:] + rows)
            src.append(p.src + cols)
            weight.append(p.weight)
            rows += len(p.src)
            cols += p.n
        return cls(indptr=np.concatenate(indptr), src=np.concatenate(src).astype(np.int64),
                   weight=np.concatenate(weight))

    @classmethod
    def single(cls, weights) -> Neighbourhood:
        """One robot whose neighbours are the columns of its stacked neighbour values, in that order."""
        w = np.asarray(weights, dtype=np.float64).reshape(-1)
        indptr = np.array([0, len(w)], dtype=np.int64)
        return cls(indptr=indptr, src=np.arange(len(w), dtype=np.int64), weight=w)


def neighbour_sums(nb: Neighbourhood, source: np.ndarray) -> np.ndarray:
    """sum_{i in N_j} b_ji * source[:, i] for every robot j: (q, N) -> (q, n).

    The neighbours of each robot are added one slot at a time, left to right in CSR order. That order does not
    depend on how many robots are evaluated together, so a robot process summing its own neighbours' messages
    and the simulator summing over the whole graph get bit-identical results.
    """
    acc = np.zeros((source.shape[0], nb.n))
    for rows, idx, w in nb.slots:
        term = np.take(source, idx, axis=1) * w
        if rows is None:
            acc += term
        else:
            acc[:, rows] += term
    return acc


class ScalarOps:
    """The few array functions the law uses, for Python floats: a robot process evaluates the same law body on
    its own scalars, which is several times faster than numpy on one-element arrays. Arithmetic on floats and on
    float64 arrays is the same IEEE arithmetic, so both give the same numbers."""

    sin = staticmethod(math.sin)
    cos = staticmethod(math.cos)
    expm1 = staticmethod(math.expm1)
    maximum = staticmethod(max)

    @staticmethod
    def sign(s: float) -> float:
        return 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0 * s)

    @staticmethod
    def clip(s: float, lo: float, hi: float) -> float:
        return lo if s < lo else (hi if s > hi else s)

    @staticmethod
    def where(cond: bool, a: float, b: float) -> float:
        return a if cond else b


def sgn(s, boundary_layer: float, xp=np):
    """sign(s) of eqs. (21)-(22), or sat(s / boundary_layer) when a boundary layer is set (a batch: per column)."""
    if isinstance(boundary_layer, np.ndarray):
        layered = boundary_layer > 0.0
        return np.where(layered, np.clip(s / np.where(layered, boundary_layer, 1.0), -1.0, 1.0), np.sign(s))
    if boundary_layer > 0.0:
        return xp.clip(s / boundary_layer, -1.0, 1.0)
    return xp.sign(s)


def body_frame(ex, ey, cos_t, sin_t):
    """Position error (ex, ey) = (x - p_x, y - p_y) in the robot frame: the `(.) cos + (.) sin` and
    `(.) sin - (.) cos` combinations of eq. (8). Returns (along, z3)."""
    return ex * cos_t + ey * sin_t, ex * sin_t - ey * cos_t


def change_of_variables(x, y, theta, px, py, omega, v, k3):
    """Eq. (8): (x, y, theta, omega, v) -> (z1, z2, z3, u1, u2)."""
    along, z3 = body_frame(x - px, y - py, np.cos(theta), np.sin(theta))
    u1 = omega
    z2 = along + k3 * u1 * z3
    u2 = v - u1 * z3
    return theta, z2, z3, u1, u2


def transformed_rates(z2, z3, u1, u2, du1, k3):
    """Eqs. (9)-(11): time derivatives of (z1, z2, z3) of the transformed model."""
    dz1 = u1
    dz2 = u2 + k3 * du1 * z3 + k3 * u1**2 * z2 - k3**2 * u1**3 * z3
    dz3 = -k3 * u1**2 * z3 + u1 * z2
    return dz1, dz2, dz3


def reference_z20(x0, y0, theta0, omega0, k3):
    """z20 of eq. (8) for system 0 (p_0x = p_0y = 0, u_10 = omega0)."""
    along, z30 = body_frame(x0, y0, np.cos(theta0), np.sin(theta0))
    return along + k3 * omega0 * z30


def unicycle_step(x, y, theta, v, omega, dt_s, xp=np):
    """Eq. (1) integrated exactly over one step with v and omega held: the robot moves along a circular arc,
    a chord of length v dt sin(h) / h, h = omega dt / 2, in the direction theta + h."""
    half = 0.5 * omega * dt_s
    safe = xp.where(half == 0.0, 1e-300, half)  # sin(1e-300) / 1e-300 == 1.0 exactly: the straight line
    chord = (v * dt_s) * xp.sin(safe) / safe
    mid = theta + half
    return x + chord * xp.cos(mid), y + chord * xp.sin(mid), theta + omega * dt_s


def rest_of(state) -> list[float]:
    """One robot's state but its pose, as a checkpoint sample carries it: rows ZETA1..ZHAT3, then RHO1, RHO2."""
    return [*state[:ZHAT3 + 1], state[RHO1], state[RHO2]]


def initial_state(x, y, theta, gains: Gains) -> np.ndarray:
    """State array at t = 0 from the poses and the gains. The paper leaves the estimator's initial values open:
    every estimate (zeta1, zhat1, zhat2, zhat3, and the previous uhat1 that the first message carries) starts at
    0, as an integrator would. Starting zhat1 at the robot's own heading instead made the start-up transient worse
    (peak |v| 89-214 m/s against 56-58 m/s after the first 2 s of the paper scenarios). The sliding gains start
    at the scenario's rho1 and rho2."""
    x, y, theta = (np.asarray(q, dtype=np.float64).reshape(-1) for q in (x, y, theta))
    state = np.zeros((N_STATE, x.shape[0]))
    state[X], state[Y], state[THETA] = x, y, theta
    state[RHO1], state[RHO2] = gains.rho1, gains.rho2
    return state


def law_step(
    state: np.ndarray,
    neighbour_values: np.ndarray,
    nb: Neighbourhood,
    informed: np.ndarray,
    theta0: float,
    omega0: float,
    z20: float,
    px: np.ndarray,
    py: np.ndarray,
    gains: Gains,
    dt_s: float,
    limits: Limits = NO_LIMITS,
    out: np.ndarray | None = None,
    safety: Safety | None = None,
    sensed: Sensed | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One control step of every robot in `state` (N_STATE, n); returns (next state, v [m/s], omega [rad/s]).

    `neighbour_values` (N_EXCHANGED, N) holds the columns that `nb.src` indexes: the first N_EXCHANGED state rows
    of the neighbours at the same step (zeta1, zhat1, zhat2, and uhat1 of the step before); the simulator passes
    `state[:N_EXCHANGED]` itself. `informed` is a_j (0 for a robot that does not hear the reference);
    (theta0, omega0, z20) is the reference at this step and is ignored where a_j = 0. v and omega are the
    commands after the actuator `limits` and, with `safety`, after the safety filter over what the robots
    `sensed` (swarm.safety; it writes back which robots it acted on). The next state is written to `out` if given
    (an (N_STATE, n) array or a view of one, not `state` itself).
    """
    return law_step_sums(state, neighbour_sums(nb, neighbour_values), nb.degree, informed, theta0, omega0, z20, px,
                         py, gains, dt_s, limits, out, safety, sensed)


def law_step_sums(state: np.ndarray, sums: np.ndarray, degree: np.ndarray, informed: np.ndarray, theta0: float,
                  omega0: float, z20: float, px: np.ndarray, py: np.ndarray, gains: Gains, dt_s: float,
                  limits: Limits = NO_LIMITS, out: np.ndarray | None = None, safety: Safety | None = None,
                  sensed: Sensed | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`law_step` with the neighbour sums (N_EXCHANGED, n) and the degrees (n,) given: the network model
    (swarm.network) computes them from the messages each robot holds."""
    rows, v, omega = _law(np, state, sums, degree, informed, theta0, omega0, z20, px, py, gains, dt_s, limits,
                          safety, sensed)
    nxt = np.empty_like(state) if out is None else out
    for i, row in enumerate(rows):
        nxt[i] = row
    return nxt, v, omega


def law_step_one(
    state, neighbour_values, weights, informed: float, theta0: float, omega0: float, z20: float, px: float,
    py: float, gains: Gains, dt_s: float, limits: Limits = NO_LIMITS, safety: Safety | None = None,
    sensed: Sensed | None = None,
) -> tuple[list[float], float, float]:
    """The same step for one robot, on Python floats: `state` is its N_STATE values, `neighbour_values` one
    sequence of N_EXCHANGED values per neighbour (its message), `weights` the b_ji in the same order.

    The neighbour sums add left to right exactly as `neighbour_sums` does, so the estimator comes out
    bit-identical to the robot's column of `law_step`; so is the safety filter's command (`sensed`: one row)."""
    sums = [0.0] * N_EXCHANGED
    degree = 0.0
    for values, w in zip(neighbour_values, weights):
        degree += w
        for q in range(N_EXCHANGED):
            sums[q] += values[q] * w
    rows, v, omega = _law(ScalarOps, state, sums, degree, informed, theta0, omega0, z20, px, py, gains, dt_s, limits,
                          safety, sensed)
    return list(rows), v, omega


def _guarded(xp, safety: Safety, sensed: Sensed, limits: Limits, x, y, cos_t, sin_t, v, omega):
    """The safety filter on the commands (swarm.safety), on arrays or on one robot's floats alike."""
    return filter_commands(xp, safety, limits.v_max, limits.omega_max, x, y, cos_t, sin_t, v, omega, sensed)


def _law(xp, state, sums, d, a, theta0, omega0, z20, px, py, gains: Gains, dt_s: float, limits: Limits,
         safety: Safety | None = None, sensed: Sensed | None = None):
    """The body of the law, eqs. (8), (16)-(22), (29)-(30), on numpy arrays (xp = numpy) or floats (ScalarOps).
    Derivatives are held over the step: zeta1, zhat1, zhat2 advance by Euler steps of their (piecewise-constant)
    rates, zhat3 exactly for its linear dynamics (18), the pose exactly along the arc.

    One body kept whole (a little over 60 lines): it is the paper's equations in their order, shared by both callers;
    split, the equations would be read across functions and the two callers' bit-for-bit agreement with them."""
    k1, k2, k3 = gains.k1, gains.k2, gains.k3
    zeta1, zh1, zh2, zh3 = state[ZETA1], state[ZHAT1], state[ZHAT2], state[ZHAT3]
    x, y, theta = state[X], state[Y], state[THETA]
    rho1, rho2 = state[RHO1], state[RHO2]  # the scenario's, or as they have adapted

    # sum_i b_ji (q_j - q_i) = d_j q_j - sum_i b_ji q_i  (the Laplacian row of robot j)
    l_zeta1 = d * zeta1 - sums[ZETA1]
    l_zh1 = d * zh1 - sums[ZHAT1]
    l_zh2 = d * zh2 - sums[ZHAT2]

    # eq. (20): the estimate of u10 = omega0
    uh1 = zeta1 - l_zh1 - a * (zh1 - theta0)
    # eq. (21), corrected sign inside sign(): the estimate of zeta10 = theta0' = omega0
    s1 = l_zeta1 + a * (zeta1 - omega0)
    dzeta1 = -s1 - rho1 * sgn(s1, gains.boundary_layer, xp)
    # eq. (22), corrected sign inside sign()
    s2 = l_zh2 + a * (zh2 - z20)
    uh2 = -s2 - rho2 * sgn(s2, gains.boundary_layer, xp)

    cos_t, sin_t = xp.cos(theta), xp.sin(theta)
    along, z3 = body_frame(x - px, y - py, cos_t, sin_t)  # eq. (8)
    u1 = -k1 * (theta - zh1) + uh1  # eq. (29), z1j = theta_j
    z2 = along + k3 * u1 * z3  # eq. (8)

    # u1' from differentiating (29): z1' = u1, zhat1' = uhat1 (16), uhat1' from (20) with zeta1' of (21) and
    # z10' = omega0. The neighbours' uhat1 is the one their message carries (one step old).
    l_uh1 = d * uh1 - sums[UHAT1_PREV]
    duh1 = dzeta1 - l_uh1 - a * (uh1 - omega0)
    du1 = -k1 * (u1 - uh1) + duh1

    # eq. (30), corrected: u2 = -k2 (z2 - zhat2) + uhat2 - k3 u1' z3 - k3 u1^2 z2 + k3^2 u1^3 z3
    u1_sq = u1 * u1
    u2 = -k2 * (z2 - zh2) + uh2 + k3 * z3 * (k3 * u1_sq * u1 - du1) - k3 * u1_sq * z2
    v = u2 + u1 * z3  # eq. (8): u2 = v - u1 z3
    omega = u1
    if limits.limits_v:  # the actuators saturate what drives the robot; the law's own variables do not
        v = xp.clip(v, -limits.v_max, limits.v_max)
    if limits.limits_omega:
        omega = xp.clip(omega, -limits.omega_max, limits.omega_max)
    if safety is not None:  # the least change that keeps every barrier; the estimators do not see it either
        v, omega = _guarded(xp, safety, sensed, limits, x, y, cos_t, sin_t, v, omega)

    # eq. (18) over the step with uhat1, zhat2 held: zh3' = -c zh3 + uh1 zh2, c = k3 uh1^2 >= 0, solved exactly:
    # zh3 e^{-c dt} + uh1 zh2 (1 - e^{-c dt}) / c  (the limit dt as c -> 0 comes out of the 1e-300 floor)
    c_dt = xp.maximum((k3 * dt_s) * (uh1 * uh1), 1e-300)
    em1 = xp.expm1(-c_dt)
    x1, y1, theta1 = unicycle_step(x, y, theta, v, omega, dt_s, xp)
    rows = (
        zeta1 + dt_s * dzeta1,
        zh1 + dt_s * uh1,  # eq. (16)
        zh2 + dt_s * uh2,  # eq. (17)
        uh1,
        (1.0 + em1) * zh3 + (-dt_s * em1 / c_dt) * (uh1 * zh2),  # eq. (18)
        x1,
        y1,
        theta1,
        *_adapted(xp, gains, dt_s, rho1, rho2, s1, s2, d + a),
    )
    return rows, v, omega


def _adapted(xp, gains: Gains, dt_s: float, rho1, rho2, s1, s2, own):
    """The sliding gains of the next step, an Euler step of rho' = rate (max(|s| - dead_zone dt own rho, 0) -
    leak rho), `own` = d + a, the robot's own weight in its Laplacian row (each robot's own: its sliding variables
    and weights, no message). dt own rho is how far one step of the exact sign moves s, so the chattering of a
    robot already sliding stays inside the dead zone and does not pump rho up; unchanged when they do not adapt."""
    rate = gains.rho_rate
    if not isinstance(rate, np.ndarray) and rate == 0.0:
        return rho1, rho2
    k, zone, leak = dt_s * rate, (gains.rho_dead_zone * dt_s) * own, gains.rho_leak
    return (rho1 + k * (xp.maximum(abs(s1) - zone * rho1, 0.0) - leak * rho1),
            rho2 + k * (xp.maximum(abs(s2) - zone * rho2, 0.0) - leak * rho2))
