"""The wire protocol: versioned msgpack maps, built and checked here and nowhere else (no pickle).

Every message is a map with "v" (schema version) and "t" (type). A payload that does not decode, has another
version or type, or has a field of the wrong shape raises MessageError; receivers count it and drop it.
"""

from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, field

import msgpack

from swarm.law import N_STATE
from swarm.planner import Epoch

VERSION = 1


class MessageError(ValueError):
    """A payload that is not a valid swarm message of the expected type."""


def _pack(obj: dict) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def _unpack(payload: bytes, kind: str) -> dict:
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several types for garbage
        raise MessageError(f"not msgpack: {type(exc).__name__}") from None
    if not isinstance(obj, dict):
        raise MessageError(f"expected a map, got {type(obj).__name__}")
    if obj.get("v") != VERSION:
        raise MessageError(f"schema version {obj.get('v')!r}, expected {VERSION}")
    if obj.get("t") != kind:
        raise MessageError(f"message type {obj.get('t')!r}, expected {kind!r}")
    return obj


def _int(obj: dict, key: str) -> int:
    v = obj.get(key)
    if not isinstance(v, int) or isinstance(v, bool):
        raise MessageError(f"{key}: expected an integer, got {v!r}")
    return v


def _float(obj: dict, key: str) -> float:
    v = obj.get(key)
    if not isinstance(v, float) or not math.isfinite(v):
        raise MessageError(f"{key}: expected a finite float, got {v!r}")
    return v


def _floats(obj: dict, key: str, n: int) -> list[float]:
    v = obj.get(key)
    if not isinstance(v, list) or len(v) != n:
        raise MessageError(f"{key}: expected {n} numbers, got {v!r}")
    for x in v:
        if not isinstance(x, float) or not math.isfinite(x):
            raise MessageError(f"{key}: expected finite floats, got {v!r}")
    return v


# ---- per step -------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RobotState:
    """Robot `robot_id` at step `step`: what a neighbour needs (zeta1, zhat1, zhat2, and uhat1 of the step before,
    in swarm.law's N_EXCHANGED order), the pose (x [m], y [m], theta [rad]) for observers, zhat3 and its sliding
    gains (rho1, rho2), so that the message holds the robot's complete state (a restarted robot can take it back
    from a neighbour)."""

    robot_id: int
    step: int
    exchanged: list[float]
    pose: list[float]
    zhat3: float
    rho: list[float]

    def full_state(self) -> list[float]:
        """The state in swarm.law's row order: the exchanged rows, zhat3, x, y, theta, rho1, rho2."""
        return [*self.exchanged, self.zhat3, *self.pose, *self.rho]


def encode_state(robot_id: int, step: int, exchanged, pose, zhat3: float, rho) -> bytes:
    return _pack({"v": VERSION, "t": "state", "id": robot_id, "k": step, "x": list(exchanged), "p": list(pose),
                  "z": float(zhat3), "r": list(rho)})


def decode_state(payload: bytes) -> RobotState:
    o = _unpack(payload, "state")
    step = _int(o, "k")
    if step < 0:
        raise MessageError(f"k: expected a step >= 0, got {step}")
    return RobotState(_int(o, "id"), step, _floats(o, "x", 4), _floats(o, "p", 3), _float(o, "z"),
                      _floats(o, "r", 2))


@dataclass(frozen=True, slots=True)
class ReferenceState:
    """System 0 at step `step`: q0 = (x0, y0, theta0), (v0, omega0), and z20 of eq. (8) for the scenario's k3
    (computed once by the reference process with the simulator's own function)."""

    step: int
    q0: list[float]
    u0: list[float]
    z20: float


def encode_reference(first_step: int, q0s, u0s, z20s) -> bytes:
    """Consecutive steps from `first_step` in one message (lockstep sends them in batches, realtime one)."""
    return _pack({"v": VERSION, "t": "ref", "k": first_step, "q": [list(q) for q in q0s], "u": [list(u) for u in u0s],
                  "z": [float(z) for z in z20s]})


