"""A robot's zenoh wiring, all of it (as `cells.py` is for its sensing): its publishers, the queryables through which
others ask it again for what it sent, the subscribers that fill its stores (agents.robot.inbox), the neighbours'
subscriptions its plan asks for, and the queries it asks: its plan, a join, its own newest state back from a
neighbour, messages again. The step loop (agents.robot.agent) calls it; nothing here decides a step.

Everything received goes through a decoder: what is malformed or foreign is counted in `drops` and dropped.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import zenoh

from agents.defaults import KEEP_SAMPLES, QUERY_TIMEOUT_S
from agents.robot.inbox import NeighbourStore, ReferenceStore, TeamProgress
from agents.robot.plan import Answer, PlanRefused
from agents.runtime.errors import NoAnswer, Refused, RunAborted
from agents.runtime.receipt import Drops, Replies, decoded
from agents.runtime.waits import ask, ask_in_background, newest_heard, replies
from swarm.wire import messages as msg
from swarm.wire.identity import ProcessId
from swarm.wire.keys import Keys, range_selector, step_range
from swarm.wire.outages import Hold
from swarm.wire.report import Report


class RobotLink:
    """Robot `robot_id` on `session`. `on_change(step)`: a membership change from `step` (the plan revises)."""

    def __init__(self, session: zenoh.Session, keys: Keys, robot_id: int, drops: Drops, *,
                 neighbours: NeighbourStore, reference: ReferenceStore | None, progress: TeamProgress,
                 on_change: Callable[[int], None], keep_sent: int):
        self.session, self.keys, self.robot_id, self.drops = session, keys, robot_id, drops
        self.neighbours, self.reference, self.keep_sent = neighbours, reference, keep_sent
        self.on_change = on_change
        self.sent: dict[int, bytes] = {}  # its state messages of the last keep_sent steps, asked again by range
        self.samples: dict[int, bytes] = {}  # its last KEEP_SAMPLES samples, for a launcher that missed some
        self.report: bytes | None = None  # once sent, answered again on its key (the put may be lost)
        self.subs: dict[int, zenoh.Subscriber] = {}  # the neighbours it hears
        cc, rid = zenoh.CongestionControl.BLOCK, robot_id
        self.pub_state = session.declare_publisher(keys.robot_state(rid), congestion_control=cc)
        self.pub_sample = session.declare_publisher(keys.robot_sample(rid), congestion_control=cc)
        self.pub_event = session.declare_publisher(keys.robot_event(rid), congestion_control=cc)
        self.declared = [
            session.declare_queryable(keys.robot_state(rid), partial(self._on_range, self.sent, keys.robot_state(rid))),
            session.declare_queryable(keys.robot_sample(rid),
                                      partial(self._on_range, self.samples, keys.robot_sample(rid))),
            session.declare_queryable(keys.heard_by(rid), self._on_heard),
            session.declare_queryable(keys.robot_report(rid), self._on_report_query),
            session.declare_subscriber(keys.topology_membership, self._on_membership),
            session.declare_subscriber(keys.supervisor_progress, lambda s: progress.offer(s.payload.to_bytes())),
        ]
        if reference is not None:
            self.declared.append(session.declare_subscriber(
                keys.reference_state, lambda s: reference.offer(s.payload.to_bytes())))

    # ---- what it sends ----------------------------------------------------------------------------------------
    def publish_state(self, k: int, payload: bytes) -> None:
        self.sent[k] = payload
        self.sent.pop(k - self.keep_sent, None)
        self.pub_state.put(payload)

    def publish_sample(self, k: int, payload: bytes) -> None:
        self.samples[k] = payload
        if len(self.samples) > KEEP_SAMPLES:
            del self.samples[next(iter(self.samples))]
        self.pub_sample.put(payload)

    def say(self, step: int, text: str) -> None:
        """A plant's event: to the launcher (it prints it) and the viewer (its event log)."""
        self.pub_event.put(msg.RobotEvent(self.robot_id, step, text).encode())

    def held(self, hold: Hold) -> None:
        """How long it held while no launcher led the run, for the launcher that leads it again."""
        self.session.put(self.keys.moved(ProcessId.robot(self.robot_id)), hold.encode())

    def send_report(self, report: Report) -> None:
        self.report = report.encode()
        self.session.put(self.keys.robot_report(self.robot_id), self.report,
                         congestion_control=zenoh.CongestionControl.BLOCK)

    # ---- what it hears and fetches ----------------------------------------------------------------------------
    def hear(self, wanted: set[int]) -> None:
        """Subscribers for robots newly wanted; those no longer wanted undeclared and forgotten."""
        for rid in list(self.subs.keys() - wanted):
            self.subs.pop(rid).undeclare()
            self.neighbours.forget(rid)
        for rid in sorted(wanted - self.subs.keys()):
            handler = partial(lambda r, s: self.neighbours.offer(s.payload.to_bytes(), sender=r), rid)
            self.subs[rid] = self.session.declare_subscriber(self.keys.robot_state(rid), handler)

    def pull_neighbour(self, robot_id: int, lo: int, hi: int) -> None:
        """Ask robot `robot_id` again for its messages of steps [lo, hi) (those it still holds)."""
        for payload in replies(self.session, range_selector(self.keys.robot_state(robot_id), lo, hi), self.drops):
            self.neighbours.offer(payload, sender=robot_id, steps=range(lo, hi))

    def pull_reference(self, lo: int, hi: int) -> None:
        for payload in replies(self.session, range_selector(self.keys.reference_state, lo, hi), self.drops):
            self.reference.offer(payload)

    def ask_plan(self, from_step: int, answer: Callable[[Answer], None], done: Callable[[], None]) -> None:
        """One plan request to the topology manager, answered on zenoh's callback thread (agents.robot.plan): the
        first valid plan for this robot; malformed and foreign replies are counted and dropped (the plan asks again
        if none was valid), and a refusal ends the run."""
        got = Replies(msg.TopologyPlan.decode, drops=self.drops, accept=lambda p: p.robot_id == self.robot_id,
                      refuses=True)

        def on_end() -> None:
            if got.value is None and got.refusal is not None:
                answer(PlanRefused(f"topology manager refused the plan: {got.refusal}"))
            done()

        selector = f"{self.keys.topology_plan(self.robot_id)}?from={from_step}"
        ask_in_background(self.session, selector, got, on_value=lambda p: answer(p.epochs), on_end=on_end,
                          timeout_s=QUERY_TIMEOUT_S)

    def ask_to_join(self, timeout_s: float) -> int:
        """Back in the team (it was out for good): the step the topology manager lets it join from."""
        key = self.keys.topology_membership
        try:
            ack = ask(self.session, key, msg.MemberAck.decode, timeout_s=timeout_s, drops=self.drops,
                      payload=msg.MembershipRequest(join=self.robot_id).encode(), refuses=True,
                      accept=lambda a: a.robot == self.robot_id and a.change == "joined")
        except Refused as exc:
            raise RunAborted(f"cannot join: {exc.text}") from None
        except NoAnswer as exc:
            raise RunAborted(f"no topology manager answered on {key}{exc.note()}") from None
        return ack.from_step

    def newest_heard(self, after_step: int) -> msg.RobotState | None:
        """Its own newest state that any neighbour heard, if after `after_step`."""
        return newest_heard(self.session, self.keys, self.robot_id, self.drops, after_step=after_step)

    # ---- what others ask of it --------------------------------------------------------------------------------
    def _on_membership(self, sample: zenoh.Sample) -> None:
        change = decoded(msg.MembershipChange.decode, sample.payload.to_bytes(), self.drops)
        if change is not None:
            self.on_change(change.step)

    def _on_range(self, held: dict[int, bytes], key: str, query: zenoh.Query) -> None:
        """Messages again, for `?from=;to=`: a neighbour that missed some, or the launcher missing samples. The
        reply goes on this robot's own key (a query of every robot's, `robot/*/state`, has no key to reply on)."""
        with query:
            rng = step_range(query.parameters)
            if rng is None:
                self.drops()
                query.reply_err("expected ?from=<step>;to=<step>")
                return
            for step in range(*rng):
                payload = held.get(step)
                if payload is not None:
                    query.reply(key, payload)

    def _on_heard(self, query: zenoh.Query) -> None:
        """The newest message this robot holds from robot <j> (a restarted robot takes its state back)."""
        with query:
            rid = self.keys.heard_robot_id(str(query.key_expr))
            payload = self.neighbours.newest_payload(rid)
            if payload is not None:
                query.reply(self.keys.heard_of(rid, self.robot_id), payload)

    def _on_report_query(self, query: zenoh.Query) -> None:
        """The report again, for a launcher that missed the put (the session was down when it was sent)."""
        with query:
            if self.report is not None:
                query.reply(self.keys.robot_report(self.robot_id), self.report)
