"""A foreign process on a run's router: it puts malformed versions of every message on every key the run
subscribes to, asks malformed queries, and answers every query of the run with malformed replies, from before
the run starts until it is killed. What a run must shrug off (count, drop, go on), whoever else shares its router.

    python tests/foreign.py ENDPOINT NAMESPACE ROBOT_ID [ROBOT_ID ...]

`malformed(cls)` also gives the test of the declarations (tests/test_wire.py) its variants.
"""

from __future__ import annotations

import sys
import threading

import msgpack

from swarm.planner import Epoch
from swarm.wire import messages as msg
from swarm.wire import outages
from swarm.wire.identity import REFERENCE, ProcessId
from swarm.wire.report import Report
from swarm.wire.spec import REQUIRED

# one valid message of each declared type: what the malformed variants are made from
EXAMPLES = [
    msg.RobotState(3, 17, [0.1, 0.2, 0.3, 0.4], [1.0, 2.0, 0.5], 0.25, [1.5, 2.5]),
    msg.ReferenceBatch(5, [[0.0, 1.0, 0.1]], [[1.0, 0.1]], [0.3]),
    msg.Sample(2, 40, [1.0, 2.0, 0.1], [0.5, 0.05], [0.1] * 7, 1, False, True),
    Report(robot_id=1, steps=10, first_step=0, incarnation=0, late_steps=2, age_bin_s=0.01, age_hist=[3, 4],
               dropped=5, pulls=1, peak_rss_mb=50.5, wall_seconds=1.25, pid=1234, received={"2": [[0, 9]]}, held=0,
               safety={"min_distance": 0.5, "min_step": 3, "min_with": 2, "acting": 1, "infeasible": 0, "misses": 0,
                       "stale": 0, "max_age_steps": 1, "dropped": 0}),
    msg.TopologyPlan(4, [Epoch(0, 100, ((2, 1.0),), True, (0.5, -1.0), (1, 2))]),
    msg.GraphEpochs([msg.GraphEpoch(0, 100, "ring", [[1, 2, 1.0]], [1, 2])]),
    msg.TopologySet(graph="ring"),
    msg.TopologyEvent(50, "live", [[1, 2, 1.0]]),
    msg.SetAck("ring", 40, 0.4),
    msg.MemberAck(3, "lost", 40, [[2, 4, 1.0]]),
    msg.PlannerState(300, [[100, "live", [[1, 2, 1.0]]]], [[120, 3, "lost", "chain"]]),
    msg.MembershipChange(40, 3, "lost", [[2, 4, 1.0]]),
    msg.MembershipRequest(drop=3),
    msg.RobotEvent(2, 30, "pose stale"),
    msg.Resume(True, 2, 80, [1.0] * 10, 95, msg.PlannerState(300, [], [])),
    msg.Restart(ProcessId.robot(3), 100, 200, "killed by signal 9", 55, 0.3, None),
    msg.TeamProgress(-1),
    msg.Asker("hostA", 999, "10.0.0.1"),
    msg.Partition([2, 4]),
    msg.GraphObserved(40, 0.8, [[1, 2], [2, 3]], 0.5, [[1, 2, 3]]),
    msg.Dropped(REFERENCE, 3),
    msg.JournalChunk(120, b"\x01\x02abc", 125, "a1b2c3"),
    outages.RouterMove(ProcessId.robot(2), "tcp/a:1", "tcp/b:2", 1000.5, 0.75),
    outages.Hold(REFERENCE, 10.0, 12.5, 40, 0),
]
EXAMPLE = {type(m): m for m in EXAMPLES}


