"""The wire's declarations (swarm.wire.spec): the bytes every message had before them, a refusal naming the field
for every malformed variant of every message, docs/protocol.md made from them, and a query's replies sorted the
way every process sorts them (agents.runtime.receipt). No network."""

import math

import msgpack
import pytest
from foreign import EXAMPLE, malformed

from agents.runtime.errors import NoAnswer, Refused
from agents.runtime.receipt import Drops, Replies, decoded
from swarm.planner import Epoch
from swarm.wire import messages as msg
from swarm.wire import outages, protocol_doc, report
from swarm.wire.identity import REFERENCE, ProcessId
from swarm.wire.report import Report
from swarm.wire.spec import MessageError, all_messages

GOLDEN = {  # the encoders' bytes before the declarations (commit aa275fb), for the same values
    "state": (
        "88a17601a174a57374617465a2696403a16b11a17894cb3fb999999999999acb3fc999999999999acb3fd33333333333"
        "33cb3fd999999999999aa17093cb3ff0000000000000cb4000000000000000cb3fe0000000000000a17acb3fd0000000"
        "000000a17292cb3ff8000000000000cb4004000000000000"
    ),
    "ref": (
        "86a17601a174a3726566a16b05a1719293cb0000000000000000cb3ff0000000000000cb3fb999999999999a93cb3fb9"
        "99999999999acb3ff199999999999acb3fc999999999999aa1759292cb3ff0000000000000cb3fb999999999999a92cb"
        "3ff0000000000000cb3fc999999999999aa17a92cb3fd3333333333333cb3fd999999999999a"
    ),
    "sample": (
        "8aa17601a174a673616d706c65a2696402a16b28a17093cb3ff0000000000000cb4000000000000000cb3fb999999999"
        "999aa17592cb3fe0000000000000cb3fa999999999999aa17397cb3fb999999999999acb3fb999999999999acb3fb999"
        "999999999acb3fb999999999999acb3fb999999999999acb3fb999999999999acb3fb999999999999aa16e01a161c2a1"
        "66c3"
    ),
    "sample_defaults": (
        "8aa17601a174a673616d706c65a2696402a16b28a17093cb3ff0000000000000cb4000000000000000cb3fb999999999"
        "999aa17592cb3fe0000000000000cb3fa999999999999aa17397cb3fb999999999999acb3fb999999999999acb3fb999"
        "999999999acb3fb999999999999acb3fb999999999999acb3fb999999999999acb3fb999999999999aa16e00a161c3a1"
        "66c2"
    ),
    "report": (
        "de0014a17601a174a67265706f7274a8726f626f745f696401a573746570730aaa66697273745f7374657000ab696e63"
        "61726e6174696f6e00aa6c6174655f737465707302a96167655f62696e5f73cb3f847ae147ae147ba86167655f686973"
        "74920304a764726f7070656405a570756c6c7301ab7065616b5f7273735f6d62cb4049400000000000ac77616c6c5f73"
        "65636f6e6473cb3ff4000000000000a3706964cd04d2a8726563656976656481a13291920009a468656c6400a5706c61"
        "6e74a373696dab7374616c655f737465707300a772656a6f696e7391920305a673616665747989ac6d696e5f64697374"
        "616e6365cb3fe0000000000000a86d696e5f7374657003a86d696e5f7769746802a6616374696e6701aa696e66656173"
        "69626c6500a66d697373657300a57374616c6500ad6d61785f6167655f737465707301a764726f7070656400"
    ),
    "plan": (
        "84a17601a174a4706c616ea2696404a665706f63687392960064929202cb3ff00000000000009203cb3fe00000000000"
        "00c392cb3fe0000000000000cbbff0000000000000c09664ccc890c292cb0000000000000000cb000000000000000092"
        "0102"
    ),
    "graph": (
        "83a17601a174a56772617068a665706f63687391950064a472696e6792930102cb3ff0000000000000930201cb3ff000"
        "0000000000920102"
    ),
    "set_graph": "83a17601a174a3736574a56772617068a472696e67",
    "set_edges": "83a17601a174a3736574a5656467657392920102930203cb3fe0000000000000",
    "event": "85a17601a174a56576656e74a466726f6d32a56772617068a46c697665a5656467657391930102cb3ff0000000000000",
    "ack_set": (
        "85a17601a174a361636ba56772617068a472696e67a966726f6d5f7374657028a966726f6d5f74696d65cb3fd9999999"
        "99999a"
    ),
    "ack_member": (
        "86a17601a174a361636ba5726f626f7403a66368616e6765a46c6f7374a966726f6d5f7374657028ab65646765735f61"
        "6464656491930204cb3ff0000000000000"
    ),
    "planner": (
        "85a17601a174a7706c616e6e6572ac6973737565645f756e74696ccd012ca96f7665727269646573919364a46c697665"
        "91930102cb3ff0000000000000a76368616e67657391947803a46c6f7374a5636861696e"
    ),
    "resume_fresh": (
        "89a17601a174a6726573756d65a773746172746564c2a16e00a16b00a173c0a5737761726d00a7706c616e6e6572c0a6"
        "616273656e74c2"
    ),
    "resume": (
        "89a17601a174a6726573756d65a773746172746564c3a16e02a16b50a1739acb3ff0000000000000cb40000000000000"
        "00cb4008000000000000cb4010000000000000cb4014000000000000cb4018000000000000cb401c000000000000cb40"
        "20000000000000cb4022000000000000cb4024000000000000a5737761726d5fa7706c616e6e657283ac697373756564"
        "5f756e74696ccd012ca96f766572726964657390a76368616e67657390a6616273656e74c2"
    ),
    "restart": (
        "89a17601a174a772657374617274a770726f63657373a7726f626f742033a370696464a76e65775f706964ccc8a56361"
        "757365b26b696c6c6564206279207369676e616c2039a761745f7374657037b064657465637465645f61667465725f73"
        "cb3fd3333333333333af726573756d65645f61667465725f73c0"
    ),
    "member": (
        "86a17601a174a66d656d626572a16b28a2696403a66368616e6765a46c6f7374ab65646765735f616464656491930204"
        "cb3ff0000000000000"
    ),
    "member_req": "86a17601a174a76d656d6265723fa464726f7003a46a6f696ec0a466726f6dc0a6726570616972a5636861696e",
    "member_join": "86a17601a174a76d656d6265723fa464726f70c0a46a6f696e05a466726f6d0aa6726570616972a46e6f6e65",
    "robot_event": "85a17601a174ab726f626f745f6576656e74a2696402a16b1ea474657874aa706f7365207374616c65",
    "progress": "83a17601a174a870726f6772657373a16bff",
    "asker": "85a17601a174a561736b6572a4686f7374a5686f737441a3706964cd03e7a461646472a831302e302e302e31",
    "partition": "83a17601a174a9706172746974696f6ea7756e6865617264920204",
    "observed": ("87a17601a174a86f62736572766564a16b28a474696d65cb3fe999999999999aa16592920102920203a26c32cb3fe000"
                 "0000000000a570617274739193010203"),  # new with [communication]'s watch
    "journal": "86a17601a174a76a6f75726e616ca16f78a162c4050102616263a16e7da16ca6613162326333",  # new with the standby (no encoder before it)
    "router_move": (
        "87a17601a174ab726f757465725f6d6f7665a170a7726f626f742032a466726f6da77463702f613a31a2746fa7746370"
        "2f623a32a26174cb408f440000000000a461776179cb3fe8000000000000"
    ),
    "hold": (
        "87a17601a174a4686f6c64a170a97265666572656e6365a466726f6dcb4024000000000000a2746fcb40290000000000"
        "00a16b28a16e00"
    ),
}

