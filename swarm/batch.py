"""Many variants of a scenario in one vectorised run: their robots side by side as the columns of one state array,
each variant's graph a block of one block-diagonal neighbourhood, its gains, limits and reference one value per
column. The law is the one body of `swarm.law`, called once per step for the whole batch; every column's numbers
are those `swarm simulate` gives its variant alone, bit for bit (the law is element by element, and each robot's
neighbour sums add in the same order), which the tests check.

A batch holds variants that step alike: the same number of robots, dt, steps, sampling and switching schedule (or
all a `[communication]` graph, maintained alike), every robot in the team for the whole run, all with `[safety]` or
none, with walls or without (`batchable`, `batch_key`). Others run alone through `swarm.simulator.simulate`. Each
variant's robots sense and hear only each other (swarm.batch_sensing: the pairs, distances and order the variant
alone finds), and the filter reads its parameters per column (swarm.batch_sensing.SafetyColumns). Variants with
a `[network]` batch with the others: a batch with one steps through the network model (swarm.network) for all its
columns, the variants without it on the ideal network (the same bits).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from swarm.batch_sensing import BatchLinks, BatchSensing, SafetyColumns, batch_sensed
from swarm.law import RHO1, RHO2, THETA, Gains, Limits, Neighbourhood, X, Y, initial_state, law_step_sums
from swarm.network import LinkState
from swarm.reference import OMEGA0, THETA0, X0, Y0, reference_table, z20_series
from swarm.safety import SafetyLog, Sensed
from swarm.scenarios import Scenario
from swarm.simulator import BlockStepper, Trajectory, link_pairs, networked_sums, simulate


def batchable(scn: Scenario) -> bool:
    return scn.membership.always_all


def batch_key(scn: Scenario) -> tuple:
    """Variants with equal keys can share a batch."""
    s, f, c = scn.schedule, scn.safety, scn.communication
    graph = (s.starts, s.names, s.period) if c is None else ("proximity", c.maintain)
    filtered = None if scn.filter is None else (f is not None, f is not None and f.arena is not None,
                                                 math.isfinite(scn.limits.omega_max))
    return (len(scn.robots), scn.dt, scn.steps, scn.record_every, graph, filtered)


def _per_column(scns: list[Scenario], values) -> np.ndarray:
    m = len(scns[0].robots)
    return np.repeat(np.asarray(values, dtype=np.float64), m)


def _gains(scns: list[Scenario]) -> Gains:
    return Gains(**{f.name: _per_column(scns, [getattr(s.gains, f.name) for s in scns])
                    for f in dataclasses.fields(Gains)})


def _limits(scns: list[Scenario]) -> Limits:
    return Limits(v_max=_per_column(scns, [s.limits.v_max for s in scns]),
                  omega_max=_per_column(scns, [s.limits.omega_max for s in scns]))


class _Samples:
    """What a batch keeps of its run, every column: the recorded poses (and rho), the largest commands, the
    samples its filter acted at and its counts; then each variant's trajectory of them."""

    def __init__(self, m: int, records: int, n: int, adaptive: bool, filtered: bool, track_commands: bool):
        self.m, self.track = m, track_commands
        self.pose = np.empty((3, records, n))
        self.rho = np.empty((2, records, n)) if adaptive else None
        self.peak = np.zeros((2, n))
        self.filtering = np.zeros((records, n), dtype=bool) if filtered else None
        self.counts = SafetyLog(n)  # the filter's acting and infeasible steps, per column

    def take(self, r: int, state: np.ndarray) -> None:
        self.pose[:, r] = state[[X, Y, THETA]]
        if self.rho is not None:
            self.rho[:, r] = state[[RHO1, RHO2]]

    def stepped(self, recorded: int | None, v: np.ndarray, w: np.ndarray, sensed: Sensed | None) -> None:
        """A step's commands, and what the filter did (`recorded`: the sample of this step, if one)."""
        if sensed is not None:
            self.counts.filtered(sensed)
            if recorded is not None:  # whose filter changed the command of the recorded step
                self.filtering[recorded] = sensed.acting
        if self.track:
            np.maximum(self.peak[0], np.abs(v), out=self.peak[0])
            np.maximum(self.peak[1], np.abs(w), out=self.peak[1])

    def trajectory(self, b: int, s: Scenario, table: np.ndarray, record: np.ndarray, links, sensing, comm):
        """Variant b's trajectory, as `simulate` of it alone gives it."""
        cols = slice(b * self.m, (b + 1) * self.m)
        traj = Trajectory(t=record * s.dt, x=self.pose[0][:, cols].copy(), y=self.pose[1][:, cols].copy(),
                          theta=self.pose[2][:, cols].copy(), ref=table[record][:, [X0, Y0, THETA0]].copy(),
                          active=s.membership.mask(record),
                          filtering=None if self.filtering is None else self.filtering[:, cols].copy())
        if self.rho is not None and s.gains.adaptive:
            traj.rho = self.rho[:, :, cols].copy()
        if self.track:
            traj.max_command = (float(self.peak[0, cols].max()), float(self.peak[1, cols].max()))
        if s.network is not None:
            traj.network = links.figures(s.robot_ids, cols)
        if self.filtering is not None:
            log = sensing.logs[b] if sensing is not None else SafetyLog(self.m)
            traj.safety = dataclasses.replace(log, acting=self.counts.acting[cols].copy(),
                                              infeasible=self.counts.infeasible[cols].copy())
        if comm is not None:
            traj.graph = comm.log_of(b)
        return traj


