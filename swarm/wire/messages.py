"""The wire protocol: every message of a run, declared once (swarm.wire.spec makes each declaration its
dataclass, encoder, decoder and validation). No pickle: versioned msgpack maps, `{"v": 1, "t": <tag>, ...}`.

`X.decode(payload)` returns the message or raises MessageError naming the field; receivers count it and drop it
(`agents.runtime.waits.decoded`). `x.encode()` is its payload. docs/protocol.md's table of messages is made from
these declarations (`python -m swarm.wire.protocol_doc`), and a test keeps the two equal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from swarm.law import N_STATE
from swarm.planner import Epoch
from swarm.wire.fields import (
    Bool,
    Bytes,
    Float,
    Floats,
    Int,
    ListOf,
    MessageError,
    Nested,
    Nullable,
    Str,
    Struct,
    Type,
    rejected,
)
from swarm.wire.identity import ProcessId
from swarm.wire.spec import VERSION, Message, message, wire

__all__ = ["VERSION", "MessageError"]  # and every message below

ROBOT_ID = Int(lo=1)
STEP = Int(lo=0)
COUNT = Int(lo=0)
COUNTERS = Struct(COUNT, COUNT, make=lambda a, b: [a, b], parts=list, doc="[acting, infeasible]")
LINK_COUNTS = Struct(COUNT, COUNT, make=lambda a, b: [a, b], parts=list, doc="[edges added, edges removed]")
EDGE = Struct(ROBOT_ID, ROBOT_ID, Float(), make=lambda i, j, w: [i, j, w], parts=list, doc="[i, j, b_ji]")
PAIR = Struct(ROBOT_ID, ROBOT_ID, make=lambda i, j: [i, j], parts=list, doc="[i, j]")
REPAIR = Str("chain", "none")


class Process(Type):
    """A process's name ("robot 3", "reference"), held as its ProcessId."""

    doc = 'process name ("robot 3", "reference", ...)'

    def check(self, v, where):
        try:
            if type(v) is str:
                return ProcessId.parse(v)
        except ValueError:
            pass
        raise rejected(where, "a process name (robot N, reference, topology, ...)", v)

    def pack(self, v):
        return str(v)

    def invalid(self):
        return ["robot", "robot x", "nobody", 3, None]


class EdgeRequest(Type):
    """An edge as a person asks for it: [i, j] or [i, j, b_ji] (the planner checks the robots and the weight)."""

    doc = "[i, j] or [i, j, b_ji]"

    def check(self, v, where):
        if (type(v) is not list or len(v) not in (2, 3) or any(type(x) is not int for x in v[:2])
                or (len(v) == 3 and not (type(v[2]) in (int, float) and math.isfinite(v[2])))):
            raise rejected(where, "an edge [i, j] or [i, j, weight]", v)
        return v

    def invalid(self):
        return [[1], [1, 2, 3, 4], ["a", 2], [1, 2, math.nan], 7]


# ---- per step ------------------------------------------------------------------------------------------------


@message("state")
class RobotState(Message):
    """Robot `robot_id` at step `step`: what a neighbour needs (zeta1, zhat1, zhat2, and uhat1 of the step before,
    in swarm.law's N_EXCHANGED order), the pose for observers, zhat3 and its sliding gains, so that the message
    holds the robot's complete state (a restarted robot can take it back from a neighbour)."""

    robot_id: int = wire("id", ROBOT_ID, "the robot")
    step: int = wire("k", STEP, "its step k")
    exchanged: list[float] = wire("x", Floats(4), "zeta1, zhat1, zhat2, uhat1 of step k - 1 (swarm.law rows 0-3)")
    pose: list[float] = wire("p", Floats(3), "x [m], y [m], theta [rad]")
    zhat3: float = wire("z", Float(), "zhat3")
    rho: list[float] = wire("r", Floats(2), "its sliding gains rho1, rho2")
    quiet: bool | None = wire("q", Nullable(Bool()), "true: a lockstep message [network]'s trigger holds back (put "
                              "for the step's barrier only; its neighbours keep what it last sent); absent: sent",
                              default=None, omit_none=True)
    out: tuple[int, int] | None = wire("o", Nullable(Struct(STEP, Int(lo=-1), doc="[from step, until step or -1]")),
                                       "out of the team and frozen at this pose from step `from` to before `until` "
                                       "(-1: no end known): an obstacle for the others' safety filters (put on the "
                                       "pose cells only); absent: in the team", default=None, omit_none=True)
    links: list[int] | None = wire("l", Nullable(ListOf(ROBOT_ID)), "with [communication]: the robots it was linked "
                                   "with at the step before (realtime: an edge is used only while both ends list "
                                   "it)", default=None, omit_none=True)

    def full_state(self) -> list[float]:
        """The state in swarm.law's row order: the exchanged rows, zhat3, x, y, theta, rho1, rho2."""
        return [*self.exchanged, self.zhat3, *self.pose, *self.rho]