def decode_reference(payload: bytes) -> list[ReferenceState]:
    o = _unpack(payload, "ref")
    k = _int(o, "k")
    q, u, z = o.get("q"), o.get("u"), o.get("z")
    if not (isinstance(q, list) and isinstance(u, list) and isinstance(z, list)) or not len(q) == len(u) == len(z):
        raise MessageError("q, u, z: expected lists of the same length")
    out = []
    for i in range(len(q)):
        row = {"q": q[i], "u": u[i], "z": [z[i]]}
        out.append(ReferenceState(k + i, _floats(row, "q", 3), _floats(row, "u", 2), _floats(row, "z", 1)[0]))
    return out


# ---- samples and reports --------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Sample:
    """Robot `robot_id` at a checkpoint step (every record step, and at least every CHECKPOINT_MAX_STEPS): its
    pose and command for the trajectory, and the rest of its state, so that the launcher holds a checkpoint from
    which a restarted robot resumes exactly. `incarnation` counts the robot's restarts (the launcher ignores what
    an earlier, dead incarnation still had in flight)."""

    robot_id: int
    step: int
    pose: list[float]  # x [m], y [m], theta [rad]
    command: list[float]  # v [m/s], omega [rad/s] applied over the step that starts here
    rest: list[float]  # zeta1, zhat1, zhat2, uhat1 of the step before, zhat3, rho1, rho2: swarm.law rows 0-4, 8-9
    incarnation: int = 0
    active: bool = True  # in the team at this step (else its state is frozen where it left)
    filtering: bool = False  # with [safety]: the safety filter changed the command of this step

    def full_state(self) -> list[float]:
        """The state in swarm.law's row order (rows 0-4, x, y, theta, then rho1, rho2)."""
        return [*self.rest[:5], *self.pose, *self.rest[5:]]


def encode_sample(robot_id: int, step: int, pose, command, rest, incarnation: int = 0, active: bool = True,
                  filtering: bool = False) -> bytes:
    return _pack({"v": VERSION, "t": "sample", "id": robot_id, "k": step, "p": list(pose), "u": list(command),
                  "s": list(rest), "n": incarnation, "a": bool(active), "f": bool(filtering)})


def decode_sample(payload: bytes) -> Sample:
    o = _unpack(payload, "sample")
    step, n = _int(o, "k"), _int(o, "n")
    if step < 0 or n < 0:
        raise MessageError(f"k, n: expected a step and an incarnation >= 0, got {step}, {n}")
    return Sample(_int(o, "id"), step, _floats(o, "p", 3), _floats(o, "u", 2), _floats(o, "s", 7), n,
                  bool(o.get("a", True)), bool(o.get("f", False)))


@dataclass(frozen=True)
class Report:
    """A robot's figures at the end of a run."""

    robot_id: int
    steps: int  # steps this incarnation ran
    first_step: int  # the step it started (or resumed) from
    incarnation: int  # 0 for a robot that was never restarted
    late_steps: int  # realtime: steps whose work ended after their wall-clock deadline
    age_bin_s: float  # width of the age histogram's bins
    age_hist: list[int]  # realtime: how old the neighbour data used was (simulated time), counts per bin
    dropped: int  # malformed or foreign messages counted and dropped
    pulls: int  # lockstep: neighbour messages fetched again after a miss
    peak_rss_mb: float
    wall_seconds: float
    pid: int
    received: dict  # neighbour id (str) -> [[first step, last step], ...] of the state messages heard from it
    held: int  # messages still held at the end (steps not yet consumed): a leak shows here
    plant: str = "sim"  # what it drove: its own simulated unicycle, or a ROS 2 robot (agents.robot.plant)
    stale_steps: int = 0  # ros2: steps the robot was stopped because its pose was stale
    rejoins: list = field(default_factory=list)  # realtime: [from step, to step] of each jump to the wall clock
    # with [safety]: min_distance [m] (None: nobody sensed), min_step, min_with (robot id), acting and infeasible
    # (steps), misses (robots first heard within range of a step done), stale and max_age_steps (realtime poses)
    safety: dict | None = None


def encode_report(r: Report) -> bytes:
    return _pack({"v": VERSION, "t": "report", **{k: getattr(r, k) for k in Report.__dataclass_fields__}})


def decode_report(payload: bytes) -> Report:
    o = _unpack(payload, "report")
    fields = Report.__dataclass_fields__
    missing = [k for k, f in fields.items() if k not in o and f.default is MISSING and f.default_factory is MISSING]
    if missing:
        raise MessageError(f"report: missing {missing[0]!r}")
    return Report(**{k: o[k] for k in fields if k in o})


