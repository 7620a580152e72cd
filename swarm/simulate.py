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
from swarm.reference import OMEGA0, THETA0, X0, Y0, reference_table, z20_series
from swarm.scenario import Scenario


@dataclass
class Trajectory:
    """Samples of a run: `t` (n,) [s]; `x`, `y` (n, m) [m], `theta` (n, m) [rad] with columns in robot file order;
    `ref` (n, 3) = x0, y0, theta0."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    ref: np.ndarray


class Recorder:
    """Collects the samples of a run at the scenario's record steps."""

    def __init__(self, scn: Scenario, table: np.ndarray):
        self.steps = scn.record_steps()
        self.table = table
        m = len(scn.robots)
        self.pose = np.empty((3, len(self.steps), m))
        self.next = 0
        self.dt = scn.dt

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
    schedule = scn.schedule
    neighbourhoods = {name: scn.neighbourhood(name) for name in set(schedule.names)}
    rec = Recorder(scn, table)
    report_every = max(1, steps // 200)

    started = time.perf_counter()
    switch_at, nb = 0, None
    for k in range(steps):
        if rec.due(k):
            rec.record(state)
        if k == switch_at:
            nb = neighbourhoods[schedule.graph_at(k)]
            nxt = schedule.next_switch(k)
            switch_at = steps if nxt is None else nxt
        state, _, _ = law_step(
            state, state[:N_EXCHANGED], nb, informed, table[k, THETA0], table[k, OMEGA0], z20[k], px, py, scn.gains, scn.dt
        )
        if progress is not None and k % report_every == 0:
            progress(k)
    wall = time.perf_counter() - started
    rec.record(state)
    if progress is not None:
        progress(steps)
    return rec.trajectory(), wall