@dataclass(frozen=True, slots=True)
class ReferenceState:
    """System 0 at step `step`: q0 = (x0, y0, theta0), (v0, omega0), and z20 of eq. (8) for the scenario's k3."""

    step: int
    q0: list[float]
    u0: list[float]
    z20: float


@message("ref")
class ReferenceBatch(Message):
    """System 0 at consecutive steps from `first_step` (lockstep sends them in batches, realtime one batch ahead),
    z20 computed once by the reference process with the simulator's own function."""

    first_step: int = wire("k", STEP, "the first step")
    q0s: list[list[float]] = wire("q", ListOf(Floats(3)), "x0 [m], y0 [m], theta0 [rad] per step")
    u0s: list[list[float]] = wire("u", ListOf(Floats(2)), "v0 [m/s], omega0 [rad/s] per step")
    z20s: list[float] = wire("z", ListOf(Float()), "z20 per step")

    def validate(self) -> None:
        if not len(self.q0s) == len(self.u0s) == len(self.z20s):
            raise MessageError(f"q, u, z: expected lists of the same length, got {len(self.q0s)}, {len(self.u0s)}, "
                               f"{len(self.z20s)}")

    def states(self) -> list[ReferenceState]:
        k = self.first_step
        return [ReferenceState(k + i, q, u, z) for i, (q, u, z) in enumerate(zip(self.q0s, self.u0s, self.z20s))]


# ---- samples and reports ------------------------------------------------------------------------------------------


@message("sample")
class Sample(Message):
    """Robot `robot_id` at a checkpoint step (every record step, and at least every CHECKPOINT_MAX_STEPS): its
    pose and command for the trajectory, and the rest of its state, so that the launcher holds a checkpoint from
    which a restarted robot resumes exactly. `incarnation` counts the robot's restarts (the launcher ignores what
    an earlier, dead incarnation still had in flight)."""

    robot_id: int = wire("id", ROBOT_ID, "the robot")
    step: int = wire("k", STEP, "the step")
    pose: list[float] = wire("p", Floats(3), "x [m], y [m], theta [rad]")
    command: list[float] = wire("u", Floats(2), "v [m/s], omega [rad/s] applied over the step that starts here")
    rest: list[float] = wire("s", Floats(7), "zeta1, zhat1, zhat2, uhat1 of the step before, zhat3, rho1, rho2")
    incarnation: int = wire("n", COUNT, "its restarts so far", default=0)
    active: bool = wire("a", Bool(), "in the team at this step (else frozen where it left)", default=True)
    filtering: bool = wire("f", Bool(), "with [safety]: the safety filter changed this step's command",
                           default=False)
    network: list[float] | None = wire("w", Nullable(ListOf(Float())), "with [network]: what its end of the "
                                       "modelled network holds (swarm.network_one's snapshot)", default=None,
                                       omit_none=True)
    counters: list[int] | None = wire("c", Nullable(COUNTERS), "with [safety]: "
                                      "its filter's [acting, infeasible] steps before this one (this incarnation's "
                                      "and its predecessors')", default=None, omit_none=True)
    links: list[int] | None = wire("l", Nullable(ListOf(ROBOT_ID)), "with [communication]: the robots it was "
                                   "linked with at the step before (the hysteresis state its successor starts from)",
                                   default=None, omit_none=True)
    link_counts: list[int] | None = wire("lc", Nullable(LINK_COUNTS), "with [communication]: its edges added and "
                                         "removed before this step", default=None, omit_none=True)

    def full_state(self) -> list[float]:
        """The state in swarm.law's row order (rows 0-4, x, y, theta, then rho1, rho2)."""
        return [*self.rest[:5], *self.pose, *self.rest[5:]]