# ---- topology ---------------------------------------------------------------------------------------------------


def encode_plan(robot_id: int, epochs: list[Epoch]) -> bytes:
    """Each epoch as [start, end, [[neighbour, b_ji]...], active, [shift x, shift y], seed ids or None]."""
    return _pack(
        {"v": VERSION, "t": "plan", "id": robot_id,
         "epochs": [[e.start, e.end, [[i, w] for i, w in e.neighbours], e.active, list(e.shift),
                     None if e.seed is None else list(e.seed)] for e in epochs]}
    )


def decode_plan(payload: bytes) -> tuple[int, list[Epoch]]:
    o = _unpack(payload, "plan")
    out = []
    raw = o.get("epochs")
    if not isinstance(raw, list):
        raise MessageError("epochs: expected a list")
    try:
        for start, end, nbrs, active, (sx, sy), seed in raw:
            out.append(Epoch(int(start), int(end), tuple((int(i), float(w)) for i, w in nbrs), bool(active),
                             (float(sx), float(sy)), None if seed is None else tuple(int(i) for i in seed)))
    except (TypeError, ValueError) as exc:
        raise MessageError(f"epochs: {exc}") from None
    return _int(o, "id"), out


def encode_graph_epochs(epochs: list[tuple[int, int, str, list, list]]) -> bytes:
    """Observers' view: [(start, end, graph name, [[i, j, b], ...], active robot ids), ...]."""
    return _pack({"v": VERSION, "t": "graph", "epochs": [list(e) for e in epochs]})


def encode_topology_set(*, graph: str | None = None, edges: list | None = None) -> bytes:
    body = {"v": VERSION, "t": "set"}
    if graph is not None:
        body["graph"] = graph
    if edges is not None:
        body["edges"] = edges
    return _pack(body)


@dataclass(frozen=True)
class TopologySet:
    """A live change asked of the topology manager: a graph of the scenario by name, or edges [[i, j(, w)], ...]."""

    graph: str | None
    edges: list | None


def decode_topology_set(payload: bytes) -> TopologySet:
    o = _unpack(payload, "set")
    if ("graph" in o) == ("edges" in o):
        raise MessageError("set: give exactly one of 'graph' (a name) or 'edges' (a list of [i, j] or [i, j, w])")
    return TopologySet(o.get("graph"), o.get("edges"))


def encode_topology_event(from_step: int, graph: str, edges: list) -> bytes:
    return _pack({"v": VERSION, "t": "event", "from": from_step, "graph": graph, "edges": edges})


@dataclass(frozen=True)
class Ack:
    """The topology manager's yes: to a live change (graph, from_step, from_time) or to a membership request
    (robot, change, from_step, edges_added); the fields that do not apply are None."""

    from_step: int
    graph: str | None = None
    from_time: float | None = None
    robot: int | None = None
    change: str | None = None
    edges_added: list | None = None


def encode_ack(**fields) -> bytes:
    return _pack({"v": VERSION, "t": "ack", **fields})


def decode_ack(payload: bytes) -> Ack:
    o = _unpack(payload, "ack")
    return Ack(_int(o, "from_step"), **{k: o.get(k) for k in ("graph", "from_time", "robot", "change", "edges_added")})


@dataclass(frozen=True)
class GraphEpoch:
    """Observers' view of the graph from `start` to `end`: its name, its edges [[i, j, b], ...], the robots active."""

    start: int
    end: int
    graph: str
    edges: list
    active: list


def decode_graph_epochs(payload: bytes) -> list[GraphEpoch]:
    o = _unpack(payload, "graph")
    epochs = o.get("epochs")
    if not isinstance(epochs, list) or not all(isinstance(e, list) and len(e) == 5 for e in epochs):
        raise MessageError("epochs: expected a list of [start, end, graph, edges, active]")
    return [GraphEpoch(int(e[0]), int(e[1]), str(e[2]), e[3], e[4]) for e in epochs]


@dataclass(frozen=True)
class TopologyEvent:
    """An accepted live change: graph `graph` with `edges` from step `from_step`."""

    from_step: int
    graph: str
    edges: list


