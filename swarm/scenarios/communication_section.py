"""The `[communication]` section of a scenario: range-limited communication (swarm.communication), parsed and
checked at the boundary against the pattern, the robots' starting poses and the rest of the scenario. The graph
it gives is a topology of one graph, `proximity`, the edges of step 0 (what the topology manager serves and
observers draw first); every step's own edges follow from the poses."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from swarm.communication import (
    DEFAULT_COMM_WEIGHT,
    LOOKAHEAD_OF_HYSTERESIS,
    Communication,
    formation_linked,
    initial_edges,
)
from swarm.graph import components
from swarm.law import Limits
from swarm.safety import DEFAULT_GAIN, Safety, near_pairs
from swarm.scenarios.model import Graph, RobotSpec, ScenarioError, Topology, check_connected, positive

COMMUNICATION_FIELDS = ("range", "hysteresis", "maintain", "weight", "lookahead", "gain")
PROXIMITY_GRAPH = "proximity"


def parse_communication(t: dict, robots: tuple[RobotSpec, ...], offsets: np.ndarray, limits: Limits,
                        safety: Safety | None, no_unknown) -> Communication:
    """A `[communication]` table -> Communication, checked against the pattern and the starting poses."""
    no_unknown(t, COMMUNICATION_FIELDS, "communication")
    if "range" not in t:
        raise ScenarioError("communication.range: missing ([communication] needs the range in m within which two "
                            "robots hear each other, centre to centre)")
    rng = positive(t["range"], "communication.range")
    hyst = t.get("hysteresis", 0.0)
    if isinstance(hyst, bool) or not isinstance(hyst, (int, float)) or not math.isfinite(hyst) \
            or not 0.0 <= hyst < rng:
        raise ScenarioError(f"communication.hysteresis: {hyst!r} must be a number in [0, range) = [0, {rng:g}) m "
                            f"(an edge appears at range - hysteresis and goes beyond range)")
    maintain = t.get("maintain", False)
    if not isinstance(maintain, bool):
        raise ScenarioError(f"communication.maintain: expected true or false, got {maintain!r}")
    for key in ("lookahead", "gain"):
        if safety is not None and key in t:
            raise ScenarioError(f"communication.{key}: not with [safety] (the connectivity barrier takes [safety]'s "
                                f"{key}: one filter, one look-ahead point)")
    comm = Communication(range=rng, hysteresis=float(hyst), maintain=maintain,
                         weight=positive(t.get("weight", DEFAULT_COMM_WEIGHT), "communication.weight"),
                         gain=safety.gain if safety is not None else positive(t.get("gain", DEFAULT_GAIN),
                                                                              "communication.gain"))
    if safety is not None:
        ell = safety.lookahead if maintain else 0.0
    elif "lookahead" in t:
        ell = positive(t["lookahead"], "communication.lookahead")
    else:
        ell = LOOKAHEAD_OF_HYSTERESIS * comm.hysteresis if maintain else 0.0
    comm = replace(comm, lookahead=ell)
    if maintain:
        _check_maintainable(comm, limits)
    _check_pattern(comm, robots, offsets)
    _check_start(comm, robots, offsets)
    return comm


def _check_maintainable(comm: Communication, limits: Limits) -> None:
    if not math.isfinite(limits.v_max):
        raise ScenarioError("communication.maintain: needs limits.v_max (the filter keeps the edges within range "
                            "by bounding the speed; set [limits] v_max in m/s)")
    if comm.hysteresis <= 0.0 or comm.hysteresis < 4.0 * comm.lookahead:
        raise ScenarioError(
            f"communication.hysteresis: {comm.hysteresis:g} m is too small to maintain connectivity: it must be > 0 "
            f"and at least 4 x the look-ahead {comm.lookahead:g} m (an edge appears at range - hysteresis, and the "
            f"filter keeps look-ahead points within range - hysteresis / 2)")


def _check_pattern(comm: Communication, robots: tuple[RobotSpec, ...], offsets: np.ndarray) -> None:
    """The converged formation must be connected at range - hysteresis, or the run cannot settle connected."""
    ox, oy = offsets
    m = len(robots)
    i, j, _ = near_pairs(np.ascontiguousarray(ox), np.ascontiguousarray(oy), comm.appear, upper=True)  # cells
    near = formation_linked(ox[i] - ox[j], oy[i] - oy[j], comm)
    comps = components(m, i[near], j[near])
    if len(comps) > 1:
        main = max(comps, key=len)
        cut = sorted(robots[k].id for c in comps if c is not main for k in c)
        raise ScenarioError(
            f"communication.range: {comm.range:g} m cannot hold the pattern together: in the formation robots "
            f"{_ids(cut)} are farther than range - hysteresis = {comm.appear:g} m from the rest (the converged "
            f"formation's graph would be disconnected)")


def _check_start(comm: Communication, robots: tuple[RobotSpec, ...], offsets: np.ndarray) -> None:
    """The graph of step 0 connects every robot to the informed ones; with maintain, so do the edges it keeps."""
    graph = proximity_graph(comm, robots)
    check_connected(graph, robots, f"communication.range: at t = 0, with range - hysteresis = {comm.appear:g} m")
    if comm.maintain:
        index = {r.id: k for k, r in enumerate(robots)}
        ox, oy = offsets
        kept = tuple(e for e in graph.edges
                     if formation_linked(ox[index[e[0]]] - ox[index[e[1]]], oy[index[e[0]]] - oy[index[e[1]]], comm))
        check_connected(Graph("kept", kept), robots,
                        "communication.maintain: the edges of t = 0 whose robots are also neighbours in the formation "
                        "(the edges it keeps)")


def proximity_graph(comm: Communication, robots: tuple[RobotSpec, ...]) -> Graph:
    """The graph of step 0 over robot ids."""
    x = np.array([r.initial[0] for r in robots], dtype=np.float64)
    y = np.array([r.initial[1] for r in robots], dtype=np.float64)
    i, j = initial_edges(comm, x, y)
    return Graph(PROXIMITY_GRAPH, tuple((robots[a].id, robots[b].id, comm.weight)
                                        for a, b in zip(i.tolist(), j.tolist())))


def proximity_topology(comm: Communication, robots: tuple[RobotSpec, ...]) -> Topology:
    """The scenario's topology with [communication]: the graph of step 0, from t = 0, never switched by a clock."""
    return Topology(weight=comm.weight, graphs=(proximity_graph(comm, robots),), schedule=((0.0, PROXIMITY_GRAPH),),
                    period=None)


def _ids(ids: list[int]) -> str:
    return ", ".join(map(str, ids[:20])) + (f", ... ({len(ids)} robots)" if len(ids) > 20 else "")


def communication_toml(comm: Communication | None, safety: Safety | None, fmt) -> list[str]:
    """The section written back (the resolved scenario of a run folder)."""
    if comm is None:
        return []
    out = ["", "[communication]", f"range = {fmt(comm.range)}", f"hysteresis = {fmt(comm.hysteresis)}",
           f"maintain = {'true' if comm.maintain else 'false'}", f"weight = {fmt(comm.weight)}"]
    if safety is None:
        out += [*([f"lookahead = {fmt(comm.lookahead)}"] if comm.lookahead > 0 else []), f"gain = {fmt(comm.gain)}"]
    return out