# ---- topology ------------------------------------------------------------------------------------------------------


EPOCH = Struct(
    STEP, STEP, ListOf(Struct(ROBOT_ID, Float())), Bool(), Struct(Float(), Float()), Nullable(ListOf(ROBOT_ID)),
    make=lambda start, end, nbrs, active, shift, seed: Epoch(start, end, tuple(nbrs), active, shift,
                                                             None if seed is None else tuple(seed)),
    parts=lambda e: (e.start, e.end, e.neighbours, e.active, e.shift, e.seed),
    doc="[start, end, [[neighbour id, b_ji], ...], active, [shift x, shift y], seed ids or null]")


@message("plan")
class TopologyPlan(Message):
    """A robot's part of the graph, epoch by epoch (the topology manager's answer on its plan key)."""

    robot_id: int = wire("id", ROBOT_ID, "the robot")
    epochs: list[Epoch] = wire("epochs", ListOf(EPOCH), "consecutive epochs")


@dataclass(frozen=True)
class GraphEpoch:
    """Observers' view of the graph from `start` to `end`: its name, its edges [[i, j, b], ...], the robots active."""

    start: int
    end: int
    graph: str
    edges: list
    active: list


@message("graph")
class GraphEpochs(Message):
    """The graph epochs from a step on, as edge lists, for observers."""

    epochs: list[GraphEpoch] = wire("epochs", ListOf(Struct(
        STEP, STEP, Str(), ListOf(EDGE), ListOf(ROBOT_ID), make=GraphEpoch,
        parts=lambda e: (e.start, e.end, e.graph, e.edges, e.active),
        doc="[start, end, graph name, [[i, j, b_ji], ...], active robot ids]")), "consecutive epochs")


@message("set")
class TopologySet(Message):
    """A live change asked of the topology manager: a graph of the scenario by name, or edges (exactly one)."""

    graph: str | None = wire("graph", Nullable(Str()), "a graph of the scenario", default=None, omit_none=True)
    edges: list | None = wire("edges", Nullable(ListOf(EdgeRequest())), "or these edges", default=None,
                              omit_none=True)

    def validate(self) -> None:
        if (self.graph is None) == (self.edges is None):
            raise MessageError("set: give exactly one of 'graph' (a name) or 'edges' (a list of [i, j] or [i, j, w])")


@message("event")
class TopologyEvent(Message):
    """An accepted live change: graph `graph` with `edges` from step `from_step`."""

    from_step: int = wire("from", STEP, "the first step it holds")
    graph: str = wire("graph", Str(), "its name")
    edges: list = wire("edges", ListOf(EDGE), "its edges", default=[])


@message("ack")
class SetAck(Message):
    """The topology manager's yes to a live change."""

    graph: str = wire("graph", Str(), "the graph now in use")
    from_step: int = wire("from_step", STEP, "from this step")
    from_time: float = wire("from_time", Float(), "from this time [s]")


@message("ack")
class MemberAck(Message):
    """The topology manager's yes to a membership request."""

    robot: int = wire("robot", ROBOT_ID, "the robot")
    change: str = wire("change", Str("lost", "joined"), "what changed")
    from_step: int = wire("from_step", STEP, "from this step")
    edges_added: list = wire("edges_added", ListOf(EDGE), "the repair edges (a loss, --repair chain)")


