"""The switching-topology plan (numpy and the standard library only): which graph holds at which step, who is in
the team, and each robot's neighbour set epoch by epoch. The topology manager process serves this; robots never
read the schedule.

What the plan depends on: the scenario's schedule of graphs and of membership (`[[robots]] active`), live graph
changes (`swarm topology set`) and runtime membership changes (a robot lost for good, a robot joining late). A live
change and a late join take effect from the first step no robot has been told about yet, so every robot switches
at the same step and the graph stays symmetric. A loss is the one change that reaches into plans already handed
out: it takes effect from the first step the lost robot never sent (the launcher works it out), and the only
epochs it changes are those with the lost robot as a neighbour, which no robot can have run without it.

The graph in use at a step is the scheduled one restricted to the active robots, repaired where a loss cut it:
the lost robot's former neighbours are joined in a chain in id order (`repair="chain"`). `as_scenario()` writes
everything that was decided as a plain scenario (active intervals, an explicit schedule of the graphs used), so
that `swarm simulate` replays the run exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from swarm.graph import components
from swarm.law import Neighbourhood
from swarm.membership import seed_sources, shift
from swarm.scenarios import Graph, Scenario, ScenarioError, Topology, check_connected, check_membership, parse_edges

REPAIRS = ("chain", "none")
PLAN_HORIZON_STEPS = 1000  # how far ahead of the swarm the topology manager plans (and hands out) epochs


@dataclass(frozen=True)
class Epoch:
    """From `start` (inclusive) to `end` (exclusive) steps, one robot's part: its neighbours (id, b_ji) in the
    order the law sums them, whether it is in the team (`active`), the vector its pattern offset is shifted by
    (`shift`, so that the active robots' offsets sum to zero) and, when it joins at `start`, the neighbours whose
    step-`start` estimates it starts from (`seed`, swarm.membership; None when it does not join there)."""

    start: int
    end: int
    neighbours: tuple[tuple[int, float], ...]
    active: bool = True
    shift: tuple[float, float] = (0.0, 0.0)
    seed: tuple[int, ...] | None = None


@dataclass(frozen=True)
class Change:
    """A runtime membership change: `robot` lost (for good, until it joins again) or joined, from `step`."""

    step: int
    robot: int
    kind: str  # "lost" | "joined"
    repair: str = "chain"


class TopologyPlanner:
    def __init__(self, scn: Scenario, horizon_steps: int = PLAN_HORIZON_STEPS):
        self.scn = scn
        self.horizon = horizon_steps
        self.graphs: dict[str, Graph] = {g.name: g for g in scn.topology.graphs}
        self.overrides: list[tuple[int, str]] = []  # (from step, graph name), increasing
        self.changes: list[Change] = []  # runtime membership changes, in the order they were made
        self.issued_until = 0  # steps below this have been handed out
        self._nb: dict[tuple, Neighbourhood] = {}
        self._graph_cache: dict[tuple, tuple[Graph, tuple]] = {}

    # ---- what holds at a step -----------------------------------------------------------------------------
    def graph_at(self, step: int) -> str:
        name = self.scn.schedule.graph_at(step)
        for start, live in self.overrides:
            if start <= step:
                name = live
        return name

    def active_at(self, step: int) -> tuple[bool, ...]:
        """The team at `step`: the scenario's schedule, except robots a runtime change took off it."""
        active = list(self.scn.membership.active_at(step))
        for c in self.changes:  # the latest change of a robot at or before `step` decides
            if c.step <= min(step, self.scn.steps - 1):
                active[self.scn.index_of[c.robot]] = c.kind == "joined"
        return tuple(active)

    def out_for_good(self) -> set[int]:
        """The robots whose latest runtime change took them out of the team (lost, not joined again)."""
        latest = {c.robot: c.kind for c in self.changes}
        return {r for r, kind in latest.items() if kind == "lost"}

    def lost_at(self, step: int) -> tuple[Change, ...]:
        """The losses in force at `step` (robots lost and not back), in the order they happened."""
        out = {}
        for c in self.changes:
            if c.step <= step:
                if c.kind == "lost":
                    out[c.robot] = c
                else:
                    out.pop(c.robot, None)
        return tuple(sorted(out.values(), key=lambda c: (c.step, self.changes.index(c))))

    def effective_graph(self, name: str, active: tuple[bool, ...], lost: tuple[Change, ...]) -> tuple[Graph, tuple]:
        """The graph `name` over the active robots, repaired for each loss that cut it. Returns (graph, repair
        edges added). Raises ScenarioError if it stays disconnected (a loss under repair="none")."""
        key = (name, active, lost)
        if key in self._graph_cache:
            return self._graph_cache[key]
        scn, weight = self.scn, self.scn.topology.weight
        on = {rid for rid, a in zip(scn.robot_ids, active) if a}
        edges = list(self.graphs[name].edges)
        added: list[tuple[int, int, float]] = []
        for c in lost:
            nbrs = sorted({j for a, b, _ in edges for j in (a, b) if c.robot in (a, b) and j != c.robot and j in on})
            edges = [e for e in edges if c.robot not in e[:2]]
            if c.repair == "chain" and self._cut(edges, on):
                have = {frozenset(e[:2]) for e in edges}
                chain = [(a, b, weight) for a, b in zip(nbrs, nbrs[1:]) if frozenset((a, b)) not in have]
                edges += chain
                added += chain
        graph = Graph(name if not added else f"{name}+repair", tuple(e for e in edges if e[0] in on and e[1] in on))
        present = tuple(r for r in scn.robots if r.id in on)
        lost_ids = ", ".join(str(c.robot) for c in lost)
        check_connected(graph, present, f"graph {name!r} without robot{'s' if len(lost) > 1 else ''} {lost_ids} "
                                        f"(--repair {lost[-1].repair if lost else 'chain'})")
        self._graph_cache[key] = (graph, tuple(added))
        return graph, tuple(added)

    @staticmethod
    def _cut(edges, on: set[int]) -> bool:
        ids = sorted(on)
        index = {rid: k for k, rid in enumerate(ids)}
        inner = [(index[a], index[b]) for a, b, _ in edges if a in index and b in index]
        return len(components(len(ids), [a for a, _ in inner], [b for _, b in inner])) > 1

    def _neighbourhood(self, name: str, active: tuple[bool, ...], lost: tuple[Change, ...]) -> Neighbourhood:
        key = (name, active, lost)
        if key not in self._nb:
            self._nb[key] = self.scn.neighbourhood_of(self.effective_graph(name, active, lost)[0])
        return self._nb[key]

    # ---- segments and plans -------------------------------------------------------------------------------
    def _boundary_after(self, step: int) -> int | None:
        cands = [self.scn.membership.next_change(step)]
        if not (self.overrides and self.overrides[-1][0] <= step):
            cands.append(self.scn.schedule.next_switch(step))
        cands += [s for s, _ in self.overrides if s > step][:1]
        cands += [c.step for c in self.changes if c.step > step]
        cands = [c for c in cands if c is not None]
        return min(cands) if cands else None

    def segments(self, k0: int, k1: int) -> list[tuple[int, int, str, tuple[bool, ...], tuple[Change, ...]]]:
        """(start, end, graph name, active set, losses in force) covering [k0, k1), each constant."""
        out = []
        k = k0
        while k < k1:
            nxt = self._boundary_after(k)
            end = k1 if nxt is None else min(nxt, k1)
            here = (self.graph_at(k), self.active_at(k), self.lost_at(k))
            if out and out[-1][2:] == here and out[-1][1] == k:
                out[-1] = (out[-1][0], end, *here)
            else:
                out.append((k, end, *here))
            k = end
        return out

    def plan(self, robot_id: int, from_step: int) -> list[Epoch]:
        """Epochs of one robot covering [from_step, from_step + horizon); consecutive epochs with the same part
        are merged."""
        k1 = from_step + self.horizon
        j = self.scn.index_of[robot_id]
        out: list[Epoch] = []
        for start, end, name, active, lost in self.segments(from_step, k1):
            nb = self._neighbourhood(name, active, lost)
            nbrs = self.scn.neighbours_in(nb, robot_id)
            seed = None
            if start > 0 and active[j]:
                before = self.active_at(start - 1)
                if not before[j]:
                    src = seed_sources(lambda i, nb=nb: nb.row(i)[0].tolist(), before, active)[j]
                    seed = tuple(self.scn.robot_ids[i] for i in src)
            e = Epoch(start, end, nbrs, active[j], shift(self.scn.offsets, active), seed)
            if out and seed is None and (out[-1].neighbours, out[-1].active, out[-1].shift) == (nbrs, e.active, e.shift):
                out[-1] = replace(out[-1], end=end)
            else:
                out.append(e)
        self.issued_until = max(self.issued_until, k1)
        return out

    def graph_epochs(self, from_step: int) -> list[tuple[int, int, str, list, list]]:
        """Observers' view: (start, end, name, [[i, j, b], ...], active robot ids) over the same horizon (does
        not fix the plan)."""
        out = []
        for s, e, n, active, lost in self.segments(from_step, from_step + self.horizon):
            graph, _ = self.effective_graph(n, active, lost)
            ids = [rid for rid, a in zip(self.scn.robot_ids, active) if a]
            out.append((s, e, graph.name, [[i, j, w] for i, j, w in graph.edges], ids))
        return out

    # ---- changes --------------------------------------------------------------------------------------------
    def set_live(self, *, graph: str | None = None, edges: list | None = None) -> tuple[int, str]:
        """Switch to a scenario graph or to a new edge list from the first step not yet handed out.
        Returns (from step, graph name). Raises ScenarioError for an unknown graph, bad edges or a disconnected
        graph, naming the problem."""
        comm = self.scn.communication
        if comm is not None:
            raise ScenarioError(f"topology: the graph of this run follows the robots' positions ([communication], "
                                f"range {comm.range:g} m): each robot links with those in range, so no graph can be "
                                f"set")
        if graph is not None:
            if graph not in self.graphs:
                raise ScenarioError(f"graph: {graph!r} is not defined (defined: {', '.join(self.graphs)})")
            g = self.graphs[graph]
        else:
            name = f"live-{len(self.overrides) + 1}"
            ids = {rid: k for k, rid in enumerate(self.scn.robot_ids)}
            g = Graph(name=name, edges=parse_edges(edges, name, ids, self.scn.topology.weight))
        check_connected(g, self.scn.robots, f"graph {g.name}")
        start = max(self.issued_until, self.overrides[-1][0] + 1 if self.overrides else 0)
        self.graphs[g.name] = g
        self.overrides.append((start, g.name))
        try:
            self._check_from(start)
        except ScenarioError:
            self.overrides.pop()
            raise
        return start, g.name

    def drop(self, robot_id: int, from_step: int | None = None, repair: str = "chain") -> tuple[int, list]:
        """Robot `robot_id` is lost from `from_step` on (default: the first step not yet handed out, where every
        robot switches). Returns (from step, repair edges added at that step). Raises ScenarioError, changing
        nothing, if no informed robot would remain or a graph would stay cut."""
        self._known(robot_id)
        if from_step is None:
            from_step = self.issued_until
        if from_step >= self.scn.steps:
            return from_step, []  # planned to the end already: it stays
        if repair not in REPAIRS:
            raise ScenarioError(f"--repair: {repair!r} is not one of {', '.join(REPAIRS)}")
        j = self.scn.index_of[robot_id]
        if not self.active_at(from_step)[j]:  # out of the team then: lost from when it would have come back
            nxt = next((st for st, _, _, act, _ in self.segments(from_step, self.scn.steps) if act[j]), None)
            if nxt is None:
                return from_step, []
            from_step = nxt
        self.changes.append(Change(from_step, robot_id, "lost", repair))
        try:
            self._check_from(from_step)
        except ScenarioError:
            self.changes.pop()
            raise
        start, _, name, active, lost = self.segments(from_step, from_step + 1)[0]
        return from_step, [list(e) for e in self.effective_graph(name, active, lost)[1]]

    def join(self, robot_id: int) -> int:
        """Robot `robot_id` joins the team from the first step not yet handed out (with its scenario edges).
        Returns that step; raises ScenarioError if it is in the team then already."""
        self._known(robot_id)
        start = self.issued_until
        if start >= self.scn.steps:
            raise ScenarioError(f"robot {robot_id} cannot join: the run has been planned to its end "
                                f"(step {self.scn.steps})")
        if self.active_at(start)[self.scn.index_of[robot_id]]:
            raise ScenarioError(f"robot {robot_id} is in the team at step {start} already")
        self.changes.append(Change(start, robot_id, "joined"))
        try:
            self._check_from(start)
        except ScenarioError:
            self.changes.pop()
            raise
        return start

    def _known(self, robot_id: int) -> None:
        if robot_id not in self.scn.index_of:
            raise ScenarioError(f"robot {robot_id} is not a robot of scenario {self.scn.name!r}")

    def _check_from(self, step: int) -> None:
        """Every graph in use from `step` to the end is connected over the team, with an informed robot in it."""
        seen = set()
        for s, _, name, active, lost in self.segments(step, self.scn.steps):
            if (name, active, lost) in seen:
                continue
            seen.add((name, active, lost))
            if not any(a and r.informed > 0 for a, r in zip(active, self.scn.robots)):
                raise ScenarioError(f"no informed robot would remain in the team at step {s} (t = "
                                    f"{s * self.scn.dt:g} s): Lemma 4 needs the reference to reach one")
            self.effective_graph(name, active, lost)

    # ---- what was decided, as data ----------------------------------------------------------------------------
    def state(self) -> dict:
        """What a restarted manager needs to hand out exactly the same plans: how far plans were handed out, the
        live changes with their edges, the runtime membership changes (plain data, for the wire)."""
        return {"issued_until": self.issued_until,
                "overrides": [[start, name, [list(e) for e in self.graphs[name].edges]]
                              for start, name in self.overrides],
                "changes": [[c.step, c.robot, c.kind, c.repair] for c in self.changes]}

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
        self.changes = [Change(int(s), int(r), str(k), str(rep)) for s, r, k, rep in state.get("changes", [])]
        self.issued_until = max(self.issued_until, int(state["issued_until"]))

    def membership_records(self) -> list[dict]:
        """Each membership change of the run, scheduled and not: {step, robot, change: left | joined | lost |
        repaired, edges_added}."""
        out = []
        prev = self.active_at(0)
        for s, _, name, active, lost in self.segments(0, self.scn.steps):
            if s == 0:
                continue
            runtime = {c.robot: c.kind for c in self.changes if c.step == s}
            for j, (a, b) in enumerate(zip(prev, active)):
                if a != b:
                    rid = self.scn.robot_ids[j]
                    kind = runtime.get(rid, "joined" if b else "left")
                    out.append({"step": s, "robot": rid, "change": kind, "edges_added": []})
                    if kind == "lost":
                        added = self.effective_graph(name, active, lost)[1]
                        if added:
                            out.append({"step": s, "robot": rid, "change": "repaired",
                                        "edges_added": [list(e[:2]) for e in added]})
            prev = active
        return out

    def as_scenario(self) -> Scenario:
        """The scenario that `swarm simulate` replays this run with: the team as `active` intervals, the graphs
        actually used (live ones, repaired ones) as an explicit schedule. The scenario itself when nothing
        changed at run time."""
        scn = self.scn
        if not self.overrides and not self.changes:
            return scn
        steps, dt = scn.steps, scn.dt
        graphs = {g.name: g for g in scn.topology.graphs}
        schedule: list[tuple[float, str]] = []
        for s, _, name, active, lost in self.segments(0, steps):
            base = self.graphs[name]
            _, added = self.effective_graph(name, active, lost)
            g = base if not added else Graph(f"{name}+repair-{len(graphs)}", base.edges + added)
            for known in graphs.values():  # the same edges under one name
                if known.edges == g.edges:
                    g = known
                    break
            graphs[g.name] = g
            if not schedule or schedule[-1][1] != g.name:
                schedule.append((s * dt, g.name))
        spans = [(s, e, active) for s, e, _, active, _ in self.segments(0, steps)]
        robots = tuple(replace(r, active=_intervals([(s, e) for s, e, a in spans if a[j]], dt, steps))
                       for j, r in enumerate(scn.robots))
        out = replace(scn, robots=robots, topology=Topology(weight=scn.topology.weight, graphs=tuple(graphs.values()),
                                                             schedule=tuple(schedule), period=None), notices=())
        check_membership(out)
        return out


def _intervals(spans: list[tuple[int, int]], dt: float, steps: int) -> tuple[tuple[float, float], ...] | None:
    """A robot's active spans of steps, merged, as [t_start, t_end) intervals (None: the whole run)."""
    merged: list[list[int]] = []
    for a, b in spans:
        if merged and merged[-1][1] == a:
            merged[-1][1] = b
        else:
            merged.append([a, b])
    if merged == [[0, steps]]:
        return None
    return tuple((a * dt, b * dt) for a, b in merged)
