"""`swarm topology`: the switching-topology manager. It owns the schedule of graphs and answers each robot's
request for its neighbour sets (and weights) epoch by epoch, ahead of need, so robots re-declare their
subscribers before a switch and no message of a new neighbour is lost. It also serves the resolved scenario to
agents, the graph epochs to observers, and accepts live changes on `swarm/<ns>/topology/set`, refusing a
graph that would be disconnected.
"""

from __future__ import annotations

import threading

import zenoh

from agents.common import Presence, RunAborted
from swarm import messages as msg
from swarm.keys import Keys
from swarm.planner import TopologyPlanner
from swarm.scenario import ScenarioError, parse_scenario_text, scenario_to_toml


class TopologyManager:
    def __init__(self, session: zenoh.Session, keys: Keys, scenario_text: str, horizon_steps: int):
        self.session, self.keys = session, keys
        self.scn = parse_scenario_text(scenario_text)
        self.text = scenario_to_toml(self.scn)
        self.planner = TopologyPlanner(self.scn, horizon_steps)
        self.lock = threading.Lock()
        self.events = session.declare_publisher(keys.topology_event)
        self.queryables = [
            session.declare_queryable(keys.all_plans, self._on_plan),
            session.declare_queryable(keys.topology_graph, self._on_graph),
            session.declare_queryable(keys.topology_set, self._on_set),
            session.declare_queryable(keys.scenario, self._on_scenario),
        ]

    @staticmethod
    def _from(query: zenoh.Query) -> int:
        try:
            return max(0, int(query.parameters.get("from") or 0))
        except ValueError:
            return -1

    def _on_plan(self, query: zenoh.Query) -> None:
        with query:
            tail = str(query.key_expr).rsplit("/", 1)[1]
            rid = int(tail) if tail.isdigit() else None
            k = self._from(query)
            if rid not in self.scn.index_of or k < 0:
                query.reply_err(f"no plan for {query.selector} (robot ids: {', '.join(map(str, self.scn.robot_ids[:20]))})")
                return
            with self.lock:
                epochs = self.planner.plan(rid, k)
            query.reply(self.keys.topology_plan(rid), msg.encode_plan(rid, epochs))

    def _on_graph(self, query: zenoh.Query) -> None:
        with query:
            with self.lock:
                epochs = self.planner.graph_epochs(max(0, self._from(query)))
            query.reply(self.keys.topology_graph, msg.encode_graph_epochs(epochs))

    def _on_scenario(self, query: zenoh.Query) -> None:
        with query:
            query.reply(self.keys.scenario, self.text)

    def _on_set(self, query: zenoh.Query) -> None:
        with query:
            try:
                body = msg.decode_topology_set(query.payload.to_bytes() if query.payload is not None else b"")
                with self.lock:
                    start, name = self.planner.set_live(graph=body.get("graph"), edges=body.get("edges"))
                    edges = [list(e) for e in self.planner.graphs[name].edges]
            except (msg.MessageError, ScenarioError) as exc:
                query.reply_err(str(exc))
                return
            self.events.put(msg.encode_topology_event(start, name, edges))
            query.reply(self.keys.topology_set, msg.encode_ack(graph=name, from_step=start,
                                                                from_time=start * self.scn.dt))


def run_topology(*, endpoint: str, namespace: str, scenario_text: str, horizon_steps: int = 1000) -> None:
    from swarm.transport import open_client

    keys = Keys(namespace)
    with open_client(endpoint) as session:
        presence = Presence(session, keys)
        manager = TopologyManager(session, keys, scenario_text, horizon_steps)
        token = session.liveliness().declare_token(keys.alive("topology"))
        try:
            presence.wait_for(lambda alive: keys.alive("done") in alive or presence.launcher_gone(), 1e9,
                              "the end of the run")
        finally:
            token.undeclare()
            del manager


def set_topology(*, endpoint: str, namespace: str, graph: str | None, edges: list | None,
                 timeout_s: float = 5.0) -> dict:
    """Ask a running topology manager for a live change. Returns its ack; raises ValueError with its refusal."""
    from swarm.transport import open_client

    keys = Keys(namespace)
    try:
        session = open_client(endpoint)
    except zenoh.ZError:
        raise RunAborted(f"--connect: no zenoh router answers at {endpoint}") from None
    with session:
        replies = list(session.get(keys.topology_set, payload=msg.encode_topology_set(graph=graph, edges=edges),
                                   timeout=timeout_s))
    for reply in replies:
        if reply.ok is not None:
            return msg.decode_ack(reply.ok.payload.to_bytes())
        if reply.err is not None:
            raise ValueError(reply.err.payload.to_string())
    raise RunAborted(f"no topology manager answered on {keys.topology_set} within {timeout_s:g} s")