@message("planner")
class PlannerState(Message):
    """What a restarted topology manager needs to hand out exactly the plans its predecessor would have
    (swarm.planner.TopologyPlanner.state): how far plans were handed out, the live changes, the losses and joins."""

    issued_until: int = wire("issued_until", STEP, "plans were handed out up to this step")
    overrides: list = wire("overrides", ListOf(Struct(STEP, Str(), ListOf(EDGE), make=lambda *v: list(v), parts=list,
                                                      doc="[start, graph name, edges]")), "the live changes")
    changes: list = wire("changes", ListOf(Struct(STEP, ROBOT_ID, Str("lost", "joined"), REPAIR,
                                                  make=lambda *v: list(v), parts=list,
                                                  doc="[step, robot, lost | joined, repair]")),
                         "the runtime membership changes", default=[])

    @classmethod
    def of(cls, state: dict) -> PlannerState:
        """From the planner's plain state."""
        return cls(state["issued_until"], state["overrides"], state["changes"])

    def as_dict(self) -> dict:
        """The planner's plain state (TopologyPlanner.restore takes it)."""
        return {"issued_until": self.issued_until, "overrides": self.overrides, "changes": self.changes}

    def rank(self) -> tuple[int, int, int]:
        """Newer states know more: more changes, more overrides, plans handed out further."""
        return len(self.changes), len(self.overrides), self.issued_until


@message("member")
class MembershipChange(Message):
    """A runtime change of the team, published by the topology manager: robots revise their plans from `step`,
    observers show it."""

    step: int = wire("k", STEP, "from this step")
    robot: int = wire("id", ROBOT_ID, "the robot")
    change: str = wire("change", Str("lost", "joined"), "what changed")
    edges_added: list = wire("edges_added", ListOf(EDGE), "the repair edges (a loss, --repair chain)")


@message("member?")
class MembershipRequest(Message):
    """To the topology manager: lose robot `drop` from `from_step` (the launcher, for a robot gone for good; None:
    the first step not yet handed out), or let robot `join` join (the robot itself, started against a running
    swarm)."""

    drop: int | None = wire("drop", Nullable(ROBOT_ID), "the robot to take out", default=None)
    join: int | None = wire("join", Nullable(ROBOT_ID), "or the robot that joins", default=None)
    from_step: int | None = wire("from", Nullable(STEP), "from this step (null: the first not handed out)",
                                 default=None)
    repair: str = wire("repair", REPAIR, "how the graph is mended", default="chain")

    def validate(self) -> None:
        if (self.drop is None) == (self.join is None):
            raise MessageError("member?: give exactly one of drop (a robot id) or join (a robot id)")


@message("robot_event")
class RobotEvent(Message):
    """A line a robot's plant reports while the run goes on (the launcher prints it, the viewer logs it)."""

    robot_id: int = wire("id", ROBOT_ID, "the robot")
    step: int = wire("k", STEP, "at this step")
    text: str = wire("text", Str(), "what happened")


# ---- supervision ---------------------------------------------------------------------------------------------------


@message("resume")
class Resume(Message):
    """The launcher's answer to a process that (re)joins a run: where it stands.

    A robot of a run that has not started begins at step 0 from its initial state. Once the run is under way, a
    robot resumes from `step` with its complete `state` there (lockstep: the newest step at which every robot has
    a checkpoint, so that its neighbours still hold every message it must re-read; realtime: its own newest
    checkpoint), and re-runs the steps up to `swarm_step`, the furthest any robot had reported. The reference
    resumes publishing from `step`; the topology manager takes over `planner`."""

    started: bool = wire("started", Bool(), "the run is under way", default=False)
    incarnation: int = wire("n", COUNT, "the process's restarts, this one included", default=0)
    step: int = wire("k", STEP, "resume from this step", default=0)
    state: list[float] | None = wire("s", Nullable(Floats(N_STATE)), "a robot's complete state there (swarm.law rows)",
                                     default=None)
    swarm_step: int = wire("swarm", Int(lo=-1), "the furthest step any robot reported", default=0)
    planner: PlannerState | None = wire("planner", Nullable(Nested(PlannerState)), "the topology manager's state",
                                        default=None)
    absent: bool = wire("absent", Bool(), "a robot out of the team for good (lost): it may join again",
                        default=False)
    network: list[float] | None = wire("network", Nullable(ListOf(Float())), "with [network]: its checkpoint's "
                                       "end of the modelled network", default=None, omit_none=True)
    counters: list[int] | None = wire("counters", Nullable(COUNTERS),
                                      "with [safety]: its filter's [acting, infeasible] steps at its checkpoint",
                                      default=None, omit_none=True)
    links: list[int] | None = wire("links", Nullable(ListOf(ROBOT_ID)), "with [communication]: the robots it was "
                                   "linked with at the step before its checkpoint", default=None, omit_none=True)
    link_counts: list[int] | None = wire("link_counts", Nullable(LINK_COUNTS), "with [communication]: its edges "
                                         "added and removed before it", default=None, omit_none=True)


