"""`swarm topology`: the switching-topology manager. It owns the schedule of graphs and answers each robot's
request for its neighbour sets (and weights) epoch by epoch, ahead of need, so robots re-declare their
subscribers before a switch and no message of a new neighbour is lost. It also serves the resolved scenario to
agents, the graph epochs to observers, and accepts live changes on `swarm/<ns>/topology/set`, refusing a
graph that would be disconnected.

Its state (how far plans were handed out, the live changes) goes to the launcher on every change, before the
answer that changed it, so a restarted manager takes it back and hands out exactly the plans its predecessor
would have.
"""

from __future__ import annotations

import threading
import time

import zenoh

from agents.defaults import LAUNCHER_GRACE_S, MOVE_GRACE_S, PARTITION_POLL_S, SET_TIMEOUT_S, STATE_REPUBLISH_S
from agents.runtime.process import Context, Role, RunAborted, Start, run_role
from swarm.planner import PLAN_HORIZON_STEPS, TopologyPlanner
from swarm.scenario import ScenarioError, scenario_to_toml
from swarm.wire import messages as msg


class TopologyManager(Role):
    serves = True

    def __init__(self, ctx: Context, horizon_steps: int):
        self.name, self.token_key = "topology", ctx.keys.alive("topology")
        self.session, self.keys, self.presence = ctx.session, ctx.keys, ctx.presence
        self.scn = ctx.scn
        self.text = scenario_to_toml(self.scn)
        self.planner = TopologyPlanner(self.scn, horizon_steps)
        if ctx.resume.planner is not None:
            self.planner.restore(ctx.resume.planner)
        self.lock = threading.Lock()
        self.events = ctx.session.declare_publisher(ctx.keys.topology_event)
        self.membership = ctx.session.declare_publisher(ctx.keys.topology_membership,
                                                        congestion_control=zenoh.CongestionControl.BLOCK)
        self.partition = ctx.session.declare_publisher(ctx.keys.topology_partition,
                                                       congestion_control=zenoh.CongestionControl.BLOCK)
        self.state_pub = ctx.session.declare_publisher(ctx.keys.topology_state,
                                                       congestion_control=zenoh.CongestionControl.BLOCK)
        self.queryables = [
            ctx.session.declare_queryable(ctx.keys.all_plans, self._on_plan),
            ctx.session.declare_queryable(ctx.keys.topology_graph, self._on_graph),
            ctx.session.declare_queryable(ctx.keys.topology_set, self._on_set),
            ctx.session.declare_queryable(ctx.keys.scenario, self._on_scenario),
            ctx.session.declare_queryable(ctx.keys.topology_membership, self._on_membership),
        ]

    def _publish_state(self) -> None:
        """Caller holds the lock."""
        self.state_pub.put(msg.encode_planner_state(self.planner.state()))

    @staticmethod
    def _from(query: zenoh.Query) -> int:
        try:
            return max(0, int(query.parameters.get("from") or 0))
        except ValueError:
            return -1

    def _on_plan(self, query: zenoh.Query) -> None:
        with query:
            rid = self.keys.plan_robot_id(str(query.key_expr))
            k = self._from(query)
            if rid not in self.scn.index_of or k < 0:
                query.reply_err(f"no plan for {query.selector} (robot ids: {', '.join(map(str, self.scn.robot_ids[:20]))})")
                return
            with self.lock:
                before = self.planner.issued_until
                epochs = self.planner.plan(rid, k)
                if self.planner.issued_until != before:
                    self._publish_state()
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
                    start, name = self.planner.set_live(graph=body.graph, edges=body.edges)
                    edges = [list(e) for e in self.planner.graphs[name].edges]
                    self._publish_state()
            except (msg.MessageError, ScenarioError) as exc:
                query.reply_err(str(exc))
                return
            self.events.put(msg.encode_topology_event(start, name, edges))
            query.reply(self.keys.topology_set, msg.encode_ack(graph=name, from_step=start,
                                                                from_time=start * self.scn.dt))

    def _on_membership(self, query: zenoh.Query) -> None:
        """A robot lost for good (asked by the launcher, from the first step it never sent) or joining (asked by
        the robot, from the first step not yet handed out). The state goes to the launcher, then the change to
        every robot (they revise their plans from its step), then the answer."""
        with query:
            try:
                body = msg.decode_membership_request(query.payload.to_bytes() if query.payload is not None else b"")
                with self.lock:
                    if body.drop is not None:
                        rid = body.drop
                        step, added = self.planner.drop(rid, body.from_step, body.repair)
                        change = msg.MembershipChange(step, rid, "lost", added)
                    else:
                        rid = body.join
                        change = msg.MembershipChange(self.planner.join(rid), rid, "joined", [])
                    self._publish_state()
            except (msg.MessageError, ScenarioError) as exc:
                query.reply_err(str(exc))
                return
            self.membership.put(msg.encode_membership(change))
            query.reply(self.keys.topology_membership,
                        msg.encode_ack(robot=change.robot, change=change.change, from_step=change.step,
                                       edges_added=change.edges_added))

    def run(self, start: Start) -> None:
        """Serve (from the callbacks) until the done signal or the launcher is gone; meanwhile report the robots it
        cannot hear (a partition: their tokens gone MOVE_GRACE_S while the run goes on: a robot moving to another
        router is away for less) whenever that set changes."""
        p = self.presence
        heard: set[int] = set()
        unheard: list[int] = []
        missing_since: dict[int, float] = {}
        next_state = time.monotonic()
        done = self.keys.alive("done")
        while not p.done() and not p.launcher_gone():
            with p.cond:
                p.cond.wait(PARTITION_POLL_S)
                if done in p.alive:  # the run is over: robots now leave because it is, not because they are cut off
                    break
                now_alive = {role[1] for role in map(self.keys.alive_role, p.alive) if role and role[0] == "robot"}
            heard |= now_alive
            now = time.monotonic()
            missing_since = {r: missing_since.get(r, now) for r in heard - now_alive}
            missing = sorted(r for r, since in missing_since.items() if now - since > MOVE_GRACE_S)
            if missing != unheard:
                unheard = missing
                self.partition.put(msg.encode_partition(unheard))
            if time.monotonic() >= next_state:
                with self.lock:
                    self._publish_state()
                next_state = time.monotonic() + STATE_REPUBLISH_S