def malformed(cls) -> list[tuple[bytes, str]]:
    """Malformed versions of a valid message of `cls`, each with what its refusal must name: the frame broken,
    then each field in turn missing (if required) or replaced by each value its type refuses."""
    base = msgpack.unpackb(EXAMPLE[cls].encode())
    out = [(b"\xc1", "not msgpack"), (msgpack.packb([1]), "expected a map"),
           (msgpack.packb({**base, "v": 2}), "schema version 2"),
           (msgpack.packb({**base, "t": "nope"}), "message type 'nope'")]
    for f in cls.spec.fields:
        if f.default is REQUIRED:
            out.append((msgpack.packb({k: v for k, v in base.items() if k != f.key}), f"missing {f.key!r}"))
        for bad in f.type.invalid():
            out.append((msgpack.packb({**base, f.key: bad}, use_bin_type=True), f.key))
    return out


def payloads(*classes) -> list[bytes]:
    return [p for cls in classes for p, _ in malformed(cls)]


def _puts(root: str, ids: list[int]) -> list[tuple[str, list[bytes]]]:
    """Every key the run's processes subscribe to, with the malformed versions of what it carries."""
    per_robot = [(f"{root}/robot/{i}/{kind}", payloads(cls)) for i in ids for kind, cls in
                 (("state", msg.RobotState), ("sample", msg.Sample), ("report", Report),
                  ("event", msg.RobotEvent))]
    return per_robot + [
        (f"{root}/reference/state", payloads(msg.ReferenceBatch)),
        (f"{root}/topology/event", payloads(msg.TopologyEvent)),
        (f"{root}/topology/membership", payloads(msg.MembershipChange)),
        (f"{root}/topology/partition", payloads(msg.Partition)),
        (f"{root}/topology/observed", payloads(msg.GraphObserved)),
        (f"{root}/topology/state", payloads(msg.PlannerState)),
        (f"{root}/supervisor/progress", payloads(msg.TeamProgress)),
        (f"{root}/supervisor/event", payloads(msg.Restart)),
        (f"{root}/moved/robot-{ids[0]}", payloads(outages.RouterMove, outages.Hold)),
        (f"{root}/dropped/reference", payloads(msg.Dropped)),
    ]


def _replies_for(key: str) -> list[bytes]:
    """Malformed replies of the kind the run expects on `key`."""
    parts = key.split("/")[2:]
    kinds = {"plan": msg.TopologyPlan, "graph": msg.GraphEpochs, "set": msg.SetAck, "membership": msg.MemberAck,
             "resume": msg.Resume, "state": msg.RobotState, "heard": msg.RobotState, "sample": msg.Sample,
             "report": Report}
    if parts[:1] == ["scenario"]:
        return [b"\xff\xfe", b"not = [toml", b'name = "nothing"\n']
    cls = next((kinds[p] for p in reversed(parts) if p in kinds), None)
    if parts[:1] == ["reference"]:
        cls = msg.ReferenceBatch
    return payloads(cls)[:40] if cls is not None else [b"\xc1"]


def main(endpoint: str, ns: str, ids: list[int]) -> None:
    from swarm.wire.transport import open_client

    root = f"swarm/{ns}"

    def answer(query) -> None:
        key = str(query.key_expr)
        with query:
            for payload in _replies_for(key):
                query.reply(key, payload)
            query.reply_err(b"\xc1\xff")  # an error reply that is no service's refusal

    with open_client(endpoint) as session:
        _queryable = session.declare_queryable(f"{root}/**", answer)
        puts = _puts(root, ids)
        asks = [(f"{root}/topology/set", payloads(msg.TopologySet)[:5]),
                (f"{root}/topology/membership", payloads(msg.MembershipRequest)[:5]),
                (f"{root}/supervisor/resume/robot/{ids[0]}", payloads(msg.Asker)[:5])]
        stop = threading.Event()
        first = True
        while not stop.is_set():
            for key, variants in puts:
                for payload in variants:
                    session.put(key, payload)
            for key, variants in asks:
                for payload in variants:
                    session.get(key, lambda reply: None, payload=payload, timeout=0.5)
            if first:
                print("foreign: ready", file=sys.stderr, flush=True)
                first = False
            stop.wait(0.3)  # a round of malformed messages every 0.3 s until it is killed


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], [int(a) for a in sys.argv[3:]])