@message("restart")
class Restart(Message):
    """One failure of a supervised process and what the launcher did about it (metrics.json's `restarts`)."""

    process: ProcessId = wire("process", Process(), "the process that failed")
    pid: int = wire("pid", COUNT, "its process id")
    new_pid: int | None = wire("new_pid", Nullable(COUNT), "its successor's (null: it was not restarted)")
    cause: str = wire("cause", Str(), '"killed by signal 9", "exited with 1", "hung"')
    at_step: int = wire("at_step", STEP, "how far it (a robot: its last checkpoint) or the swarm had got")
    detected_after_s: float = wire("detected_after_s", Float(), "from the failure to its detection [s]")
    resumed_after_s: float | None = wire("resumed_after_s", Nullable(Float()),
                                         "from the detection to the process working again [s] (null: not yet)")

    def as_record(self) -> dict:
        """As metrics.json and the journal hold it (the process by its name)."""
        return {**{f.name: getattr(self, f.name) for f in self.spec.fields}, "process": str(self.process)}


@message("progress")
class TeamProgress(Message):
    """The step the team has reached (the launcher, every supervision tick): a robot out of the team keeps pace."""

    step: int = wire("k", Int(lo=-1), "the slowest robot in the team's newest sample (-1 before the first)")


@message("asker")
class Asker(Message):
    """Who asks the launcher where to resume: its host name, process id and the address it reaches the router
    from (named when that host cannot be reached any more)."""

    host: str = wire("host", Str(), "its host name")
    pid: int = wire("pid", COUNT, "its process id")
    address: str = wire("addr", Str(), "the address it reaches the router from", default="")


@message("partition")
class Partition(Message):
    """The robots the topology manager cannot hear (their liveliness tokens gone while the run goes on)."""

    unheard: list[int] = wire("unheard", ListOf(ROBOT_ID), "the robots, sorted")


@message("observed")
class GraphObserved(Message):
    """[communication]: the graph of a record step as the robots' samples give it (swarm.graph_watch), published by
    the topology manager for observers (`swarm topology watch`)."""

    step: int = wire("k", STEP, "the record step")
    t: float = wire("time", Float(), "its time [s]")
    edges: list = wire("e", ListOf(PAIR), "[[i, j], ...]: robot ids, in scenario order")
    lambda2: float | None = wire("l2", Nullable(Float()), "the Laplacian's lambda2 (0: split; null: too large)")
    parts: list = wire("parts", ListOf(ListOf(ROBOT_ID)), "the connected components, robot ids; one: connected")


@message("dropped")
class Dropped(Message):
    """What a process that sends no report of its own (reference, topology manager, viewer) counted and dropped:
    malformed or foreign messages and replies, told to the launcher once its run is over."""

    process: ProcessId = wire("p", Process(), "the process")
    count: int = wire("n", COUNT, "messages and replies dropped")


JOURNAL_CHUNK_BYTES = 1 << 20  # a journal query's reply: at most this much of the file


@message("journal")
class JournalChunk(Message):
    """Bytes of the run folder's journal, for a standby's mirror (`swarm standby`): a record as the launcher appends
    it (live), or a stretch of the file a standby asked for (`journal/bytes?from=OFFSET`). `leader` names the
    launcher's incarnation: a standby that sees another starts its mirror again from that one's file."""

    offset: int = wire("o", COUNT, "where `data` starts in the journal file [bytes]")
    data: bytes = wire("b", Bytes(JOURNAL_CHUNK_BYTES), "the file's bytes from there")
    size: int = wire("n", COUNT, "the file's size when this was sent [bytes]")
    leader: str = wire("l", Str(max_len=64), "the launcher incarnation whose journal it is")