def simulate_batch(scns: list[Scenario], *, track_commands: bool = True,
                   stepper: BlockStepper | None = None) -> list[Trajectory]:
    """Run variants that share a `batch_key` together; returns each one's trajectory (with `max_command` if
    `track_commands`); `stepper`: how the columns are spread over the cores (as simulate's). The loop of
    `swarm.simulator.simulate` over many columns, kept whole for the same reason: its step reads in the
    simulator's order."""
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
    stepper = BlockStepper(state.shape[1]) if stepper is None else stepper
    graphs: dict[str, Neighbourhood] = {}
    links = None
    if any(s.network is not None for s in scns):
        ids = np.concatenate([s.robot_ids for s in scns])
        pairs = [(i + b * m, j + b * m) for b, s in enumerate(scns) for i, j in link_pairs(s)]
        links = LinkState([s.network for s in scns], m, ids, state, pairs)
    edge_links: dict[str, tuple] = {}
    safety = None if first.filter is None else SafetyColumns.of([s.filter for s in scns], m)
    sensing = None if first.safety is None else BatchSensing(scns)
    comm = None if first.communication is None else BatchLinks(scns)
    nb = None
    samples = _Samples(m, len(record), state.shape[1], gains.adaptive, safety is not None, track_commands)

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
                samples.take(r, state)
                r += 1
            if comm is None:
                name = sched.graph_at(k)
                nb = graph(name)
            else:  # each variant's graph of this step, from its poses
                if comm.update(state[X], state[Y]) or nb is None:
                    nb = stepper.prepare(comm.neighbourhood())
                if due:
                    comm.record(k * first.dt)
            ref = np.repeat(theta0[k], m), np.repeat(omega0[k], m), np.repeat(z20[k], m)
            sensed = None if safety is None else batch_sensed(k, state, safety, sensing, comm)
            if links is None:
                state, v, w = stepper.step_commands(state, nb, informed, *ref, px, py, gains, first.dt, limits,
                                                    safety, sensed)
            else:
                sums, degree = networked_sums(links, k, state, nb, edge_links[name], None)
                state, v, w = law_step_sums(state, sums, degree, informed, *ref, px, py, gains, first.dt, limits,
                                            None, safety, sensed)
            samples.stepped(r - 1 if due else None, v, w, sensed)
    finally:
        stepper.close()
    samples.take(r, state)
    if comm is not None:  # the final sample: the graph of the last step
        comm.record(steps * first.dt)
    return [samples.trajectory(b, s, table, record, links, sensing, comm) for b, (s, table) in
            enumerate(zip(scns, tables))]