E1 = Epoch(0, 100, ((2, 1.0), (3, 0.5)), True, (0.5, -1.0), None)
E2 = Epoch(100, 200, (), False, (0.0, 0.0), (1, 2))
SAFETY = {"min_distance": 0.5, "min_step": 3, "min_with": 2, "acting": 1, "infeasible": 0, "misses": 0, "stale": 0,
          "max_age_steps": 1, "dropped": 0}
PLANNER = msg.PlannerState(300, [[100, "live", [[1, 2, 1.0]]]], [[120, 3, "lost", "chain"]])

# the same values as GOLDEN's, given to the declarations
MESSAGES = {
    "state": msg.RobotState(3, 17, [0.1, 0.2, 0.3, 0.4], [1.0, 2.0, 0.5], 0.25, [1.5, 2.5]),
    "ref": msg.ReferenceBatch(5, [[0.0, 1.0, 0.1], [0.1, 1.1, 0.2]], [[1.0, 0.1], [1.0, 0.2]], [0.3, 0.4]),
    "sample": msg.Sample(2, 40, [1.0, 2.0, 0.1], [0.5, 0.05], [0.1] * 7, 1, False, True),
    "sample_defaults": msg.Sample(2, 40, [1.0, 2.0, 0.1], [0.5, 0.05], [0.1] * 7),
    "report": Report(robot_id=1, steps=10, first_step=0, incarnation=0, late_steps=2, age_bin_s=0.01,
                         age_hist=[3, 4], dropped=5, pulls=1, peak_rss_mb=50.5, wall_seconds=1.25, pid=1234,
                         received={"2": [[0, 9]]}, held=0, plant="sim", stale_steps=0, rejoins=[[3, 5]],
                         safety=SAFETY),
    "plan": msg.TopologyPlan(4, [E1, E2]),
    "graph": msg.GraphEpochs([msg.GraphEpoch(0, 100, "ring", [[1, 2, 1.0], [2, 1, 1.0]], [1, 2])]),
    "set_graph": msg.TopologySet(graph="ring"),
    "set_edges": msg.TopologySet(edges=[[1, 2], [2, 3, 0.5]]),
    "event": msg.TopologyEvent(50, "live", [[1, 2, 1.0]]),
    "ack_set": msg.SetAck("ring", 40, 0.4),
    "ack_member": msg.MemberAck(3, "lost", 40, [[2, 4, 1.0]]),
    "planner": PLANNER,
    "resume_fresh": msg.Resume(started=False),
    "resume": msg.Resume(True, 2, 80, [float(x) for x in range(1, 11)], 95, msg.PlannerState(300, [], [])),
    "restart": msg.Restart(ProcessId.robot(3), 100, 200, "killed by signal 9", 55, 0.3, None),
    "member": msg.MembershipChange(40, 3, "lost", [[2, 4, 1.0]]),
    "member_req": msg.MembershipRequest(drop=3),
    "member_join": msg.MembershipRequest(join=5, from_step=10, repair="none"),
    "robot_event": msg.RobotEvent(2, 30, "pose stale"),
    "progress": msg.TeamProgress(-1),
    "asker": msg.Asker("hostA", 999, "10.0.0.1"),
    "partition": msg.Partition([2, 4]),
    "observed": msg.GraphObserved(40, 0.8, [[1, 2], [2, 3]], 0.5, [[1, 2, 3]]),
    "journal": msg.JournalChunk(120, b"\x01\x02abc", 125, "a1b2c3"),
    "router_move": outages.RouterMove(ProcessId.robot(2), "tcp/a:1", "tcp/b:2", 1000.5, 0.75),
    "hold": outages.Hold(REFERENCE, 10.0, 12.5, 40, 0),
}


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_every_message_keeps_its_bytes_and_reads_back(name):
    """The declarations changed how messages are made, not a byte of what goes on the wire: a process of an older
    commit and one of this talk to each other."""
    m = MESSAGES[name]
    assert m.encode().hex() == GOLDEN[name]
    assert type(m).decode(bytes.fromhex(GOLDEN[name])) == m


