"""Many variants of a scenario in one vectorised run: their robots side by side as the columns of one state array,
each variant's graph a block of one block-diagonal neighbourhood, its gains, limits and reference one value per
column. The law is the one body of `swarm.law`, called once per step for the whole batch; every column's numbers
are those `swarm simulate` gives its variant alone, bit for bit (the law is element by element, and each robot's
neighbour sums add in the same order), which the tests check.

A batch holds variants that step alike: the same number of robots, dt, steps, sampling and switching schedule,
every robot in the team for the whole run, no `[communication]` (its graph is each variant's own, step by step),
all with `[safety]` or none, with walls or without (`batchable`, `batch_key`). Others run alone through
`swarm.simulator.simulate`. With `[safety]` each variant's robots sense only each other (`BatchSensing`: the pairs,
distances and order the variant alone finds), and the filter reads its parameters per column
(swarm.safety.SafetyColumns). Variants with a `[network]` batch with the others: a batch with one steps through the
network model (swarm.network) for all its columns, the variants without it on the ideal network (the same bits).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from swarm.law import RHO1, RHO2, THETA, Gains, Limits, Neighbourhood, X, Y, initial_state, law_step_sums
from swarm.network import LinkState
from swarm.reference import OMEGA0, THETA0, X0, Y0, reference_table, z20_series
from swarm.safety import (
    ALL_PAIRS_UP_TO,
    SafetyColumns,
    SafetyLog,
    Sensed,
    lookahead_points,
    near_pairs,
    sensed_arrays,
)
from swarm.scenarios import Scenario
from swarm.simulator import BlockStepper, Trajectory, link_pairs, networked_sums, simulate


def batchable(scn: Scenario) -> bool:
    return scn.communication is None and scn.membership.always_all


def batch_key(scn: Scenario) -> tuple:
    """Variants with equal keys can share a batch."""
    s, f = scn.schedule, scn.safety
    kind = None if f is None else (f.arena is not None, math.isfinite(scn.limits.omega_max))
    return (len(scn.robots), scn.dt, scn.steps, scn.record_every, s.starts, s.names, s.period, kind)


def _per_column(scns: list[Scenario], values) -> np.ndarray:
    m = len(scns[0].robots)
    return np.repeat(np.asarray(values, dtype=np.float64), m)


def _gains(scns: list[Scenario]) -> Gains:
    return Gains(**{f.name: _per_column(scns, [getattr(s.gains, f.name) for s in scns])
                    for f in dataclasses.fields(Gains)})


def _limits(scns: list[Scenario]) -> Limits:
    return Limits(v_max=_per_column(scns, [s.limits.v_max for s in scns]),
                  omega_max=_per_column(scns, [s.limits.omega_max for s in scns]))


class BatchSensing:
    """What the robots of variants side by side sense with [safety]: the robots of their own variant within its
    sensing range, the same pairs, distances and order as `swarm.simulator.sense` finds for the variant alone
    (every pair of a variant up to ALL_PAIRS_UP_TO robots, else its cell list); each variant's SafetyLog."""

    def __init__(self, scns: list[Scenario]):
        self.m, self.b = m, b = len(scns[0].robots), len(scns)
        self.reach = [s.safety.sensing_range for s in scns]
        self.reach2 = np.repeat(np.array([r * r for r in self.reach]), m)
        self.logs = [SafetyLog(m) for _ in scns]
        self.counts = SafetyLog(m * b)  # the filter's acting and infeasible steps, per column
        self.pairs_i = self.pairs_j = None
        if m <= ALL_PAIRS_UP_TO:  # near_pairs' order: rows i, then j
            i, j = np.nonzero(~np.eye(m, dtype=bool))
            offset = (np.arange(b) * m)[:, None]
            self.pairs_i, self.pairs_j = (i + offset).ravel(), (j + offset).ravel()

    def near(self, x: np.ndarray, y: np.ndarray):
        """(i, j, d2) of every variant's pairs within its range, sorted by i then j (variant by variant)."""
        if self.pairs_i is not None:
            i, j = self.pairs_i, self.pairs_j
            dx, dy = x[i] - x[j], y[i] - y[j]
            d2 = dx * dx + dy * dy
            keep = d2 <= self.reach2[i]
            return i[keep], j[keep], d2[keep]
        m, parts = self.m, []
        for v in range(self.b):
            i, j, d2 = near_pairs(x[v * m:(v + 1) * m], y[v * m:(v + 1) * m], self.reach[v])
            parts.append((i + v * m, j + v * m, d2))
        return tuple(np.concatenate(p) for p in zip(*parts))

    def sense(self, step: int, state: np.ndarray, safety: SafetyColumns) -> Sensed:
        x, y, theta = state[X], state[Y], state[THETA]
        px, py = lookahead_points(x, y, np.cos(theta), np.sin(theta), safety.lookahead)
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

    def log_of(self, v: int) -> SafetyLog:
        """Variant v's SafetyLog, as its run alone keeps it."""
        cols = slice(v * self.m, (v + 1) * self.m)
        log = self.logs[v]
        return dataclasses.replace(log, acting=self.counts.acting[cols].copy(),
                                   infeasible=self.counts.infeasible[cols].copy())