def run_topology(*, endpoint: str, namespace: str, scenario_text: str, horizon_steps: int = PLAN_HORIZON_STEPS,
                 step_timeout_s: float, zenoh_config: str | None = None,
                 launcher_grace_s: float = LAUNCHER_GRACE_S) -> None:
    run_role(lambda ctx: TopologyManager(ctx, horizon_steps), endpoint=endpoint, namespace=namespace,
             role="topology", scenario_text=scenario_text, step_timeout_s=step_timeout_s, zenoh_config=zenoh_config,
             launcher_grace_s=launcher_grace_s)


def set_topology(*, endpoint: str, namespace: str, graph: str | None, edges: list | None,
                 timeout_s: float = SET_TIMEOUT_S, zenoh_config: str | None = None) -> dict:
    """Ask a running topology manager for a live change. Returns its Ack; raises ValueError with its refusal."""
    from swarm.wire.keys import Keys
    from swarm.wire.transport import JoinError, open_client

    keys = Keys(namespace)
    try:
        session = open_client(endpoint, config_file=zenoh_config)
    except JoinError as exc:
        raise RunAborted(f"--connect: {exc}") from None
    with session:
        answers = list(session.get(keys.topology_set, payload=msg.encode_topology_set(graph=graph, edges=edges),
                                   timeout=timeout_s))
    for reply in answers:
        if reply.ok is not None:
            return msg.decode_ack(reply.ok.payload.to_bytes())
        if reply.err is not None:
            raise ValueError(reply.err.payload.to_string())
    raise RunAborted(f"no topology manager answered on {keys.topology_set} within {timeout_s:g} s")