def decode_topology_event(payload: bytes) -> TopologyEvent:
    o = _unpack(payload, "event")
    if not isinstance(o.get("from"), int) or not isinstance(o.get("graph"), str):
        raise MessageError("event: expected 'from' (a step) and 'graph' (a name)")
    return TopologyEvent(o["from"], o["graph"], o.get("edges") or [])


# ---- supervision ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Resume:
    """The launcher's answer to a process that (re)joins a run: where it stands.

    A robot of a run that has not started begins at step 0 from its initial state. Once the run is under way, a
    robot resumes from `step` with its complete `state` there (lockstep: the newest step at which every robot has
    a checkpoint, so that its neighbours still hold every message it must re-read; realtime: its own newest
    checkpoint), and re-runs the steps up to `swarm_step`, the furthest any robot had reported. The reference
    resumes publishing from `step`; the topology manager takes over `planner` (swarm.planner.TopologyPlanner.state).
    """

    started: bool
    incarnation: int = 0
    step: int = 0
    state: list[float] | None = None
    swarm_step: int = 0
    planner: dict | None = None
    absent: bool = False  # a robot out of the team for good (lost): it may join again (see the topology manager)


def encode_resume(r: Resume) -> bytes:
    return _pack({"v": VERSION, "t": "resume", "started": r.started, "n": r.incarnation, "k": r.step,
                  "s": r.state, "swarm": r.swarm_step, "planner": r.planner, "absent": r.absent})


def decode_resume(payload: bytes) -> Resume:
    o = _unpack(payload, "resume")
    state = o.get("s")
    if state is not None:
        state = _floats(o, "s", N_STATE)
    planner = o.get("planner")
    if planner is not None:
        planner = decode_planner_state(planner)
    return Resume(started=bool(o.get("started")), incarnation=_int(o, "n"), step=_int(o, "k"), state=state,
                  swarm_step=_int(o, "swarm"), planner=planner, absent=bool(o.get("absent", False)))


def encode_planner_state(state: dict) -> bytes:
    return _pack({"v": VERSION, "t": "planner", **state})


def decode_planner_state(obj) -> dict:
    """A planner state, from a payload or from the map inside a resume message."""
    o = _unpack(obj, "planner") if isinstance(obj, (bytes, bytearray)) else obj
    if not isinstance(o, dict) or not isinstance(o.get("issued_until"), int) or not isinstance(o.get("overrides"), list):
        raise MessageError("planner: expected issued_until (a step) and overrides (a list)")
    changes = o.get("changes", [])
    if not isinstance(changes, list) or not all(
            isinstance(c, list) and len(c) == 4 and isinstance(c[0], int) and isinstance(c[1], int)
            and c[2] in ("lost", "joined") and isinstance(c[3], str) for c in changes):
        raise MessageError(f"planner.changes: expected [[step, robot, lost | joined, repair]...], got {changes!r}")
    for entry in o["overrides"]:
        if not (isinstance(entry, list) and len(entry) == 3 and isinstance(entry[0], int) and isinstance(entry[1], str)
                and isinstance(entry[2], list)):
            raise MessageError(f"planner.overrides: expected [start, graph name, edges], got {entry!r}")
    return {"issued_until": o["issued_until"], "overrides": o["overrides"], "changes": changes}


@dataclass(frozen=True)
class Restart:
    """One failure of a supervised process and what the launcher did about it (metrics.json's `restarts`)."""

    process: str  # "robot 3", "reference", "topology"
    pid: int
    new_pid: int | None  # None when it was not restarted (the run ended with an error)
    cause: str  # "killed by signal 9", "exited with 1", "hung"
    at_step: int  # how far the process (a robot: its last checkpoint) or the swarm had got
    detected_after_s: float  # from the failure (the injected fault, or the first symptom) to its detection
    resumed_after_s: float | None  # from the detection to the process working again (None: not yet)


def encode_restart(r: Restart) -> bytes:
    return _pack({"v": VERSION, "t": "restart", **{k: getattr(r, k) for k in Restart.__dataclass_fields__}})


def decode_restart(payload: bytes) -> Restart:
    o = _unpack(payload, "restart")
    try:
        return Restart(**{k: o[k] for k in Restart.__dataclass_fields__})
    except KeyError as exc:
        raise MessageError(f"restart: missing {exc}") from None


@dataclass(frozen=True)
class MembershipChange:
    """A runtime change of the team, published by the topology manager: robots revise their plans from `step`,
    observers show it. `change` is "lost" or "joined"; `edges_added` the repair edges (lost, repair chain)."""

    step: int
    robot: int
    change: str
    edges_added: list