def test_the_hot_path_packs_without_the_dataclass():
    m = MESSAGES["state"]
    assert msg.RobotState.pack(*(getattr(m, f.name) for f in m.spec.fields)) == m.encode()
    assert msg.Sample.pack(2, 40, [1.0, 2.0, 0.1], [0.5, 0.05], [0.1] * 7, 0, True, False).hex() == \
        GOLDEN["sample_defaults"]


DECLARED = [cls for module in (msg, report, outages) for cls in all_messages(module)]


def test_every_declared_message_has_a_golden_value():
    assert {type(m) for m in MESSAGES.values()} == set(DECLARED) - {msg.Dropped}
    assert set(EXAMPLE) == set(DECLARED)  # and every one has malformed variants (tests/foreign.py)


@pytest.mark.parametrize("cls", DECLARED, ids=lambda c: c.TAG + ":" + c.__name__)
def test_every_malformed_variant_is_refused_naming_the_field(cls):
    """What a foreign or broken process could put on a key (tests/foreign.py puts these on a run's): refused with
    MessageError (never another exception), naming the field, so that the receiver counts it and goes on."""
    assert type(EXAMPLE[cls].decode(EXAMPLE[cls].encode())) is cls
    variants = malformed(cls)
    assert len(variants) > 4 + len(cls.spec.fields)
    for payload, names in variants:
        with pytest.raises(MessageError) as exc:
            cls.decode(payload)
        assert names in str(exc.value), (payload, str(exc.value))
        assert "\n" not in str(exc.value) and len(str(exc.value)) < 300


