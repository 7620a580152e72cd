"""`swarm topology`: the switching-topology manager. It owns the schedule of graphs and answers each robot's
request for its neighbour sets (and weights) epoch by epoch, ahead of need, so robots re-declare their
subscribers before a switch and no message of a new neighbour is lost. It also serves the resolved scenario to
agents, the graph epochs to observers, and accepts live changes on `swarm/<ns>/topology/set`, refusing a
graph that would be disconnected. With `[communication]` the graph is the robots' own (they decide their edges from
the poses they sense): the manager watches it from their samples and publishes each record step's edges, lambda2
and parts on `topology/observed` (swarm.graph_watch); its graph epochs are then the observed ones.

Its state (how far plans were handed out, the live changes) goes to the launcher on every change, before the
answer that changed it, so a restarted manager takes it back and hands out exactly the plans its predecessor
would have.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable

import zenoh

from agents.defaults import (
    LAUNCHER_GRACE_S,
    MOVE_GRACE_S,
    OBSERVER_DRAIN_S,
    PARTITION_POLL_S,
    PRESENCE_POLL_S,
    SET_TIMEOUT_S,
    STATE_REPUBLISH_S,
    WATCH_WAIT_S,
)
from agents.runtime.errors import NoAnswer, Refused
from agents.runtime.process import Context, Role, RunAborted, Start, run_role
from agents.runtime.receipt import Drops, decoded, robot_sample
from agents.runtime.waits import ask
from swarm.graph_watch import GraphWatch, Observation, change_line
from swarm.planner import PLAN_HORIZON_STEPS, TopologyPlanner
from swarm.scenarios import ScenarioError, scenario_to_toml
from swarm.wire import messages as msg
from swarm.wire.identity import TOPOLOGY
from swarm.wire.spec import MessageError


class TopologyManager(Role):
    serves = True

    def __init__(self, ctx: Context, horizon_steps: int):
        self.session, self.keys, self.presence = ctx.session, ctx.keys, ctx.presence
        self.scn, self.drops = ctx.scn, ctx.drops
        self.text = scenario_to_toml(self.scn)
        self.planner = TopologyPlanner(self.scn, horizon_steps)
        if ctx.resume.planner is not None:
            self.planner.restore(ctx.resume.planner.as_dict())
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
        self.watch = GraphWatch(self.scn) if self.scn.communication is not None else None
        if self.watch is not None:  # the graph follows the robots: watch it (from the samples that come from now)
            self.watch_lock = threading.Lock()  # the watch's own: its lambda2 never holds up the planner's queries
            self.complete: queue.SimpleQueue = queue.SimpleQueue()  # record steps whose samples are all in
            self.observer = threading.Thread(target=self._observe, name="graph-watch", daemon=True)
            self.observer.start()
            self.observed = ctx.session.declare_publisher(ctx.keys.topology_observed,
                                                          congestion_control=zenoh.CongestionControl.BLOCK)
            self.queryables.append(ctx.session.declare_subscriber(ctx.keys.all_samples, self._on_sample))  # kept

    def _publish_state(self) -> None:
        """Caller holds the lock."""
        self.state_pub.put(msg.PlannerState.of(self.planner.state()).encode())

    @staticmethod
    def _from(query: zenoh.Query) -> int:
        try:
            return max(0, int(query.parameters.get("from") or 0))
        except ValueError:
            return -1

    def _request(self, query: zenoh.Query, kind: type[msg.Message]):
        """The request a query carries; a malformed one is counted (and refused by the caller's reply_err)."""
        try:
            return kind.decode(query.payload.to_bytes() if query.payload is not None else b"")
        except MessageError:
            self.drops()
            raise

    def _on_plan(self, query: zenoh.Query) -> None:
        with query:
            rid = self.keys.plan_robot_id(str(query.key_expr))
            k = self._from(query)
            if rid not in self.scn.index_of or k < 0:
                self.drops()
                query.reply_err(f"no plan for {query.selector} (robot ids: {', '.join(map(str, self.scn.robot_ids[:20]))})")
                return
            with self.lock:
                before = self.planner.issued_until
                epochs = self.planner.plan(rid, k)
                if self.planner.issued_until != before:
                    self._publish_state()
            query.reply(self.keys.topology_plan(rid), msg.TopologyPlan(rid, epochs).encode())

    def _on_sample(self, sample: zenoh.Sample) -> None:
        """[communication]: a robot's sample; a record step's last one goes to the observer thread."""
        s = robot_sample(sample.payload.to_bytes(), str(sample.key_expr), self.scn.index_of, self.drops)
        if s is None:
            return
        with self.watch_lock:
            complete = self.watch.gather(s.robot_id, s.step, s.pose, s.links)
        if complete is not None:
            self.complete.put(complete)

    def _observe(self) -> None:
        """The observer thread: each complete record step's graph (edges, parts, lambda2: swarm.graph_watch), in the
        order the steps completed, joined to the epochs and published; off zenoh's callback threads."""
        while (complete := self.complete.get()) is not None:
            seen = self.watch.observe(*complete)
            with self.watch_lock:
                self.watch.record(seen)
            self.observed.put(msg.GraphObserved(seen.step, seen.step * self.scn.dt, [list(e) for e in seen.edges],
                                                seen.lambda2, seen.parts).encode())

    def _graph_epochs(self, from_step: int) -> list[tuple]:
        """The graph epochs from `from_step`: the plan's, or with [communication] the observed ones so far."""
        if self.watch is None:
            return self.planner.graph_epochs(from_step)
        w = self.scn.communication.weight
        return [(e.start, e.end, "proximity", [[a, b, w] for a, b in e.edges], list(self.scn.robot_ids))
                for e in self.watch.epochs_from(from_step)]

    def _on_graph(self, query: zenoh.Query) -> None:
        with query:
            with self.lock if self.watch is None else self.watch_lock:
                epochs = self._graph_epochs(max(0, self._from(query)))
            query.reply(self.keys.topology_graph, msg.GraphEpochs([msg.GraphEpoch(*e) for e in epochs]).encode())

    def _on_scenario(self, query: zenoh.Query) -> None:
        with query:
            query.reply(self.keys.scenario, self.text)

    def _on_set(self, query: zenoh.Query) -> None:
        with query:
            try:
                body = self._request(query, msg.TopologySet)
                with self.lock:
                    start, name = self.planner.set_live(graph=body.graph, edges=body.edges)
                    edges = [list(e) for e in self.planner.graphs[name].edges]
                    self._publish_state()
            except (MessageError, ScenarioError) as exc:
                query.reply_err(str(exc))
                return
            self.events.put(msg.TopologyEvent(start, name, edges).encode())
            query.reply(self.keys.topology_set, msg.SetAck(name, start, start * self.scn.dt).encode())

    def _on_membership(self, query: zenoh.Query) -> None:
        """A robot lost for good (asked by the launcher, from the first step it never sent) or joining (asked by
        the robot, from the first step not yet handed out). The state goes to the launcher, then the change to
        every robot (they revise their plans from its step), then the answer."""
        with query:
            try:
                body = self._request(query, msg.MembershipRequest)
                with self.lock:
                    if body.drop is not None:
                        rid = body.drop
                        step, added = self.planner.drop(rid, body.from_step, body.repair)
                        change = msg.MembershipChange(step, rid, "lost", added)
                    else:
                        rid = body.join
                        change = msg.MembershipChange(self.planner.join(rid), rid, "joined", [])
                    self._publish_state()
            except (MessageError, ScenarioError) as exc:
                query.reply_err(str(exc))
                return
            self.membership.put(change.encode())
            query.reply(self.keys.topology_membership,
                        msg.MemberAck(change.robot, change.change, change.step, change.edges_added).encode())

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
        robot_of = self.keys.token_process
        while not p.done() and not p.launcher_gone():
            with p.cond:
                p.cond.wait(PARTITION_POLL_S)
                if done in p.alive:  # the run is over: robots now leave because it is, not because they are cut off
                    break
                now_alive = {pid.robot_id for pid in map(robot_of, p.alive) if pid is not None and pid.is_robot}
            with self.lock:  # a robot out of the team for good is not cut off: it is gone
                out = self.planner.out_for_good()
            heard = (heard | now_alive) - out
            now = time.monotonic()
            missing_since = {r: missing_since.get(r, now) for r in heard - now_alive}
            missing = sorted(r for r, since in missing_since.items() if now - since > MOVE_GRACE_S)
            if missing != unheard:
                unheard = missing
                self.partition.put(msg.Partition(unheard).encode())
            if time.monotonic() >= next_state:
                with self.lock:
                    self._publish_state()
                next_state = time.monotonic() + STATE_REPUBLISH_S
        if self.watch is not None:  # the steps already complete are still published
            self.complete.put(None)
            self.observer.join(OBSERVER_DRAIN_S)


def run_topology(*, endpoint: str, namespace: str, scenario_text: str, horizon_steps: int = PLAN_HORIZON_STEPS,
                 step_timeout_s: float, zenoh_config: str | None = None,
                 launcher_grace_s: float = LAUNCHER_GRACE_S) -> None:
    run_role(lambda ctx: TopologyManager(ctx, horizon_steps), process=TOPOLOGY, endpoint=endpoint,
             namespace=namespace, scenario_text=scenario_text, step_timeout_s=step_timeout_s, zenoh_config=zenoh_config,
             launcher_grace_s=launcher_grace_s)


def _client(endpoint: str, zenoh_config: str | None) -> zenoh.Session:
    """A client session for a command against a running swarm; RunAborted naming --connect if it cannot join."""
    from swarm.wire.transport import JoinError, open_client

    try:
        return open_client(endpoint, config_file=zenoh_config)
    except JoinError as exc:
        raise RunAborted(f"--connect: {exc}") from None


def set_topology(*, endpoint: str, namespace: str, graph: str | None, edges: list | None,
                 timeout_s: float = SET_TIMEOUT_S, zenoh_config: str | None = None) -> msg.SetAck:
    """Ask a running topology manager for a live change. Returns its SetAck; raises ValueError with its refusal.
    A malformed or foreign reply is dropped, and the wait goes on for the manager's own."""
    from swarm.wire.keys import Keys

    keys = Keys(namespace)
    with _client(endpoint, zenoh_config) as session:
        try:
            return ask(session, keys.topology_set, msg.SetAck.decode, timeout_s=timeout_s, drops=Drops(),
                       payload=msg.TopologySet(graph, edges).encode(), refuses=True,
                       every_s=timeout_s)  # asked once: a second ask would be a second change
        except Refused as exc:
            raise ValueError(exc.text) from None
        except NoAnswer as exc:
            raise RunAborted(f"no topology manager answered on {keys.topology_set} within {timeout_s:g} s"
                             f"{exc.note()}") from None


def watch_topology(*, endpoint: str, namespace: str, echo: Callable[[str], None], every: bool = False,
                   timeout_s: float = WATCH_WAIT_S, zenoh_config: str | None = None) -> int:
    """`swarm topology watch`: print a running [communication] swarm's graph as it changes (a line per record step
    whose edges changed, every record step with `every`; swarm.graph_watch.change_line) until the run is over and
    its topology manager has gone, or the launcher is gone. Returns the record steps seen. RunAborted when no
    manager answers within `timeout_s` (it may be started before the run); ValueError when the swarm's graph is a
    schedule of its own ([topology])."""
    from agents.runtime.presence import Presence
    from agents.runtime.process import fetch_scenario
    from swarm.wire.keys import Keys

    keys = Keys(namespace)
    with _client(endpoint, zenoh_config) as session:
        got: queue.SimpleQueue = queue.SimpleQueue()  # subscribed first: a lockstep run may be over in a second
        sub = session.declare_subscriber(keys.topology_observed, lambda s: got.put(s.payload.to_bytes()))
        presence, drops = Presence(session, keys), Drops()
        scn = fetch_scenario(session, keys, presence, drops, timeout_s)
        if scn.communication is None:
            raise ValueError(f"{scn.name}: its graph is the scenario's [topology] schedule, not the robots' own; "
                             f"`swarm topology watch` follows a [communication] run (range-limited graphs)")
        manager = keys.token(TOPOLOGY)
        before, seen = None, 0

        def running() -> bool:
            with presence.cond:
                manager_there = manager in presence.alive
            return not (presence.done_seen() and not manager_there) and not presence.launcher_gone()

        while running() or not got.empty():
            try:
                payload = got.get(timeout=PRESENCE_POLL_S)
            except queue.Empty:
                continue
            o = decoded(msg.GraphObserved.decode, payload, drops)
            if o is None:
                continue
            now = Observation(o.step, [tuple(e) for e in o.edges], o.lambda2, o.parts)
            line = change_line(before, now, o.t, every=every)
            if line is not None:
                echo(line)
            before, seen = now, seen + 1
        sub.undeclare()
        return seen
