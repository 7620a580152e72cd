"""A scenario as frozen dataclasses, and the invariants every scenario keeps (a connected graph at every time,
an informed robot present): what the parser builds and every other part reads."""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any

import numpy as np

from swarm.communication import Communication
from swarm.graph import components, neighbourhood
from swarm.law import NO_LIMITS, Gains, Limits, Neighbourhood
from swarm.membership import Membership, shift
from swarm.network import Network
from swarm.reference import ReferenceBounds, ReferenceSpec, reference_bounds
from swarm.safety import Safety

DEFAULT_RECORD_INTERVAL_S = 0.01
# What Scenario.replace calls: swarm.scenarios.paths.replaced, which writes the scenario back, edits it and parses
# it again. The package puts it here when it is imported (the model knows no parser: the parser imports the model).
EDITOR: list = []
DEFAULT_WEIGHT = 2.0
_STEP_TOLERANCE = 1e-6  # how far from an integer number of steps a time may be (in steps)


TOP_FIELDS = ("name", "duration", "dt", "record_interval", "gains", "limits", "reference", "robots", "topology",
              "safety", "network", "communication")
LIMITS_FIELDS = ("v_max", "omega_max")
GAINS_FIELDS = ("k1", "k2", "k3", "rho1", "rho2", "boundary_layer")
# gains.rho_adaptive's fields and their defaults (`rho_adaptive = true` takes them all; docs/equations.md says why)
RHO_ADAPTIVE_DEFAULTS = {"rate": 3.0, "dead_zone": 2.0, "leak": 0.0}
REFERENCE_FIELDS = ("v0", "omega0", "initial")
ROBOT_FIELDS = ("id", "offset", "initial", "informed", "active")
TOPOLOGY_FIELDS = ("weight", "schedule", "period", "graphs")
SAFETY_FIELDS = ("radius", "sensing_range", "gain", "lookahead", "arena")


class ScenarioError(ValueError):
    """A scenario that cannot be run; the message names the field, the value and what would be valid."""


@dataclass(frozen=True)
class RobotSpec:
    id: int
    offset: tuple[float, float]  # (p_jx, p_jy) [m] of the pattern, centred
    initial: tuple[float, float, float]  # x [m], y [m], theta [rad] at t = 0
    informed: float = 0.0  # a_j; 0 = does not hear the reference
    active: tuple[tuple[float, float], ...] | None = None  # [t_start, t_end) [s] intervals; None = the whole run


@dataclass(frozen=True)
class Graph:
    name: str
    edges: tuple[tuple[int, int, float], ...]  # undirected (robot id, robot id, b_ji)


@dataclass(frozen=True)
class Topology:
    weight: float
    graphs: tuple[Graph, ...]
    schedule: tuple[tuple[float, str], ...]  # (start [s], graph name), starts increasing from 0
    period: float | None  # [s]; the schedule repeats with this period