def encode_membership(m: MembershipChange) -> bytes:
    return _pack({"v": VERSION, "t": "member", "k": m.step, "id": m.robot, "change": m.change,
                  "edges_added": m.edges_added})


def decode_membership(payload: bytes) -> MembershipChange:
    o = _unpack(payload, "member")
    if o.get("change") not in ("lost", "joined") or not isinstance(o.get("edges_added"), list):
        raise MessageError("member: expected change (lost | joined) and edges_added (a list)")
    return MembershipChange(_int(o, "k"), _int(o, "id"), o["change"], o["edges_added"])


def encode_membership_request(*, drop: int | None = None, join: int | None = None, from_step: int | None = None,
                              repair: str = "chain") -> bytes:
    """To the topology manager: lose robot `drop` from `from_step` (the launcher, for a robot gone for good; None:
    the first step not yet handed out), or let robot `join` join (the robot itself, started against a running
    swarm)."""
    return _pack({"v": VERSION, "t": "member?", "drop": drop, "join": join, "from": from_step, "repair": repair})


@dataclass(frozen=True)
class MembershipRequest:
    """Lose robot `drop` from `from_step` (None: the first step not yet handed out), or let robot `join` join."""

    drop: int | None
    join: int | None
    from_step: int | None
    repair: str


def decode_membership_request(payload: bytes) -> MembershipRequest:
    o = _unpack(payload, "member?")
    if (o.get("drop") is None) == (o.get("join") is None):
        raise MessageError("member?: give exactly one of drop (a robot id) or join (a robot id)")
    for key in ("drop", "join", "from"):
        if o.get(key) is not None and (not isinstance(o[key], int) or isinstance(o[key], bool) or o[key] < 0):
            raise MessageError(f"member?.{key}: expected a non-negative integer, got {o[key]!r}")
    return MembershipRequest(o.get("drop"), o.get("join"), o.get("from"), o.get("repair") or "chain")


def encode_robot_event(robot_id: int, step: int, text: str) -> bytes:
    """A line a robot's plant reports while the run goes on (the launcher prints it, the viewer logs it)."""
    return _pack({"v": VERSION, "t": "robot_event", "id": robot_id, "k": step, "text": text})


@dataclass(frozen=True)
class RobotEvent:
    robot_id: int
    step: int
    text: str


def decode_robot_event(payload: bytes) -> RobotEvent:
    o = _unpack(payload, "robot_event")
    text = o.get("text")
    if not isinstance(text, str):
        raise MessageError(f"text: expected a string, got {text!r}")
    return RobotEvent(_int(o, "id"), _int(o, "k"), text)


def encode_progress(step: int) -> bytes:
    return _pack({"v": VERSION, "t": "progress", "k": step})


def decode_progress(payload: bytes) -> int:
    return _int(_unpack(payload, "progress"), "k")


def encode_asker(host: str, pid: int, address: str = "") -> bytes:
    """Who asks the launcher where to resume: its host name, process id and the address it reaches the router
    from (named when that host cannot be reached any more)."""
    return _pack({"v": VERSION, "t": "asker", "host": host, "pid": pid, "addr": address})


@dataclass(frozen=True)
class Asker:
    """Who asks the launcher where to resume: host, pid, and the address it reaches the router from."""

    host: str
    pid: int
    address: str


def decode_asker(payload: bytes) -> Asker:
    o = _unpack(payload, "asker")
    if not isinstance(o.get("host"), str) or not isinstance(o.get("addr", ""), str):
        raise MessageError("asker: expected host (a name) and addr (an address)")
    return Asker(o["host"], _int(o, "pid"), o.get("addr", ""))


def encode_partition(unheard: list[int]) -> bytes:
    """The robots the topology manager cannot hear (their liveliness tokens gone while the run goes on)."""
    return _pack({"v": VERSION, "t": "partition", "unheard": sorted(unheard)})


def decode_partition(payload: bytes) -> list[int]:
    o = _unpack(payload, "partition")
    ids = o.get("unheard")
    if not isinstance(ids, list) or not all(isinstance(i, int) for i in ids):
        raise MessageError("partition: expected unheard (robot ids)")
    return ids
