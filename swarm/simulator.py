"""The in-process simulator: every robot integrated together by the shared law (numpy and the standard library only).

Step k, for every robot at once: gather the neighbours' exchanged rows of step k (the first N_EXCHANGED rows of the state) over the graph active at step k,
call `law.law_step` with the reference at t_k = k dt, advance to step k + 1. A robot process in lockstep does exactly
the same for its own column, which is why the two agree to floating-point precision.

A large swarm is stepped in blocks of columns, one per core (`BlockStepper`): numpy releases the GIL inside its
array operations, and every robot's numbers come out the same whichever block it is in (the law is column by
column, and each robot's neighbour sums add in the same order).
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial

import numpy as np

from swarm.communication import GraphLog, Links, both_ways
from swarm.law import (
    N_EXCHANGED,
    RHO1,
    RHO2,
    THETA,
    ZHAT1,
    Neighbourhood,
    X,
    Y,
    initial_state,
    law_step,
    law_step_sums,
)
from swarm.membership import SEEDED_ROWS, seed, seed_sources, shifted_offsets
from swarm.network import LinkState
from swarm.reference import OMEGA0, THETA0, X0, Y0, reference_table, z20_series
from swarm.safety import SafetyLog, Sensed, lookahead_points, sensed_arrays, team_near_pairs
from swarm.scenarios import Scenario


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
    safety: SafetyLog | None = None  # what the safety filter did, when the scenario has [safety]
    filtering: np.ndarray | None = None  # (n, m) bool, with [safety]: whose filter changed the sample step's command
    max_command: tuple[float, float] | None = None  # (max |v| [m/s], max |omega| [rad/s]) over the run, if tracked
    rho: np.ndarray | None = None  # (2, n, m) with adaptive sliding gains: rho1, rho2 of every robot at each sample
    network: dict | None = None  # with [network]: per robot id, its messages sent, suppressed, received, missed
    graph: GraphLog | None = None  # with [communication]: the graph at each sample, the edges added and removed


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
        self.filtering: np.ndarray | None = None
        self.rho = np.empty((2, len(self.steps), m)) if scn.gains.adaptive else None

    def due(self, step: int) -> bool:
        return self.next < len(self.steps) and self.steps[self.next] == step

    def record(self, state: np.ndarray, filtering: np.ndarray | None = None) -> None:
        """The pose of every robot at the due step; `filtering`: whose safety filter acted on that step."""
        self.pose[:, self.next, :] = state[[X, Y, THETA]]
        if self.rho is not None:
            self.rho[:, self.next, :] = state[[RHO1, RHO2]]
        if filtering is not None:
            if self.filtering is None:
                self.filtering = np.zeros(self.pose.shape[1:], dtype=bool)
            self.filtering[self.next] = filtering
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
            filtering=self.filtering,
            rho=self.rho,
        )


PARALLEL_MIN_ROBOTS = 20_000  # below this a step is too short for a second thread to pay for itself
BLOCK_ALIGN = 64  # block bounds on whole cache lines of every row


def usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


class BlockStepper:
    """`law_step` over the whole swarm, in one block of columns per core for a large swarm: the first block on
    the calling thread, the others on a pool; each block reads every robot's exchanged rows and writes only its
    own columns of the next state."""

    def __init__(self, n: int, workers: int | None = None, min_robots: int = PARALLEL_MIN_ROBOTS):
        workers = usable_cores() if workers is None else workers
        blocks = max(1, min(workers, n // max(1, min_robots // 2))) if n >= min_robots else 1
        cuts = [0] + [min(n, round(n * b / blocks / BLOCK_ALIGN) * BLOCK_ALIGN) for b in range(1, blocks)] + [n]
        self.bounds = [(lo, hi) for lo, hi in zip(cuts, cuts[1:]) if hi > lo]
        self.pool = ThreadPoolExecutor(len(self.bounds) - 1) if len(self.bounds) > 1 else None
        self._nb: Neighbourhood | None = None
        self._parts: list[Neighbourhood] = []

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown()

    def prepare(self, nb: Neighbourhood) -> Neighbourhood:
        """Cut a new graph into the blocks' parts (and their neighbour slots) once; returns it."""
        if self.pool is None:
            nb.slots, nb.degree  # noqa: B018 - computed now, cached on the neighbourhood
        elif nb is not self._nb:
            self._nb, self._parts = nb, [nb.rows(lo, hi) for lo, hi in self.bounds]
            for part in self._parts:
                part.slots, part.degree  # noqa: B018
        return nb

    def step(self, state, nb: Neighbourhood, informed, theta0, omega0, z20, px, py, gains, dt, limits,
             safety=None, sensed: Sensed | None = None) -> np.ndarray:
        """One step of every robot; with `safety`, the filter over `sensed` acts (and says where in `sensed`)."""
        return self.step_commands(state, nb, informed, theta0, omega0, z20, px, py, gains, dt, limits, safety,
                                  sensed)[0]

    def step_commands(self, state, nb: Neighbourhood, informed, theta0, omega0, z20, px, py, gains, dt, limits,
                      safety=None, sensed: Sensed | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`step`, and the commands (v, omega) every robot drove with. The reference, gains and limits may be
        one value per column (a batch of variants, swarm.batch)."""
        if self.pool is None:
            return law_step(state, state[:N_EXCHANGED], nb, informed, theta0, omega0, z20, px, py, gains, dt,
                            limits, safety=safety, sensed=sensed)
        self.prepare(nb)
        nxt = np.empty_like(state)
        v, w = np.empty(state.shape[1]), np.empty(state.shape[1])
        source = state[:N_EXCHANGED]
        if sensed is not None:
            sensed.acting, sensed.infeasible = (np.zeros(state.shape[1], dtype=bool) for _ in range(2))

        def block(b: int) -> None:
            lo, hi = self.bounds[b]
            part = None if sensed is None else sensed.block(lo, hi)
            cut = partial(_columns, lo=lo, hi=hi)
            _, v[lo:hi], w[lo:hi] = law_step(
                state[:, lo:hi], source, self._parts[b], informed[lo:hi], cut(theta0), cut(omega0), cut(z20),
                px[lo:hi], py[lo:hi], cut(gains), dt, cut(limits), out=nxt[:, lo:hi], safety=cut(safety), sensed=part)
            if part is not None:
                sensed.acting[lo:hi], sensed.infeasible[lo:hi] = part.acting, part.infeasible

        others = [self.pool.submit(block, b) for b in range(1, len(self.bounds))]
        block(0)
        for f in others:
            f.result()
        return nxt, v, w


def _columns(value, lo: int, hi: int):
    """Columns lo..hi-1 of a per-column value (an array, or a dataclass of them: Gains, Limits, a batch's
    SafetyColumns); a scalar (or a dataclass of scalars) as it is."""
    if isinstance(value, np.ndarray):
        return value[lo:hi]
    fields = dataclasses.fields(value) if dataclasses.is_dataclass(value) and not isinstance(value, type) else ()
    if any(isinstance(getattr(value, f.name), np.ndarray) for f in fields):
        return dataclasses.replace(value, **{f.name: _columns(getattr(value, f.name), lo, hi) for f in fields})
    return value


def link_pairs(scn: Scenario) -> list[tuple[int, int]]:
    """Every directed link (sender index, receiver index) of the scenario's graphs, both ways of each edge."""
    index = scn.index_of
    return sorted({(index[a], index[b]) for g in scn.topology.graphs for i, j, _ in g.edges
                   for a, b in ((i, j), (j, i))})


def networked_sums(links: LinkState, k: int, state: np.ndarray, nb: Neighbourhood,
                   edge_links: tuple[np.ndarray, np.ndarray], active: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Step k through the network model: every robot sends (or its trigger holds back), the messages of step
    k - delay reach their links (or are lost), and each robot's sums are taken over what it holds."""
    links.record_own(k, state[ZHAT1])
    of_edge, in_use = edge_links
    links.send(k, state[:N_EXCHANGED], active, in_use)
    links.deliver(k, in_use)
    return links.sums(k, nb, of_edge, state[ZHAT1])


def sense(state: np.ndarray, scn: Scenario, active: np.ndarray | None, step: int, log: SafetyLog,
          links: Links | None = None) -> Sensed:
    """What every robot's filter senses at a step: with [safety], the look-ahead points of the robots whose
    centres are within its sensing range (a cell list; the log keeps the least distance among them); with
    [communication] maintain, those of the robots at the other end of its kept edges."""
    x, y, theta = state[X], state[Y], state[THETA]
    n = state.shape[1]
    px, py = lookahead_points(x, y, np.cos(theta), np.sin(theta), scn.filter.lookahead)
    if scn.safety is not None:
        i, j, d2 = team_near_pairs(x, y, scn.safety.sensing_range, active)
        log.near(step, i, j, d2)
        sensed = sensed_arrays(n, i, j, px, py)
    else:
        sensed = Sensed.empty(n)
    if links is not None and scn.communication.maintain:
        sensed.keep_points(sensed_arrays(n, *both_ways(*links.kept()), px, py))
    return sensed


def simulate(scn: Scenario, *, progress: Callable[[int], None] | None = None,
             stepper: BlockStepper | None = None, track_commands: bool = False) -> tuple[Trajectory, float]:
    """Run the scenario in-process. Returns the sampled trajectory and the wall time of the integration loop [s].
    `progress(step)` is called now and then with the number of steps done. `stepper`: how the steps are spread
    over the cores (default: one block per core for a large swarm); closed when the run ends. `track_commands`:
    keep the largest |v| and |omega| any robot drove with (the trajectory's `max_command`).

    One loop kept whole (over 60 lines): its lines are a step in the order the robot process runs its own (record,
    epoch, sense, law, freeze the robots out of the team), which the tests compare bit for bit; split, that order
    would no longer read in one place."""
    steps = scn.steps
    table = reference_table(scn.reference, scn.dt, steps)
    z20 = z20_series(table, scn.gains.k3)
    px, py = scn.offsets
    x0, y0, th0 = scn.initial_poses
    state = initial_state(x0, y0, th0, scn.gains)
    informed = scn.informed
    rec = Recorder(scn, table)
    report_every = max(1, steps // 200)
    epochs = scn.epochs()
    was_active = tuple(True for _ in scn.robots)
    frozen = None  # columns of the robots not in the team: their state does not move
    log = None if scn.filter is None else SafetyLog(len(scn.robots))
    comm = scn.communication  # the graph of each step from its poses (swarm.communication)
    graph = None if comm is None else Links(comm, len(scn.robots), scn.offsets)
    graph_log = None if comm is None else GraphLog()
    peak = (0.0, 0.0)
    stepper = BlockStepper(len(scn.robots)) if stepper is None else stepper
    links = None if scn.network is None else LinkState([scn.network], len(scn.robots), scn.robot_ids, state,
                                                       link_pairs(scn))
    edge_links = None

    switch_at = 0

    def enter_epoch(k: int) -> None:
        """Step k starts an epoch: its graph, and the team's change (offsets, frozen columns, joiners' seeds)."""
        nonlocal switch_at, nb, px, py, frozen, was_active, edge_links
        _, switch_at, name, active = next(epochs)
        nb = stepper.prepare(scn.neighbourhood_for(name, active))
        edge_links = None if links is None else links.links(nb)
        if active != was_active:
            px, py = shifted_offsets(scn.offsets, active)
            frozen = None if all(active) else ~np.array(active)
            if k > 0:  # joiners start from their neighbours' estimates, layer by layer (swarm.membership)
                for j, src in seed_sources(lambda j: nb.row(j)[0].tolist(), was_active, active).items():
                    state[:SEEDED_ROWS, j] = seed([state[:, i] for i in src])
            was_active = active

    nb = None
    enter_epoch(0)  # the first graph is set up before the clock starts, as a later one is while it runs
    started = time.perf_counter()
    numpy_errors = np.seterr(over="ignore", invalid="ignore")  # a run that diverges says so: diverged_at_s
    try:
        for k in range(steps):
            due = rec.due(k)
            if due and log is None:
                rec.record(state)
            if k == switch_at and k > 0:
                enter_epoch(k)
            if graph is not None:
                if graph.update(state[X], state[Y], None if frozen is None else ~frozen):
                    nb = stepper.prepare(Neighbourhood.from_edges(len(scn.robots), graph.i, graph.j,
                                                                  np.full(len(graph.i), comm.weight)))
                if due:
                    graph_log.record(k * scn.dt, len(scn.robots), graph.i, graph.j, comm.weight)
            old = state
            sensed = None if log is None else sense(state, scn, None if frozen is None else ~frozen, k, log, graph)
            if links is None:
                state, v, w = stepper.step_commands(state, nb, informed, table[k, THETA0], table[k, OMEGA0], z20[k],
                                                    px, py, scn.gains, scn.dt, scn.limits, scn.filter, sensed)
            else:  # what each robot holds of its neighbours' messages, as the network model delivered them
                sums, degree = networked_sums(links, k, state, nb, edge_links, None if frozen is None else ~frozen)
                state, v, w = law_step_sums(state, sums, degree, informed, table[k, THETA0], table[k, OMEGA0],
                                            z20[k], px, py, scn.gains, scn.dt, scn.limits, None, scn.filter, sensed)
            if track_commands:
                on = slice(None) if frozen is None else ~frozen
                peak = (max(peak[0], float(np.abs(v[on]).max(initial=0.0))),
                        max(peak[1], float(np.abs(w[on]).max(initial=0.0))))
            if frozen is not None:
                state[:, frozen] = old[:, frozen]
            if log is not None:
                among = None if frozen is None else ~frozen
                log.filtered(sensed, among)
                if due:  # the pose before the step, and whether the filter changed its command
                    rec.record(old, sensed.acting if among is None else sensed.acting & among)
            if progress is not None and k % report_every == 0:
                progress(k)
    finally:
        np.seterr(**numpy_errors)
        stepper.close()
    wall = time.perf_counter() - started
    rec.record(state)
    if graph is not None:  # the final sample: the graph of the last step
        graph_log.record(steps * scn.dt, len(scn.robots), graph.i, graph.j, comm.weight)
        graph_log.added, graph_log.removed = graph.added, graph.removed
    if progress is not None:
        progress(steps)
    traj = rec.trajectory()
    traj.safety = log
    traj.graph = graph_log
    traj.network = None if links is None else links.figures(scn.robot_ids)
    if track_commands:
        traj.max_command = peak
    return traj, wall
