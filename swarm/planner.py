"""The switching-topology plan (numpy and the standard library only): which graph holds at which step, and each
robot's neighbour set epoch by epoch. The topology manager process serves this; robots never read the schedule.

A plan handed out is never changed: a live change of graph takes effect from the first step that no robot has
been told about yet, so every robot switches at the same step and the graph stays symmetric.
"""

from __future__ import annotations

from dataclasses import dataclass

from swarm.law import Neighbourhood
from swarm.scenario import Graph, Scenario, ScenarioError, check_connected, parse_edges


@dataclass(frozen=True)
class Epoch:
    """From `start` (inclusive) to `end` (exclusive) steps, the neighbours (id, b_ji) of one robot, in the order
    the law sums them."""

    start: int
    end: int
    neighbours: tuple[tuple[int, float], ...]


class TopologyPlanner:
    def __init__(self, scn: Scenario, horizon_steps: int = 1000):
        self.scn = scn
        self.horizon = horizon_steps
        self.graphs: dict[str, Graph] = {g.name: g for g in scn.topology.graphs}
        self.overrides: list[tuple[int, str]] = []  # (from step, graph name), increasing
        self.issued_until = 0  # steps below this have been handed out
        self._nb: dict[str, Neighbourhood] = {}

    def graph_at(self, step: int) -> str:
        name = self.scn.schedule.graph_at(step)
        for start, live in self.overrides:
            if start <= step:
                name = live
        return name

    def _boundary_after(self, step: int) -> int | None:
        nxt = None if self.overrides and self.overrides[-1][0] <= step else self.scn.schedule.next_switch(step)
        for start, _ in self.overrides:
            if start > step:
                nxt = start if nxt is None else min(nxt, start)
                break
        return nxt

    def segments(self, k0: int, k1: int) -> list[tuple[int, int, str]]:
        """(start, end, graph name) covering [k0, k1)."""
        out = []
        k = k0
        while k < k1:
            nxt = self._boundary_after(k)
            end = k1 if nxt is None else min(nxt, k1)
            name = self.graph_at(k)
            if out and out[-1][2] == name and out[-1][1] == k:
                out[-1] = (out[-1][0], end, name)
            else:
                out.append((k, end, name))
            k = end
        return out

    def neighbourhood(self, name: str) -> Neighbourhood:
        if name not in self._nb:
            self._nb[name] = self.scn.neighbourhood_of(self.graphs[name])
        return self._nb[name]

    def plan(self, robot_id: int, from_step: int) -> list[Epoch]:
        """Epochs of one robot covering [from_step, from_step + horizon); consecutive epochs with the same
        neighbours are merged."""
        k1 = from_step + self.horizon
        out: list[Epoch] = []
        for start, end, name in self.segments(from_step, k1):
            nbrs = self.scn.neighbours_in(self.neighbourhood(name), robot_id)
            if out and out[-1].neighbours == nbrs:
                out[-1] = Epoch(out[-1].start, end, nbrs)
            else:
                out.append(Epoch(start, end, nbrs))
        self.issued_until = max(self.issued_until, k1)
        return out

    def graph_epochs(self, from_step: int) -> list[tuple[int, int, str, list]]:
        """Observers' view: (start, end, name, [[i, j, b], ...]) over the same horizon (does not fix the plan)."""
        return [
            (s, e, n, [[i, j, w] for i, j, w in self.graphs[n].edges])
            for s, e, n in self.segments(from_step, from_step + self.horizon)
        ]

    def set_live(self, *, graph: str | None = None, edges: list | None = None) -> tuple[int, str]:
        """Switch to a scenario graph or to a new edge list from the first step not yet handed out.
        Returns (from step, graph name). Raises ScenarioError for an unknown graph, bad edges or a disconnected
        graph, naming the problem."""
        if graph is not None:
            if graph not in self.graphs:
                raise ScenarioError(f"graph: {graph!r} is not defined (defined: {', '.join(self.graphs)})")
            g = self.graphs[graph]
        else:
            name = f"live-{len(self.overrides) + 1}"
            ids = {rid: k for k, rid in enumerate(self.scn.robot_ids)}
            g = Graph(name=name, edges=parse_edges(edges, name, ids, self.scn.topology.weight))
        check_connected(g, self.scn.robots, f"graph {g.name}")
        self.graphs[g.name] = g
        start = max(self.issued_until, self.overrides[-1][0] + 1 if self.overrides else 0)
        self.overrides.append((start, g.name))
        return start, g.name

    def state(self) -> dict:
        """What a restarted manager needs to hand out exactly the same plans: how far plans were handed out, and
        the live changes with their edges (plain data, for the wire)."""
        return {"issued_until": self.issued_until,
                "overrides": [[start, name, [list(e) for e in self.graphs[name].edges]]
                              for start, name in self.overrides]}

    def restore(self, state: dict) -> None:
        """Take over a former manager's state (see `state`). Raises ScenarioError if it does not fit the scenario."""
        ids = {rid: k for k, rid in enumerate(self.scn.robot_ids)}
        overrides = []
        for start, name, edges in state["overrides"]:
            g = Graph(name=name, edges=parse_edges(edges, name, ids, self.scn.topology.weight))
            check_connected(g, self.scn.robots, f"graph {name}")
            self.graphs[name] = g
            overrides.append((int(start), name))
        self.overrides = overrides
        self.issued_until = max(self.issued_until, int(state["issued_until"]))
