"""The wire protocol and the topology plan, without processes."""

import msgpack
import pytest

from swarm import messages as msg
from swarm.keys import Keys, check_namespace, robot_id_of
from swarm.planner import TopologyPlanner
from swarm.scenario import ScenarioError, load_scenario


def test_state_round_trip_and_rejections():
    payload = msg.encode_state(3, 17, [0.1, 0.2, 0.3, 0.4], [1.0, 2.0, 3.0])
    m = msg.decode_state(payload)
    assert (m.robot_id, m.step, m.exchanged, m.pose) == (3, 17, [0.1, 0.2, 0.3, 0.4], [1.0, 2.0, 3.0])
    bad = [
        (b"\xc1", "not msgpack"),
        (msgpack.packb([1, 2]), "expected a map"),
        (msgpack.packb({"v": 2, "t": "state"}), "schema version 2"),
        (msgpack.packb({"v": 1, "t": "ref"}), "message type 'ref', expected 'state'"),
        (msgpack.packb({"v": 1, "t": "state", "id": 3, "k": -1, "x": [0.0] * 4, "p": [0.0] * 3}), "k: expected a step"),
        (msgpack.packb({"v": 1, "t": "state", "id": 3, "k": 1, "x": [0.0] * 3, "p": [0.0] * 3}), "x: expected 4"),
        (msgpack.packb({"v": 1, "t": "state", "id": 3, "k": 1, "x": [0.0, 0.0, float("nan"), 0.0], "p": [0.0] * 3}),
         "x: expected finite floats"),
        (msgpack.packb({"v": 1, "t": "state", "id": "3", "k": 1, "x": [0.0] * 4, "p": [0.0] * 3}), "id: expected an integer"),
    ]
    for payload, why in bad:
        with pytest.raises(msg.MessageError, match=why):
            msg.decode_state(payload)


def test_reference_batches_and_plans_round_trip():
    batch = msg.decode_reference(msg.encode_reference(10, [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]],
                                                      [[6.0, 0.5], [6.0, 0.5]], [12.0, 12.5]))
    assert [(r.step, r.q0, r.z20) for r in batch] == [(10, [1.0, 2.0, 3.0], 12.0), (11, [4.0, 5.0, 6.0], 12.5)]
    epochs = [msg.Epoch(0, 500, ((2, 2.0),)), msg.Epoch(500, 1000, ((3, 2.0), (5, 1.5)))]
    assert msg.decode_plan(msg.encode_plan(4, epochs)) == (4, epochs)


def test_keys():
    k = Keys("run-1")
    assert k.robot_state(7) == "swarm/run-1/robot/7/state"
    assert robot_id_of(k.robot_sample(12)) == 12 and robot_id_of(k.reference_state) is None
    with pytest.raises(ValueError, match="--namespace: 'a/b' is not valid"):
        check_namespace("a/b")


def test_plan_follows_the_schedule_and_merges_equal_epochs():
    p = TopologyPlanner(load_scenario("paper-switching"), horizon_steps=1200)
    assert p.plan(1, 0) == [msg.Epoch(0, 500, ((2, 2.0),)), msg.Epoch(500, 1000, ((3, 2.0),)),
                            msg.Epoch(1000, 1200, ((2, 2.0),))]
    # robot 2 has neighbours 1, 3 in Fig. 2 and 4, 5 in Fig. 7 (file order)
    assert p.plan(2, 400)[:2] == [msg.Epoch(400, 500, ((1, 2.0), (3, 2.0))), msg.Epoch(500, 1000, ((4, 2.0), (5, 2.0)))]
    fixed = TopologyPlanner(load_scenario("paper-fixed"), horizon_steps=1000)
    assert fixed.plan(3, 0) == [msg.Epoch(0, 1000, ((2, 2.0), (4, 2.0)))]


def test_live_change_starts_after_what_was_handed_out():
    p = TopologyPlanner(load_scenario("paper-fixed"), horizon_steps=1000)
    p.plan(1, 0)
    p.plan(2, 300)  # handed out up to step 1300
    start, name = p.set_live(edges=[[1, 3], [3, 5], [5, 2], [2, 4]])
    assert (start, name) == (1300, "live-1")
    assert p.plan(1, 1000) == [msg.Epoch(1000, 1300, ((2, 2.0),)), msg.Epoch(1300, 2000, ((3, 2.0),))]
    with pytest.raises(ScenarioError, match=r"graph 'live-2' is disconnected \(2 components\): robots 1, 2 are cut off"):
        p.set_live(edges=[[1, 2], [3, 4], [4, 5]])
    with pytest.raises(ScenarioError, match=r"graph: 'fig9' is not defined \(defined: fig2, live-1\)"):
        p.set_live(graph="fig9")
    with pytest.raises(ScenarioError, match=r"edge \[1, 9\] names robot 9"):
        p.set_live(edges=[[1, 9]])


class _Sample:
    def __init__(self, payload: bytes):
        self.payload = type("P", (), {"to_bytes": lambda _self: payload})()


def test_collector_names_what_is_missing_and_drops_garbage():
    from agents.launcher import Collected

    scn = load_scenario("paper-fixed").with_duration(0.03)  # record steps 0, 10, 20, 30
    c = Collected(scn)
    for rid in scn.robot_ids:
        for k in (0, 10, 20, 30):
            if not (rid == 4 and k in (10, 30)):
                c.on_sample(_Sample(msg.encode_sample(rid, k, [1.0, 2.0, 0.5], [6.0, 0.5])))
    c.on_sample(_Sample(b"garbage"))
    c.on_sample(_Sample(msg.encode_sample(99, 0, [0.0] * 3, [0.0] * 2)))  # not a robot of the scenario
    c.on_sample(_Sample(msg.encode_sample(1, 5, [0.0] * 3, [0.0] * 2)))  # not a record step
    assert not c.complete()
    assert c.missing_summary() == "robot 4 (steps 10, 30)"
    assert c.dropped == 3