@dataclass(frozen=True)
class Scenario:
    name: str
    duration: float  # [s]
    dt: float  # [s] control and integration step
    record_interval: float  # [s] trajectory sampling period
    gains: Gains
    reference: ReferenceSpec
    robots: tuple[RobotSpec, ...]
    topology: Topology
    limits: Limits = NO_LIMITS  # actuator limits (saturation of the law's v and omega); none by default
    safety: Safety | None = None  # the safety filter (swarm.safety); None: the paper's law alone
    network: Network | None = None  # the network as a model (swarm.network); None: every message read at once
    # range-limited communication (swarm.communication); None: every robot hears its graph neighbours at any range
    communication: Communication | None = None
    notices: tuple[str, ...] = field(default=(), compare=False)  # what was changed on loading (re-centring)

    # ---- derived, computed once ----
    @cached_property
    def filter(self) -> Safety | None:
        """What the law's safety filter keeps: [safety]'s barriers and, with [communication] maintain, the kept
        edges within range (a filter of the connectivity barrier alone when there is no [safety])."""
        c = self.communication
        if c is None or not c.maintain:
            return self.safety
        base = self.safety or Safety(radius=0.0, sensing_range=0.0, gain=c.gain, lookahead=c.lookahead)
        return replace(base, keep=c.keep)

    @cached_property
    def robot_ids(self) -> tuple[int, ...]:
        return tuple(r.id for r in self.robots)

    @cached_property
    def index_of(self) -> dict[int, int]:
        return {rid: k for k, rid in enumerate(self.robot_ids)}

    @cached_property
    def offsets(self) -> np.ndarray:  # (2, m)
        return np.array([r.offset for r in self.robots], dtype=np.float64).reshape(-1, 2).T.copy()

    @cached_property
    def initial_poses(self) -> np.ndarray:  # (3, m)
        return np.array([r.initial for r in self.robots], dtype=np.float64).reshape(-1, 3).T.copy()

    @cached_property
    def informed(self) -> np.ndarray:  # (m,) a_j
        return np.array([r.informed for r in self.robots], dtype=np.float64)

    @property
    def steps(self) -> int:
        return steps_of(self.duration, self.dt, "duration")

    @property
    def record_every(self) -> int:
        return steps_of(self.record_interval, self.dt, "record_interval")

    def record_steps(self) -> np.ndarray:
        """Steps at which the trajectory is sampled: every record_interval, and the final step."""
        k = np.arange(0, self.steps + 1, self.record_every)
        if k[-1] != self.steps:
            k = np.append(k, self.steps)
        return k

    @cached_property
    def schedule(self) -> Schedule:
        return Schedule(
            starts=tuple(steps_of(s, self.dt, "topology.schedule") for s, _ in self.topology.schedule),
            names=tuple(name for _, name in self.topology.schedule),
            period=None if self.topology.period is None else steps_of(self.topology.period, self.dt, "topology.period"),
        )

    @cached_property
    def _neighbourhoods(self) -> dict[str, Neighbourhood]:
        return {g.name: self.neighbourhood_of(g) for g in self.topology.graphs}

    def neighbourhood(self, name: str) -> Neighbourhood:
        """The CSR neighbour lists of one of the scenario's graphs (built once)."""
        return self._neighbourhoods[name]

    def neighbourhood_of(self, graph: Graph) -> Neighbourhood:
        """CSR neighbour lists of any graph over this scenario's robots (indices in file order)."""
        idx = self.index_of
        edges = np.array([(idx[i], idx[j], w) for i, j, w in graph.edges], dtype=np.float64).reshape(-1, 3)
        return neighbourhood(len(self.robots), edges)

    def neighbours_in(self, nb: Neighbourhood, robot_id: int) -> tuple[tuple[int, float], ...]:
        """(neighbour id, b_ji) of one robot, in the order the law sums them."""
        src, weight = nb.row(self.index_of[robot_id])
        return tuple((self.robot_ids[int(i)], float(w)) for i, w in zip(src, weight))

    def neighbours_of(self, name: str, robot_id: int) -> tuple[tuple[int, float], ...]:
        return self.neighbours_in(self.neighbourhood(name), robot_id)

    # ---- membership ----------------------------------------------------------------------------------------
    @cached_property
    def membership(self) -> Membership:
        """Who is active when, in steps (robots without `active` are active for the whole run)."""
        steps = self.steps
        return Membership(tuple(((0, steps),) if r.active is None else
                                tuple((steps_of(a, self.dt, f"robots[{k}].active"),
                                       steps_of(b, self.dt, f"robots[{k}].active")) for a, b in r.active)
                                for k, r in enumerate(self.robots)), steps)

    def restricted(self, graph: Graph, active) -> Graph:
        """The graph over the active robots only (an inactive robot has no edges)."""
        if all(active):
            return graph
        on = {rid for rid, a in zip(self.robot_ids, active) if a}
        return Graph(graph.name, tuple(e for e in graph.edges if e[0] in on and e[1] in on))

    def neighbourhood_for(self, name: str, active) -> Neighbourhood:
        """The CSR neighbour lists of a scenario graph restricted to an active set (built once per pair)."""
        active = tuple(bool(a) for a in active)
        if all(active):
            return self.neighbourhood(name)
        key = (name, active)
        cache = self.__dict__.setdefault("_restricted_nb", {})
        if key not in cache:
            graph = next(g for g in self.topology.graphs if g.name == name)
            cache[key] = self.neighbourhood_of(self.restricted(graph, active))
        return cache[key]

    def epochs(self):
        """(start step, end step, graph name, active set) over the run: graph and team constant within each."""
        steps, sched, members = self.steps, self.schedule, self.membership
        k = 0
        while k < steps:
            ends = [x for x in (sched.next_switch(k), members.next_change(k)) if x is not None]
            end = min([steps, *ends])
            yield k, end, sched.graph_at(k), members.active_at(k)
            k = end

    @cached_property
    def reference_bounds(self) -> ReferenceBounds:
        """What Remark 2 and Assumption 1 ask of this run's reference (computed once)."""
        return reference_bounds(self.reference, self.dt, self.steps, self.gains.k3)

    def replace(self, changes: str | Mapping[str, Any], value: Any = None, /) -> Scenario:
        """A new validated Scenario with fields changed by their dotted path, as `swarm sweep --vary` names them:
        `scn.replace("gains.k1", 3.0)` or `scn.replace({"gains.k1": 3.0, "reference.v0.terms.0.0": 2.0})`; a
        value None takes the field or section out (`scn.replace("safety", None)`: no safety filter). Raises ScenarioError (a ValueError) naming the field, as a scenario file's would."""
        if isinstance(changes, str):
            return EDITOR[0](self, {changes: value})
        if value is not None:
            raise TypeError("Scenario.replace: give a path and a value, or one mapping of paths to values")
        return EDITOR[0](self, changes)

    def with_duration(self, duration: float | None) -> Scenario:
        """The same scenario run for `duration` seconds (active intervals cut at the new end)."""
        if duration is None:
            return self
        duration = positive(duration, "--duration")
        steps_of(duration, self.dt, "--duration")
        robots = tuple(r if r.active is None else replace(r, active=_clip(r.active, duration)) for r in self.robots)
        out = replace(self, duration=duration, robots=robots)
        check_membership(out)
        return out


