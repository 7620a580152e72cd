"""Scenario files: TOML parsed once into frozen dataclasses and validated at this boundary.

Every problem raises `ScenarioError` (a `ValueError`) whose message names the field, the value and what would be
valid, e.g. ``robots[3].initial: expected 3 numbers [x_m, y_m, theta_rad], got [1.0, 2.0]``. Assumption 1 and
Remark 2 are checked too, as warnings.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from swarm.law import Gains, Limits
from swarm.reference import ReferenceSpec, Signal
from swarm.scenarios.communication_section import parse_communication, proximity_topology
from swarm.scenarios.model import (
    DEFAULT_RECORD_INTERVAL_S,
    DEFAULT_WEIGHT,
    GAINS_FIELDS,
    LIMITS_FIELDS,
    REFERENCE_FIELDS,
    RHO_ADAPTIVE_DEFAULTS,
    ROBOT_FIELDS,
    TOP_FIELDS,
    TOPOLOGY_FIELDS,
    Graph,
    RobotSpec,
    Scenario,
    ScenarioError,
    Topology,
    _id_list,
    check_connected,
    check_membership,
    is_number,
    membership_notices,
    nonnegative,
    number,
    positive,
    steps_of,
)
from swarm.scenarios.network_section import parse_network
from swarm.scenarios.safety_section import parse_safety


def _vector(v: Any, name: str, labels: tuple[str, ...]) -> tuple[float, ...]:
    if not isinstance(v, list) or len(v) != len(labels):
        raise ScenarioError(f"{name}: expected {len(labels)} numbers [{', '.join(labels)}], got {v!r}")
    return tuple(number(x, f"{name}[{k}]") for k, x in enumerate(v))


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
    if is_number(v):
        return Signal(mean=number(v, name))
    if isinstance(v, dict):
        _no_unknown(v, ("mean", "terms"), name)
        mean = number(v.get("mean", 0.0), f"{name}.mean")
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


def parse_scenario_data(data: dict) -> Scenario:
    """A TOML document (as a dict) -> a validated Scenario. Raises ScenarioError."""
    _no_unknown(data, TOP_FIELDS, "")
    for key in ("name", "duration", "dt", "reference", "robots"):
        if key not in data:
            raise ScenarioError(f"{key}: missing (a scenario needs {', '.join(TOP_FIELDS)})")
    if "topology" not in data and "communication" not in data:
        raise ScenarioError("topology: missing (a scenario needs [topology], its graphs, or [communication], a "
                            "range within which the robots hear each other)")
    if "topology" in data and "communication" in data:
        raise ScenarioError("topology: not with [communication] (the graph then follows the robots' positions; "
                            "take out [topology], or [communication] for a graph by schedule)")
    name = data["name"]
    if not isinstance(name, str) or not name.strip():
        raise ScenarioError(f"name: expected a non-empty string, got {name!r}")
    dt = positive(data["dt"], "dt")
    duration = positive(data["duration"], "duration")
    steps_of(duration, dt, "duration")
    record_interval = positive(data.get("record_interval", DEFAULT_RECORD_INTERVAL_S), "record_interval")
    if record_interval < dt:
        raise ScenarioError(f"record_interval: {record_interval!r} s is shorter than dt = {dt!r} s")
    steps_of(record_interval, dt, "record_interval")

    gains = _parse_gains(_table(data.get("gains", {}), "gains"), dt)
    limits = _parse_limits(_table(data.get("limits", {}), "limits"))
    reference = _parse_reference(_table(data["reference"], "reference"))
    robots, notices = _parse_robots(data["robots"])
    comm_table = _table(data["communication"], "communication") if "communication" in data else None
    topology = _parse_topology(_table(data["topology"], "topology"), robots, dt) if comm_table is None else None
    if not any(r.informed > 0 for r in robots):
        raise ScenarioError(
            "robots: no informed robot (set informed = a_j > 0 on at least one robot: Lemma 4 needs the reference "
            "to reach at least one robot)"
        )
    for k, r in enumerate(robots):
        if r.active is not None:
            _check_intervals(r.active, f"robots[{k}].active", duration, dt)
    safety = parse_safety(_table(data["safety"], "safety"), robots, limits, _no_unknown) if "safety" in data else None
    communication = None
    if comm_table is not None:
        communication, topology = _parse_range_limited(comm_table, data, robots, limits, safety)
    network = None
    if "network" in data:
        edges = {frozenset((i, j)) for g in topology.graphs for i, j, _ in g.edges}
        network = parse_network(_table(data["network"], "network"), _no_unknown, _table, edges)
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
        safety=safety,
        network=network,
        communication=communication,
        notices=notices,
    )
    check_membership(scn)
    return replace(scn, notices=notices + membership_notices(scn))


def _parse_range_limited(t: dict, data: dict, robots, limits: Limits, safety):
    """[communication] and the topology it gives (the graph of step 0); what it does not go with yet."""
    for k, r in enumerate(robots):
        if r.active is not None:
            raise ScenarioError(f"robots[{k}].active: not with [communication] yet (a robot joining a range-limited "
                                f"graph is not supported; take out active, or [communication])")
    if "network" in data:
        raise ScenarioError("network: not with [communication] yet (the network model's links are those of "
                            "[topology]'s graphs; take out one of the two)")
    offsets = np.array([r.offset for r in robots], dtype=np.float64).reshape(-1, 2).T
    comm = parse_communication(t, robots, offsets, limits, safety, _no_unknown)
    return comm, proximity_topology(comm, robots)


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


def _parse_gains(g: dict, dt: float) -> Gains:
    _no_unknown(g, (*GAINS_FIELDS, "rho_adaptive"), "gains")
    values = {k: positive(g[k], f"gains.{k}") for k in ("k1", "k2", "k3", "rho1", "rho2") if k in g}
    if "boundary_layer" in g:
        values["boundary_layer"] = nonnegative(g["boundary_layer"], "gains.boundary_layer")
    if "rho_adaptive" in g:
        values.update(_parse_rho_adaptive(g["rho_adaptive"], dt))
    return Gains(**values)


def _parse_rho_adaptive(raw: Any, dt: float) -> dict:
    """gains.rho_adaptive: `true` (every default), `false`, or a table of some of RHO_ADAPTIVE_DEFAULTS."""
    if isinstance(raw, bool):
        raw = dict(RHO_ADAPTIVE_DEFAULTS) if raw else {"rate": 0.0}
    t = _table(raw, "gains.rho_adaptive")
    _no_unknown(t, tuple(RHO_ADAPTIVE_DEFAULTS), "gains.rho_adaptive")
    rate, zone, leak = (nonnegative(t.get(k, d), f"gains.rho_adaptive.{k}") for k, d in RHO_ADAPTIVE_DEFAULTS.items())
    if rate * leak * dt >= 1.0:
        raise ScenarioError(f"gains.rho_adaptive: rate x leak x dt = {rate * leak * dt:g}"
                            f" must be below 1 (else a step of the leak overshoots and rho turns negative)")
    return {"rho_rate": rate, "rho_dead_zone": zone, "rho_leak": leak}


def _parse_limits(t: dict) -> Limits:
    _no_unknown(t, LIMITS_FIELDS, "limits")
    return Limits(**{k: positive(t[k], f"limits.{k}") for k in LIMITS_FIELDS if k in t})


def _parse_reference(r: dict) -> ReferenceSpec:
    _no_unknown(r, REFERENCE_FIELDS, "reference")
    for key in REFERENCE_FIELDS:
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
        _no_unknown(r, ROBOT_FIELDS, where)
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
                informed=nonnegative(r.get("informed", 0.0), f"{where}.informed"),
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
        w = positive(e[2], f"{ew}[2] (weight)") if len(e) == 3 else weight
        pair = (min(i, j), max(i, j))
        if pair in seen:
            raise ScenarioError(f"{ew}: duplicate edge {e!r} (the pair {pair[0]}-{pair[1]} is already {where}[{seen[pair]}])")
        seen[pair] = k
        edges.append((i, j, w))
    return tuple(edges)


def _parse_topology(t: dict, robots: tuple[RobotSpec, ...], dt: float) -> Topology:
    _no_unknown(t, TOPOLOGY_FIELDS, "topology")
    weight = positive(t.get("weight", DEFAULT_WEIGHT), "topology.weight")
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
            start = nonnegative(entry[0], f"{ew}[0]")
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
        period = positive(t["period"], "topology.period")
        if period <= schedule[-1][0]:
            raise ScenarioError(
                f"topology.period: {period!r} s must be longer than the last schedule start {schedule[-1][0]!r} s"
            )
        steps_of(period, dt, "topology.period")

    for gname in dict.fromkeys(n for _, n in schedule):
        check_connected(graphs[names.index(gname)], robots, f"topology.graphs.{gname}")
    return Topology(weight=weight, graphs=graphs, schedule=tuple(schedule), period=period)


def reference_warnings(scn: Scenario) -> list[str]:
    """Assumption 1 and Remark 2 checked from the reference over the run, with the numbers."""
    b = scn.reference_bounds
    out = []
    if b.min_excitation <= 1e-6 * max(b.excitation_window_s, 1e-9):
        out.append(
            f"reference.omega0: not persistently exciting (Assumption 1): the integral of omega0^2 over windows of "
            f"{b.excitation_window_s:.3g} s falls to {b.min_excitation:.3g}; formation and centroid may not converge"
        )
    adaptive = scn.gains.adaptive  # the sliding gains grow to what the reference needs: no bound to know
    if scn.gains.rho1 < b.max_theta0_ddot and not adaptive:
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
    if scn.gains.rho2 < b.max_z20_dot and not adaptive:
        out.append(
            f"gains.rho2: {scn.gains.rho2:g} < max|z20'| = {b.max_z20_dot:.4g} over the run (Remark 2 asks "
            f"rho2 >= max|z20'|)"
        )
    return out


# --------------------------------------------------------------------------------------------------------------
# writing (tomllib only reads)
