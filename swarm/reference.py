"""System 0, eq. (2): the reference trajectory q0(t) that only the informed robots hear.

v0(t) and omega0(t) are each `mean + sum_k a_k sin(w_k t + phase_k)`. theta0 is integrated in closed form; with
constant v0 and omega0 so are x0 and y0 (a circular arc); otherwise x0 and y0 are integrated step by step with
5-point Gauss-Legendre quadrature of v0(t) cos/sin theta0(t) (exact theta0, error far below 1e-12 at dt = 1 ms).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.law import reference_z20, unicycle_step

# Columns of a reference table (one row per step).
X0, Y0, THETA0, V0, OMEGA0 = range(5)
REFERENCE_FIELDS = ("x0_m", "y0_m", "theta0_rad", "v0_m_s", "omega0_rad_s")

_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(5)


@dataclass(frozen=True)
class Signal:
    """value(t) = mean + sum(amplitude * sin(frequency_rad_s * t + phase_rad))."""

    mean: float
    terms: tuple[tuple[float, float, float], ...] = ()

    @property
    def is_constant(self) -> bool:
        return all(a == 0.0 or w == 0.0 for a, w, _ in self.terms)

    def value(self, t):
        t = np.asarray(t, dtype=np.float64)
        out = np.full(t.shape, float(self.mean))
        for a, w, ph in self.terms:
            out = out + a * np.sin(w * t + ph)
        return out

    def derivative(self, t):
        t = np.asarray(t, dtype=np.float64)
        out = np.zeros(t.shape)
        for a, w, ph in self.terms:
            out = out + a * w * np.cos(w * t + ph)
        return out

    def integral(self, t):
        """The integral of value() from 0 to t, in closed form."""
        t = np.asarray(t, dtype=np.float64)
        out = self.mean * t
        for a, w, ph in self.terms:
            if w == 0.0:
                out = out + a * np.sin(ph) * t
            else:
                out = out + (a / w) * (np.cos(ph) - np.cos(w * t + ph))
        return out

    def constant_value(self) -> float:
        return float(self.value(0.0))


@dataclass(frozen=True)
class ReferenceSpec:
    v0: Signal  # m/s
    omega0: Signal  # rad/s
    initial: tuple[float, float, float]  # x0(0) [m], y0(0) [m], theta0(0) [rad]

    def theta0(self, t):
        return self.initial[2] + self.omega0.integral(t)


def reference_table(ref: ReferenceSpec, dt_s: float, steps: int) -> np.ndarray:
    """q0, v0, omega0 at t_k = k dt for k = 0..steps: an array (steps + 1, 5) with columns X0..OMEGA0.

    The simulator and the reference process both call this, so they publish the very same numbers."""
    t = np.arange(steps + 1, dtype=np.float64) * dt_s
    out = np.empty((steps + 1, 5))
    out[:, THETA0] = ref.theta0(t)
    out[:, V0] = ref.v0.value(t)
    out[:, OMEGA0] = ref.omega0.value(t)
    x00, y00, th00 = ref.initial
    if ref.v0.is_constant and ref.omega0.is_constant:
        # one exact arc from the start to every t_k: the unicycle step of eq. (1) with dt = t_k
        out[:, X0], out[:, Y0], _ = unicycle_step(x00, y00, th00, ref.v0.constant_value(),
                                                  ref.omega0.constant_value(), t)
        return out
    # Gauss-Legendre on every step [t_k, t_k + dt], accumulated.
    dx = np.zeros(steps + 1)
    dy = np.zeros(steps + 1)
    chunk = 1 << 16
    for k0 in range(0, steps, chunk):
        k = np.arange(k0, min(k0 + chunk, steps))
        tau = (k[:, None] + 0.5 * (_GL_NODES[None, :] + 1.0)) * dt_s
        speed = ref.v0.value(tau)
        heading = ref.theta0(tau)
        dx[k + 1] = 0.5 * dt_s * (speed * np.cos(heading)) @ _GL_WEIGHTS
        dy[k + 1] = 0.5 * dt_s * (speed * np.sin(heading)) @ _GL_WEIGHTS
    out[:, X0] = x00 + np.cumsum(dx)
    out[:, Y0] = y00 + np.cumsum(dy)
    return out


def z20_series(table: np.ndarray, k3: float) -> np.ndarray:
    return reference_z20(table[:, X0], table[:, Y0], table[:, THETA0], table[:, OMEGA0], k3)


@dataclass(frozen=True)
class ReferenceBounds:
    """What Remark 2 and Assumption 1 ask of the reference over a run."""

    max_theta0_ddot: float  # max |theta0''| [rad/s^2]: Remark 2 asks rho1 >= this
    max_z20_dot: float  # max |z20'|: Remark 2 asks rho2 >= this
    excitation_window_s: float  # T of Assumption 1
    min_excitation: float  # min over t of int_t^{t+T} omega0^2
    max_abs_v0: float = 0.0  # max |v0| [m/s]: every robot must drive this fast to follow (the pattern translates)
    max_abs_omega0: float = 0.0  # max |omega0| [rad/s]


def reference_bounds(ref: ReferenceSpec, dt_s: float, steps: int, k3: float) -> ReferenceBounds:
    table = reference_table(ref, dt_s, steps)
    t = np.arange(steps + 1) * dt_s
    theta_ddot = ref.omega0.derivative(t)
    z20 = z20_series(table, k3)
    z20_dot = np.gradient(z20, dt_s) if steps >= 1 else np.zeros(1)
    # Assumption 1's window: the slowest period of omega0, at least 1 s, at most the run.
    periods = [2 * np.pi / abs(w) for a, w, _ in ref.omega0.terms if a != 0.0 and w != 0.0]
    duration = steps * dt_s
    window = min(duration, max([1.0, *periods])) if duration > 0 else 0.0
    w_steps = max(1, int(round(window / dt_s)))
    sq = np.concatenate([[0.0], np.cumsum(table[:-1, OMEGA0] ** 2 * dt_s)])
    if w_steps <= steps:
        excitation = float(np.min(sq[w_steps:] - sq[:-w_steps]))
    else:
        excitation = float(sq[-1])
    return ReferenceBounds(
        max_theta0_ddot=float(np.max(np.abs(theta_ddot))),
        max_z20_dot=float(np.max(np.abs(z20_dot))),
        excitation_window_s=float(window),
        min_excitation=excitation,
        max_abs_v0=float(np.max(np.abs(table[:, V0]))),
        max_abs_omega0=float(np.max(np.abs(table[:, OMEGA0]))),
    )