def _clip(intervals, duration: float) -> tuple[tuple[float, float], ...]:
    return tuple((a, min(b, duration)) for a, b in intervals if a < duration)


@dataclass(frozen=True)
class Schedule:
    """The switching schedule in steps: graph `names[k]` from step `starts[k]`, repeating every `period` steps."""

    starts: tuple[int, ...]
    names: tuple[str, ...]
    period: int | None

    def slot_at(self, step: int) -> int:
        phase = step % self.period if self.period else step
        return bisect.bisect_right(self.starts, phase) - 1

    def graph_at(self, step: int) -> str:
        return self.names[self.slot_at(step)]

    def next_switch(self, step: int) -> int | None:
        """The first step after `step` at which the graph may change, or None if it never does."""
        slot = self.slot_at(step)
        if self.period:
            base = step - step % self.period
            nxt = self.starts[slot + 1] if slot + 1 < len(self.starts) else self.period
            return base + nxt
        return self.starts[slot + 1] if slot + 1 < len(self.starts) else None


def steps_of(time_s: float, dt_s: float, name: str) -> int:
    ratio = time_s / dt_s
    k = int(round(ratio))
    if abs(ratio - k) > _STEP_TOLERANCE:
        raise ScenarioError(f"{name}: {time_s!r} s is not a whole number of steps of dt = {dt_s!r} s")
    return k



def check_membership(scn: Scenario) -> None:
    """At every time at least one informed robot is active, and the graph in use restricted to the active robots
    is connected (Theorem 2 over the robots present). Raises ScenarioError naming the time and the robots."""
    if scn.membership.always_all:
        return
    checked: set = set()
    graphs = {g.name: g for g in scn.topology.graphs}
    for start, _, name, active in scn.epochs():
        t = f"t = {start * scn.dt:g} s"
        if not any(a and r.informed > 0 for a, r in zip(active, scn.robots)):
            raise ScenarioError(f"robots.active: at {t} no informed robot is active (Lemma 4 needs the reference "
                                f"to reach at least one robot present)")
        if (name, active) in checked:
            continue
        checked.add((name, active))
        present = tuple(r for a, r in zip(active, scn.robots) if a)
        check_connected(scn.restricted(graphs[name], active), present,
                        f"robots.active: at {t}, with robots {_id_list({r.id: 0 for r in present})} active")


def membership_notices(scn: Scenario) -> tuple[str, ...]:
    """What the pattern does at each membership change: every active robot's offset shifted by the same vector."""
    out = []
    members = scn.membership
    for k in members.change_steps():
        active = members.active_at(k)
        cx, cy = shift(scn.offsets, active)
        ids = [rid for rid, a in zip(scn.robot_ids, active) if a]
        out.append(f"robots.active: from t = {k * scn.dt:g} s the active robots are {_id_list({i: 0 for i in ids})}; "
                   f"their offsets are shifted by ({-cx + 0.0:.6g}, {-cy + 0.0:.6g}) m so that they sum to zero")
    return tuple(out)

def _id_list(ids: dict[int, int]) -> str:
    keys = list(ids)
    return ", ".join(map(str, keys)) if len(keys) <= 12 else f"{len(keys)} ids from {min(keys)} to {max(keys)}"


def check_connected(graph: Graph, robots: tuple[RobotSpec, ...], where: str) -> None:
    """Theorem 2 needs the graph connected at every time: raise naming the robots that are cut off."""
    ids = [r.id for r in robots]
    if len(ids) < 2:
        return
    index = {rid: k for k, rid in enumerate(ids)}
    ei = [index[i] for i, _, _ in graph.edges]
    ej = [index[j] for _, j, _ in graph.edges]
    comps = components(len(ids), ei, ej)
    if len(comps) > 1:
        main = max(comps, key=len)
        cut = sorted(ids[k] for c in comps if c is not main for k in c)
        shown = ", ".join(map(str, cut[:20])) + (f", ... ({len(cut)} robots)" if len(cut) > 20 else "")
        raise ScenarioError(
            f"{where}: graph {graph.name!r} is disconnected ({len(comps)} components): robots {shown} are cut off "
            f"from the rest (Theorem 2 needs a connected graph at every time)"
        )


# --------------------------------------------------------------------------------------------------------------
# checks that are warnings, not errors


# ---- the validation primitives the parser and the model share: each names its field

def is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def number(v: Any, name: str) -> float:
    if not is_number(v):
        raise ScenarioError(f"{name}: expected a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise ScenarioError(f"{name}: expected a finite number, got {v!r}")
    return v


def positive(v: Any, name: str) -> float:
    x = number(v, name)
    if x <= 0.0:
        raise ScenarioError(f"{name}: must be > 0, got {v!r}")
    return x


def nonnegative(v: Any, name: str) -> float:
    x = number(v, name)
    if x < 0.0:
        raise ScenarioError(f"{name}: must be >= 0, got {v!r}")
    return x