def test_cross_field_rules_and_ranges():
    with pytest.raises(MessageError, match="set: give exactly one of 'graph'"):
        msg.TopologySet.decode(msgpack.packb({"v": 1, "t": "set"}))
    with pytest.raises(MessageError, match="member\\?: give exactly one of drop"):
        msg.MembershipRequest.decode(msg.MembershipRequest(drop=3, join=4).encode())
    with pytest.raises(MessageError, match="process: expected a process name"):
        msg.Restart.decode(msgpack.packb({**msgpack.unpackb(MESSAGES["restart"].encode()), "process": "robot x"}))
    assert msg.Restart.decode(MESSAGES["restart"].encode()).process == ProcessId.robot(3)
    with pytest.raises(MessageError, match=r"epochs\[0\]\[2\]\[0\]\[1\]: expected a finite float, got nan"):
        msg.TopologyPlan.decode(msg.TopologyPlan(4, [Epoch(0, 1, ((2, math.nan),))]).encode())


def test_protocol_doc_is_made_from_the_declarations():
    """docs/protocol.md's table of messages is the declarations' (`python -m swarm.wire.protocol_doc` remakes it)."""
    text = protocol_doc.DOC.read_text(encoding="utf-8")
    assert protocol_doc.rewritten(text) == text, "run: python -m swarm.wire.protocol_doc"
    for cls in DECLARED:
        assert f"### `{cls.TAG}`: {cls.__name__}" in text


# ---- a query's replies ---------------------------------------------------------------------------------------------


def test_decoded_counts_what_it_drops():
    drops = Drops()
    assert decoded(msg.TeamProgress.decode, b"junk", drops) is None
    assert decoded(msg.TeamProgress.decode, msg.TeamProgress(4).encode(), drops) == msg.TeamProgress(4)
    assert drops.count == 1


def test_replies_take_the_first_valid_one_and_count_the_rest():
    drops = Drops()
    got = Replies(msg.TopologyPlan.decode, drops=drops, accept=lambda p: p.robot_id == 4, refuses=True)
    assert got.ok(b"\xc1") is None  # garbage
    assert got.ok(msg.TopologyPlan(5, [E1]).encode()) is None  # another robot's plan
    got.err("a foreign process's error".encode())  # an error reply before the valid one: not the outcome
    assert got.ok(msg.TopologyPlan(4, [E1]).encode()) == msg.TopologyPlan(4, [E1])
    assert got.ok(msg.TopologyPlan(4, [E2]).encode()) is None  # what comes after is not read
    assert got.outcome() == msg.TopologyPlan(4, [E1]) and drops.count == 2


def test_a_refusal_is_the_outcome_only_without_a_valid_reply():
    got = Replies(msg.MemberAck.decode, drops=Drops(), refuses=True)
    got.err(b"\xff\xfe not text")  # not a line of text: dropped, not a refusal
    got.err(b"robot 9 is not a robot of the run")
    with pytest.raises(Refused, match="robot 9 is not a robot of the run"):
        got.outcome()
    # a service that never refuses: its error replies are foreign, counted
    drops = Drops()
    quiet = Replies(msg.TeamProgress.decode, drops=drops)
    quiet.err(b"no")
    quiet.ok(b"junk")
    with pytest.raises(NoAnswer) as exc:
        quiet.outcome()
    assert exc.value.dropped == 2 and drops.count == 2 and "not msgpack" in exc.value.note()


def test_zenohs_own_timeout_reply_is_no_answer_not_a_refusal():
    """A queryable whose process was cut off from the router lives on there until its lease runs out, and zenoh
    answers the query with an error reply "Timeout": not the service's refusal (a robot took it for the topology
    manager refusing its plan and ended), but no answer, to be asked again."""
    drops = Drops()
    got = Replies(msg.TopologyPlan.decode, drops=drops, refuses=True)
    got.err(b"Timeout")
    with pytest.raises(NoAnswer):
        got.outcome()
    assert drops.count == 0