def simulate_batch(scns: list[Scenario], *, track_commands: bool = True,
                   stepper: BlockStepper | None = None) -> list[Trajectory]:
    """Run variants that share a `batch_key` together; returns each one's trajectory (with `max_command` if
    `track_commands`); `stepper`: how the columns are spread over the cores (as simulate's). The loop of `swarm.simulator.simulate` over many columns, kept whole for the same reason: its
    step reads in the simulator's order."""
    if len({batch_key(s) for s in scns}) != 1 or not all(batchable(s) for s in scns):
        raise ValueError("simulate_batch: the variants do not share a batch key (swarm.batch.batch_key)")
    if len(scns) == 1:
        return [simulate(scns[0], track_commands=track_commands)[0]]
    first = scns[0]
    m, steps = len(first.robots), first.steps
    tables = [reference_table(s.reference, s.dt, steps) for s in scns]
    z20 = np.stack([z20_series(t, s.gains.k3) for t, s in zip(tables, scns)], axis=1)  # (steps, B)
    theta0 = np.stack([t[:, THETA0] for t in tables], axis=1)
    omega0 = np.stack([t[:, OMEGA0] for t in tables], axis=1)
    state = np.concatenate([initial_state(*s.initial_poses, s.gains) for s in scns], axis=1)
    informed = np.concatenate([s.informed for s in scns])
    px = np.concatenate([s.offsets[0] for s in scns])
    py = np.concatenate([s.offsets[1] for s in scns])
    gains, limits = _gains(scns), _limits(scns)
    record = first.record_steps()
    pose = np.empty((3, len(record), state.shape[1]))
    rho = np.empty((2, len(record), state.shape[1])) if gains.adaptive else None
    peak = np.zeros((2, state.shape[1]))
    stepper = BlockStepper(state.shape[1]) if stepper is None else stepper
    graphs: dict[str, Neighbourhood] = {}
    links = None
    if any(s.network is not None for s in scns):
        ids = np.concatenate([s.robot_ids for s in scns])
        pairs = [(i + b * m, j + b * m) for b, s in enumerate(scns) for i, j in link_pairs(s)]
        links = LinkState([s.network for s in scns], m, ids, state, pairs)
    edge_links: dict[str, tuple] = {}
    safety = None if first.safety is None else SafetyColumns.of([s.filter for s in scns], m)
    sensing = None if safety is None else BatchSensing(scns)
    filtering = None if safety is None else np.zeros((len(record), state.shape[1]), dtype=bool)

    def graph(name: str) -> Neighbourhood:
        if name not in graphs:
            graphs[name] = stepper.prepare(Neighbourhood.stacked([s.neighbourhood(name) for s in scns]))
            if links is not None:
                edge_links[name] = links.links(graphs[name])
        return graphs[name]

    sched, r = first.schedule, 0
    try:
        for k in range(steps):
            due = r < len(record) and record[r] == k
            if due:
                pose[:, r] = state[[X, Y, THETA]]
                if rho is not None:
                    rho[:, r] = state[[RHO1, RHO2]]
                r += 1
            name = sched.graph_at(k)
            nb = graph(name)
            ref = np.repeat(theta0[k], m), np.repeat(omega0[k], m), np.repeat(z20[k], m)
            sensed = None if sensing is None else sensing.sense(k, state, safety)
            if links is None:
                state, v, w = stepper.step_commands(state, nb, informed, *ref, px, py, gains, first.dt, limits,
                                                    safety, sensed)
            else:
                sums, degree = networked_sums(links, k, state, nb, edge_links[name], None)
                state, v, w = law_step_sums(state, sums, degree, informed, *ref, px, py, gains, first.dt, limits,
                                            None, safety, sensed)
            if sensed is not None:
                sensing.counts.filtered(sensed)
                if due:  # whose filter changed the command of the recorded step
                    filtering[r - 1] = sensed.acting
            if track_commands:
                np.maximum(peak[0], np.abs(v), out=peak[0])
                np.maximum(peak[1], np.abs(w), out=peak[1])
    finally:
        stepper.close()
    pose[:, r] = state[[X, Y, THETA]]
    if rho is not None:
        rho[:, r] = state[[RHO1, RHO2]]
    out = []
    for b, (s, table) in enumerate(zip(scns, tables)):
        cols = slice(b * m, (b + 1) * m)
        traj = Trajectory(t=record * s.dt, x=pose[0][:, cols].copy(), y=pose[1][:, cols].copy(),
                          theta=pose[2][:, cols].copy(), ref=table[record][:, [X0, Y0, THETA0]].copy(),
                          active=s.membership.mask(record),
                          filtering=None if filtering is None else filtering[:, cols].copy())
        if rho is not None and s.gains.adaptive:
            traj.rho = rho[:, :, cols].copy()
        if track_commands:
            traj.max_command = (float(peak[0, cols].max()), float(peak[1, cols].max()))
        if s.network is not None:
            traj.network = links.figures(s.robot_ids, cols)
        if sensing is not None:
            traj.safety = sensing.log_of(b)
        out.append(traj)
    return out
