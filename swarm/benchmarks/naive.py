"""A straightforward numpy transcription of the law, one array expression per term of the equations and
`np.bincount` for every graph sum: the baseline that `swarm.law.law_step` is measured against, and a second,
independent reading of the equations that the tests compare it with."""

from __future__ import annotations

import numpy as np

from swarm.law import Gains


def graph_sum(dst, src, w, q, n):
    """sum_{i in N_j} b_ji (q_j - q_i) over directed edges (dst j <- src i)."""
    return np.bincount(dst, weights=w * (q[dst] - q[src]), minlength=n)


def naive_step(state, dst, src, w, a, theta0, omega0, z20, px, py, gains: Gains, dt):
    zeta1, zh1, zh2, uh1_prev, zh3, x, y, th = state[:8]
    n = x.shape[0]
    k1, k2, k3, rho1, rho2 = gains.k1, gains.k2, gains.k3, gains.rho1, gains.rho2
    sign = (lambda s: np.clip(s / gains.boundary_layer, -1, 1)) if gains.boundary_layer > 0 else np.sign

    z1 = th  # (8)
    z3 = (x - px) * np.sin(th) - (y - py) * np.cos(th)  # (8)
    uh1 = zeta1 - graph_sum(dst, src, w, zh1, n) - a * (zh1 - theta0)  # (20)
    s1 = graph_sum(dst, src, w, zeta1, n) + a * (zeta1 - omega0)  # (21), sign corrected
    dzeta1 = -graph_sum(dst, src, w, zeta1, n) - a * (zeta1 - omega0) - rho1 * sign(s1)  # (21)
    s2 = graph_sum(dst, src, w, zh2, n) + a * (zh2 - z20)  # (22), sign corrected
    uh2 = -graph_sum(dst, src, w, zh2, n) - a * (zh2 - z20) - rho2 * sign(s2)  # (22)
    u1 = -k1 * (z1 - zh1) + uh1  # (29)
    z2 = (x - px) * np.cos(th) + (y - py) * np.sin(th) + k3 * u1 * ((x - px) * np.sin(th) - (y - py) * np.cos(th))  # (8)
    duh1 = dzeta1 - np.bincount(dst, weights=w * (uh1[dst] - uh1_prev[src]), minlength=n) - a * (uh1 - omega0)
    du1 = -k1 * (u1 - uh1) + duh1  # d/dt (29)
    u2 = -k2 * (z2 - zh2) + uh2 - k3 * du1 * z3 - k3 * u1**2 * z2 + k3**2 * u1**3 * z3  # (30), corrected
    v = u2 + u1 * z3  # (8)
    omega = u1
    new = np.empty_like(state)
    new[0] = zeta1 + dt * dzeta1
    new[1] = zh1 + dt * uh1  # (16)
    new[2] = zh2 + dt * uh2  # (17)
    new[3] = uh1
    c = k3 * uh1**2
    new[4] = np.where(c * dt < 1e-12, zh3 + dt * uh1 * zh2, np.exp(-c * dt) * zh3 + (1 - np.exp(-c * dt)) / np.where(c > 0, c, 1) * uh1 * zh2)  # (18)
    if True:  # (1) exactly over the step, on the arc
        new[5] = x + v * dt * np.sinc(omega * dt / 2 / np.pi) * np.cos(th + omega * dt / 2)
        new[6] = y + v * dt * np.sinc(omega * dt / 2 / np.pi) * np.sin(th + omega * dt / 2)
        new[7] = th + omega * dt
    new[8:] = state[8:]  # the sliding gains, fixed here
    return new, v, omega
