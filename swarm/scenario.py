"""Scenario files: TOML parsed once into frozen dataclasses and validated at this boundary.

Every problem raises `ScenarioError` (a `ValueError`) whose message names the field, the value and what would be
valid, e.g. ``robots[3].initial: expected 3 numbers [x_m, y_m, theta_rad], got [1.0, 2.0]``.
"""

from __future__ import annotations

import bisect
import math
import tomllib
from dataclasses import dataclass, field, replace
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from swarm.graph import components, neighbourhood
from swarm.law import NO_LIMITS, Gains, Limits, Neighbourhood
from swarm.membership import Membership, shift
from swarm.reference import ReferenceBounds, ReferenceSpec, Signal, reference_bounds

DEFAULT_RECORD_INTERVAL_S = 0.01
DEFAULT_WEIGHT = 2.0
_STEP_TOLERANCE = 1e-6  # how far from an integer number of steps a time may be (in steps)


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
    notices: tuple[str, ...] = field(default=(), compare=False)  # what was changed on loading (re-centring)

    # ---- derived, computed once ----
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

    def with_duration(self, duration: float | None) -> Scenario:
        """The same scenario run for `duration` seconds (active intervals cut at the new end)."""
        if duration is None:
            return self
        duration = _positive(duration, "--duration")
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


# --------------------------------------------------------------------------------------------------------------
# loading


def builtin_names() -> list[str]:
    return sorted(p.name[: -len(".toml")] for p in resources.files("swarm.scenarios").iterdir() if p.name.endswith(".toml"))


def builtin_text(name: str) -> str:
    if name not in builtin_names():
        raise ScenarioError(f"scenario: {name!r} is not a built-in scenario (built-ins: {', '.join(builtin_names())})")
    return resources.files("swarm.scenarios").joinpath(f"{name}.toml").read_text(encoding="utf-8")


def resolve_text(spec: str) -> tuple[str, str]:
    """A built-in name or a path -> (source label, TOML text)."""
    path = Path(spec)
    if spec in builtin_names() and not path.exists():
        return f"built-in {spec}", builtin_text(spec)
    if not path.exists():
        raise ScenarioError(
            f"scenario: {spec!r} is neither a file nor a built-in scenario (built-ins: {', '.join(builtin_names())})"
        )
    if path.is_dir():
        raise ScenarioError(f"scenario: {spec!r} is a directory, expected a .toml file or a built-in name")
    try:
        return str(path), path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"scenario: cannot read {spec!r}: {exc}") from None


def load_scenario(spec: str) -> Scenario:
    """A built-in name or a TOML file path -> a validated Scenario."""
    source, text = resolve_text(spec)
    return parse_scenario_text(text, source=source)


def parse_scenario_text(text: str, source: str = "<scenario>") -> Scenario:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: TOML syntax error: {exc}") from None
    return parse_scenario_data(data)


