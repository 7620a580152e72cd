"""The in-process simulator: every robot integrated together by the shared law (numpy and the standard library only).

Step k, for every robot at once: gather the neighbours' exchanged rows of step k (the first N_EXCHANGED rows of the state) over the graph active at step k,
call `law.law_step` with the reference at t_k = k dt, advance to step k + 1. A robot process in lockstep does exactly
the same for its own column, which is why the two agree to floating-point precision.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from swarm.law import N_EXCHANGED, THETA, X, Y, initial_state, law_step
from swarm.membership import SEEDED_ROWS, seed, seed_sources, shifted_offsets
from swarm.reference import OMEGA0, THETA0, X0, Y0, reference_table, z20_series
from swarm.scenario import Scenario


@dataclass
class Trajectory:
    """Samples of a run: `t` (n,) [s]; `x`, `y` (n, m) [m], `theta` (n, m) [rad] with columns in robot file order;
    `ref` (n, 3) = x0, y0, theta0; `active` (n, m) bool: who was in the team at each sample."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    ref: np.ndarray
    active: np.ndarray | None = None


class Recorder:
    """Collects the samples of a run at the scenario's record steps."""

    def __init__(self, scn: Scenario, table: np.ndarray):
        self.steps = scn.record_steps()
        self.table = table
        m = len(scn.robots)
        self.pose = np.empty((3, len(self.steps), m))
        self.next = 0
        self.dt = scn.dt
        self.active = scn.membership.mask(self.steps)

    def due(self, step: int) -> bool:
        return self.next < len(self.steps) and self.steps[self.next] == step

    def record(self, state: np.ndarray) -> None:
        self.pose[:, self.next, :] = state[[X, Y, THETA]]
        self.next += 1

    def trajectory(self) -> Trajectory:
        k = self.steps
        return Trajectory(
            t=k * self.dt,
            x=self.pose[0],
            y=self.pose[1],
            theta=self.pose[2],
            ref=self.table[k][:, [X0, Y0, THETA0]].copy(),
            active=self.active,
        )


def simulate(scn: Scenario, *, progress: Callable[[int], None] | None = None) -> tuple[Trajectory, float]:
    """Run the scenario in-process. Returns the sampled trajectory and the wall time of the integration loop [s].
    `progress(step)` is called now and then with the number of steps done."""
    steps = scn.steps
    table = reference_table(scn.reference, scn.dt, steps)
    z20 = z20_series(table, scn.gains.k3)
    px, py = scn.offsets
    x0, y0, th0 = scn.initial_poses
    state = initial_state(x0, y0, th0)
    informed = scn.informed
    rec = Recorder(scn, table)
    report_every = max(1, steps // 200)
    epochs = scn.epochs()
    active = was_active = tuple(True for _ in scn.robots)
    frozen = None  # columns of the robots not in the team: their state does not move

    started = time.perf_counter()
    switch_at, nb = 0, None
    for k in range(steps):
        if rec.due(k):
            rec.record(state)
        if k == switch_at:
            _, switch_at, name, active = next(epochs)
            nb = scn.neighbourhood_for(name, active)
            if active != was_active:
                px, py = shifted_offsets(scn.offsets, active)
                frozen = None if all(active) else ~np.array(active)
                if k > 0:  # joiners start from their neighbours' estimates, layer by layer (swarm.membership)
                    for j, src in seed_sources(lambda j: nb.row(j)[0].tolist(), was_active, active).items():
                        state[:SEEDED_ROWS, j] = seed([state[:, i] for i in src])
                was_active = active
        old = state
        state, _, _ = law_step(
            state, state[:N_EXCHANGED], nb, informed, table[k, THETA0], table[k, OMEGA0], z20[k], px, py, scn.gains, scn.dt,
            scn.limits,
        )
        if frozen is not None:
            state[:, frozen] = old[:, frozen]
        if progress is not None and k % report_every == 0:
            progress(k)
    wall = time.perf_counter() - started
    rec.record(state)
    if progress is not None:
        progress(steps)
    return rec.trajectory(), wall