# --------------------------------------------------------------------------------------------------------------
# validation helpers: each names its field


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _number(v: Any, name: str) -> float:
    if not _is_number(v):
        raise ScenarioError(f"{name}: expected a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise ScenarioError(f"{name}: expected a finite number, got {v!r}")
    return v


def _positive(v: Any, name: str) -> float:
    x = _number(v, name)
    if x <= 0.0:
        raise ScenarioError(f"{name}: must be > 0, got {v!r}")
    return x


def _nonnegative(v: Any, name: str) -> float:
    x = _number(v, name)
    if x < 0.0:
        raise ScenarioError(f"{name}: must be >= 0, got {v!r}")
    return x


def _vector(v: Any, name: str, labels: tuple[str, ...]) -> tuple[float, ...]:
    if not isinstance(v, list) or len(v) != len(labels):
        raise ScenarioError(f"{name}: expected {len(labels)} numbers [{', '.join(labels)}], got {v!r}")
    return tuple(_number(x, f"{name}[{k}]") for k, x in enumerate(v))


def _table(v: Any, name: str) -> dict:
    if not isinstance(v, dict):
        raise ScenarioError(f"{name}: expected a table, got {v!r}")
    return v


def _no_unknown(table: dict, allowed: tuple[str, ...], name: str) -> None:
    for key in table:
        if key not in allowed:
            where = f"{name}." if name else ""
            raise ScenarioError(f"{where}{key}: unknown field (valid fields: {', '.join(allowed)})")


def _signal(v: Any, name: str) -> Signal:
    if _is_number(v):
        return Signal(mean=_number(v, name))
    if isinstance(v, dict):
        _no_unknown(v, ("mean", "terms"), name)
        mean = _number(v.get("mean", 0.0), f"{name}.mean")
        raw = v.get("terms", [])
        if not isinstance(raw, list):
            raise ScenarioError(f"{name}.terms: expected a list of [amplitude, frequency_rad_s, phase_rad], got {raw!r}")
        terms = tuple(
            _vector(t, f"{name}.terms[{k}]", ("amplitude", "frequency_rad_s", "phase_rad")) for k, t in enumerate(raw)
        )
        return Signal(mean=mean, terms=terms)
    raise ScenarioError(f"{name}: expected a number or {{ mean = ..., terms = [[amplitude, frequency_rad_s, phase_rad]] }}, got {v!r}")


def _robot_id(v: Any, name: str) -> int:
    if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
        raise ScenarioError(f"{name}: expected a positive integer robot id, got {v!r}")
    return v


# --------------------------------------------------------------------------------------------------------------


_TOP = ("name", "duration", "dt", "record_interval", "gains", "limits", "reference", "robots", "topology")
_LIMITS = ("v_max", "omega_max")
_GAINS = ("k1", "k2", "k3", "rho1", "rho2", "boundary_layer")
_REFERENCE = ("v0", "omega0", "initial")
_ROBOT = ("id", "offset", "initial", "informed", "active")
_TOPOLOGY = ("weight", "schedule", "period", "graphs")


def parse_scenario_data(data: dict) -> Scenario:
    """A TOML document (as a dict) -> a validated Scenario. Raises ScenarioError."""
    _no_unknown(data, _TOP, "")
    for key in ("name", "duration", "dt", "reference", "robots", "topology"):
        if key not in data:
            raise ScenarioError(f"{key}: missing (a scenario needs {', '.join(_TOP)})")
    name = data["name"]
    if not isinstance(name, str) or not name.strip():
        raise ScenarioError(f"name: expected a non-empty string, got {name!r}")
    dt = _positive(data["dt"], "dt")
    duration = _positive(data["duration"], "duration")
    steps_of(duration, dt, "duration")
    record_interval = _positive(data.get("record_interval", DEFAULT_RECORD_INTERVAL_S), "record_interval")
    if record_interval < dt:
        raise ScenarioError(f"record_interval: {record_interval!r} s is shorter than dt = {dt!r} s")
    steps_of(record_interval, dt, "record_interval")

    gains = _parse_gains(_table(data.get("gains", {}), "gains"))
    limits = _parse_limits(_table(data.get("limits", {}), "limits"))
    reference = _parse_reference(_table(data["reference"], "reference"))
    robots, notices = _parse_robots(data["robots"])
    topology = _parse_topology(_table(data["topology"], "topology"), robots, dt)
    if not any(r.informed > 0 for r in robots):
        raise ScenarioError(
            "robots: no informed robot (set informed = a_j > 0 on at least one robot: Lemma 4 needs the reference "
            "to reach at least one robot)"
        )
    for k, r in enumerate(robots):
        if r.active is not None:
            _check_intervals(r.active, f"robots[{k}].active", duration, dt)
    scn = Scenario(
        name=name,
        duration=duration,
        dt=dt,
        record_interval=record_interval,
        gains=gains,
        reference=reference,
        robots=robots,
        topology=topology,
        limits=limits,
        notices=notices,
    )
    check_membership(scn)
    return replace(scn, notices=notices + membership_notices(scn))


def _parse_active(v: Any, name: str) -> tuple[tuple[float, float], ...]:
    if not isinstance(v, list):
        raise ScenarioError(f"{name}: expected a list of [t_start_s, t_end_s] intervals ([] for never), got {v!r}")
    return tuple(_vector(iv, f"{name}[{k}]", ("t_start_s", "t_end_s")) for k, iv in enumerate(v))


def _check_intervals(intervals, name: str, duration: float, dt: float) -> None:
    """Inside the run, whole steps, each non-empty, sorted and apart."""
    prev_end = None
    for k, (a, b) in enumerate(intervals):
        where = f"{name}[{k}]"
        if not 0.0 <= a < b <= duration:
            raise ScenarioError(f"{where}: [{a!r}, {b!r}] is not an interval inside the run (0 <= t_start < t_end "
                                f"<= duration = {duration!r} s)")
        steps_of(a, dt, f"{where}[0]")
        steps_of(b, dt, f"{where}[1]")
        if prev_end is not None and a <= prev_end:
            raise ScenarioError(f"{where}: [{a!r}, {b!r}] starts at or before the end of the previous interval "
                                f"({prev_end!r} s): intervals must be sorted and apart")
        prev_end = b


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


def _parse_gains(g: dict) -> Gains:
    _no_unknown(g, _GAINS, "gains")
    values = {k: _positive(g[k], f"gains.{k}") for k in ("k1", "k2", "k3", "rho1", "rho2") if k in g}
    if "boundary_layer" in g:
        values["boundary_layer"] = _nonnegative(g["boundary_layer"], "gains.boundary_layer")
    return Gains(**values)


def _parse_limits(t: dict) -> Limits:
    _no_unknown(t, _LIMITS, "limits")
    return Limits(**{k: _positive(t[k], f"limits.{k}") for k in _LIMITS if k in t})


def _parse_reference(r: dict) -> ReferenceSpec:
    _no_unknown(r, _REFERENCE, "reference")
    for key in _REFERENCE:
        if key not in r:
            raise ScenarioError(f"reference.{key}: missing (the reference needs v0, omega0 and initial)")
    return ReferenceSpec(
        v0=_signal(r["v0"], "reference.v0"),
        omega0=_signal(r["omega0"], "reference.omega0"),
        initial=_vector(r["initial"], "reference.initial", ("x0_m", "y0_m", "theta0_rad")),
    )


def _parse_robots(raw: Any) -> tuple[tuple[RobotSpec, ...], tuple[str, ...]]:
    if not isinstance(raw, list) or not raw:
        raise ScenarioError(f"robots: expected at least one [[robots]] table, got {raw!r}")
    robots = []
    seen: dict[int, int] = {}
    for k, r in enumerate(raw):
        where = f"robots[{k}]"
        r = _table(r, where)
        _no_unknown(r, _ROBOT, where)
        for key in ("id", "offset", "initial"):
            if key not in r:
                raise ScenarioError(f"{where}.{key}: missing (a robot needs id, offset and initial)")
        rid = _robot_id(r["id"], f"{where}.id")
        if rid in seen:
            raise ScenarioError(f"{where}.id: duplicate robot id {rid} (also robots[{seen[rid]}].id)")
        seen[rid] = k
        robots.append(
            RobotSpec(
                id=rid,
                offset=_vector(r["offset"], f"{where}.offset", ("p_x_m", "p_y_m")),
                initial=_vector(r["initial"], f"{where}.initial", ("x_m", "y_m", "theta_rad")),
                informed=_nonnegative(r.get("informed", 0.0), f"{where}.informed"),
                active=_parse_active(r["active"], f"{where}.active") if "active" in r else None,
            )
        )
    offsets = np.array([r.offset for r in robots])
    centre = offsets.mean(axis=0)
    scale = max(1.0, float(np.abs(offsets).max()))
    notices: tuple[str, ...] = ()
    if np.abs(centre).max() > 1e-9 * scale:
        total = np.round(offsets.sum(axis=0), 9) + 0.0
        shown = np.round(centre, 9) + 0.0
        notices = (
            f"robots.offset: the pattern's offsets sum to ({total[0]:.6g}, {total[1]:.6g}), not zero; re-centred "
            f"by subtracting their mean ({shown[0]:.6g}, {shown[1]:.6g})",
        )
        robots = [replace(r, offset=(r.offset[0] - float(centre[0]), r.offset[1] - float(centre[1]))) for r in robots]
    return tuple(robots), notices


def parse_edges(raw: Any, gname: str, ids: dict[int, int], weight: float) -> tuple[tuple[int, int, float], ...]:
    where = f"topology.graphs.{gname}"
    if not isinstance(raw, list):
        raise ScenarioError(f"{where}: expected a list of edges [i, j] or [i, j, weight], got {raw!r}")
    edges = []
    seen: dict[tuple[int, int], int] = {}
    for k, e in enumerate(raw):
        ew = f"{where}[{k}]"
        if not isinstance(e, list) or len(e) not in (2, 3):
            raise ScenarioError(f"{ew}: expected an edge [i, j] or [i, j, weight], got {e!r}")
        i, j = _robot_id(e[0], f"{ew}[0]"), _robot_id(e[1], f"{ew}[1]")
        for rid in (i, j):
            if rid not in ids:
                raise ScenarioError(f"{ew}: edge {e!r} names robot {rid}, which is not among the robots ({_id_list(ids)})")
        if i == j:
            raise ScenarioError(f"{ew}: self-loop {e!r} (an edge must join two different robots)")
        w = _positive(e[2], f"{ew}[2] (weight)") if len(e) == 3 else weight
        pair = (min(i, j), max(i, j))
        if pair in seen:
            raise ScenarioError(f"{ew}: duplicate edge {e!r} (the pair {pair[0]}-{pair[1]} is already {where}[{seen[pair]}])")
        seen[pair] = k
        edges.append((i, j, w))
    return tuple(edges)


def _id_list(ids: dict[int, int]) -> str:
    keys = list(ids)
    return ", ".join(map(str, keys)) if len(keys) <= 12 else f"{len(keys)} ids from {min(keys)} to {max(keys)}"


def _parse_topology(t: dict, robots: tuple[RobotSpec, ...], dt: float) -> Topology:
    _no_unknown(t, _TOPOLOGY, "topology")
    weight = _positive(t.get("weight", DEFAULT_WEIGHT), "topology.weight")
    graphs_raw = _table(t.get("graphs", {}), "topology.graphs")
    if not graphs_raw:
        raise ScenarioError("topology.graphs: missing or empty (define at least one graph, e.g. chain = [[1, 2], [2, 3]])")
    ids = {r.id: k for k, r in enumerate(robots)}
    graphs = tuple(Graph(name=g, edges=parse_edges(raw, g, ids, weight)) for g, raw in graphs_raw.items())
    names = [g.name for g in graphs]

    if "schedule" in t:
        raw = t["schedule"]
        if not isinstance(raw, list) or not raw:
            raise ScenarioError(f"topology.schedule: expected a list of [start_s, graph], got {raw!r}")
        schedule = []
        for k, entry in enumerate(raw):
            ew = f"topology.schedule[{k}]"
            if not isinstance(entry, list) or len(entry) != 2 or not isinstance(entry[1], str):
                raise ScenarioError(f"{ew}: expected [start_s, graph name], got {entry!r}")
            start = _nonnegative(entry[0], f"{ew}[0]")
            if entry[1] not in names:
                raise ScenarioError(f"{ew}: graph {entry[1]!r} is not defined in topology.graphs (defined: {', '.join(names)})")
            if schedule and start <= schedule[-1][0]:
                raise ScenarioError(f"{ew}: start {start!r} s must be later than the previous start {schedule[-1][0]!r} s")
            steps_of(start, dt, f"{ew}[0]")
            schedule.append((start, entry[1]))
        if schedule[0][0] != 0.0:
            raise ScenarioError(f"topology.schedule[0]: the first entry must start at 0.0, got {schedule[0][0]!r}")
    elif len(graphs) == 1:
        schedule = [(0.0, graphs[0].name)]
    else:
        raise ScenarioError(f"topology.schedule: required when more than one graph is defined (graphs: {', '.join(names)})")

    period = None
    if "period" in t:
        period = _positive(t["period"], "topology.period")
        if period <= schedule[-1][0]:
            raise ScenarioError(
                f"topology.period: {period!r} s must be longer than the last schedule start {schedule[-1][0]!r} s"
            )
        steps_of(period, dt, "topology.period")

    for gname in dict.fromkeys(n for _, n in schedule):
        check_connected(graphs[names.index(gname)], robots, f"topology.graphs.{gname}")
    return Topology(weight=weight, graphs=graphs, schedule=tuple(schedule), period=period)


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


def reference_warnings(scn: Scenario) -> list[str]:
    """Assumption 1 and Remark 2 checked from the reference over the run, with the numbers."""
    b = scn.reference_bounds
    out = []
    if b.min_excitation <= 1e-6 * max(b.excitation_window_s, 1e-9):
        out.append(
            f"reference.omega0: not persistently exciting (Assumption 1): the integral of omega0^2 over windows of "
            f"{b.excitation_window_s:.3g} s falls to {b.min_excitation:.3g}; formation and centroid may not converge"
        )
    if scn.gains.rho1 < b.max_theta0_ddot:
        out.append(
            f"gains.rho1: {scn.gains.rho1:g} < max|theta0''| = {b.max_theta0_ddot:.4g} over the run (Remark 2 asks "
            f"rho1 >= max|theta0''|)"
        )
    lim = scn.limits
    for name, need, limit, unit in (("v_max", b.max_abs_v0, lim.v_max, "m/s"),
                                    ("omega_max", b.max_abs_omega0, lim.omega_max, "rad/s")):
        if need > limit:
            what = "v0" if name == "v_max" else "omega0"
            out.append(f"limits.{name}: {limit:g} {unit} < max|{what}| = {need:.4g} {unit} of the reference: the robots "
                       f"cannot follow it (each robot tracks the reference's own speeds; keep them below the limits, "
                       f"with a margin to correct errors)")
    if scn.gains.rho2 < b.max_z20_dot:
        out.append(
            f"gains.rho2: {scn.gains.rho2:g} < max|z20'| = {b.max_z20_dot:.4g} over the run (Remark 2 asks "
            f"rho2 >= max|z20'|)"
        )
    return out


# --------------------------------------------------------------------------------------------------------------
# writing (tomllib only reads)


def _toml_float(x: float) -> str:
    r = repr(float(x))
    return r if ("." in r or "e" in r or "n" in r) else r + ".0"


def _toml_signal(s: Signal) -> str:
    if not s.terms:
        return _toml_float(s.mean)
    terms = ", ".join("[" + ", ".join(_toml_float(v) for v in t) + "]" for t in s.terms)
    return f"{{ mean = {_toml_float(s.mean)}, terms = [{terms}] }}"


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _toml_key(s: str) -> str:
    return s if s.replace("_", "").replace("-", "").isalnum() else _toml_str(s)


def scenario_to_toml(scn: Scenario) -> str:
    """The resolved scenario (defaults filled in, offsets centred) as TOML that loads back to an equal Scenario."""
    g = scn.gains
    lines = [
        f"name = {_toml_str(scn.name)}",
        f"duration = {_toml_float(scn.duration)}",
        f"dt = {_toml_float(scn.dt)}",
        f"record_interval = {_toml_float(scn.record_interval)}",
        "",
        "[gains]",
        *(f"{k} = {_toml_float(getattr(g, k))}" for k in _GAINS),
        "",
        *(["[limits]", *(f"{k} = {_toml_float(getattr(scn.limits, k))}" for k in _LIMITS
                         if math.isfinite(getattr(scn.limits, k))), ""] if scn.limits.bounded else []),
        "[reference]",
        f"v0 = {_toml_signal(scn.reference.v0)}",
        f"omega0 = {_toml_signal(scn.reference.omega0)}",
        "initial = [" + ", ".join(_toml_float(v) for v in scn.reference.initial) + "]",
    ]
    for r in scn.robots:
        lines += [
            "",
            "[[robots]]",
            f"id = {r.id}",
            "offset = [" + ", ".join(_toml_float(v) for v in r.offset) + "]",
            "initial = [" + ", ".join(_toml_float(v) for v in r.initial) + "]",
            f"informed = {_toml_float(r.informed)}",
        ]
        if r.active is not None:
            lines.append("active = [" + ", ".join(f"[{_toml_float(a)}, {_toml_float(b)}]" for a, b in r.active) + "]")
    t = scn.topology
    lines += ["", "[topology]", f"weight = {_toml_float(t.weight)}"]
    lines.append("schedule = [" + ", ".join(f"[{_toml_float(s)}, {_toml_str(n)}]" for s, n in t.schedule) + "]")
    if t.period is not None:
        lines.append(f"period = {_toml_float(t.period)}")
    lines += ["", "[topology.graphs]"]
    for gr in t.graphs:
        edges = ", ".join(f"[{i}, {j}, {_toml_float(w)}]" for i, j, w in gr.edges)
        lines.append(f"{_toml_key(gr.name)} = [{edges}]")
    return "\n".join(lines) + "\n"
