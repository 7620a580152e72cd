"""The wire protocol and the topology plan, without processes."""

import dataclasses

import msgpack
import numpy as np
import pytest

from agents.supervision.checkpoints import LockstepCheckpoints, RealtimeCheckpoints
from agents.supervision.faults import parse_fault
from swarm.law import THETA, UHAT1_PREV, ZETA1, ZHAT1, ZHAT2, ZHAT3, X, Y
from swarm.planner import Epoch, TopologyPlanner
from swarm.scenarios import ScenarioError, load_scenario
from swarm.wire import messages as msg
from swarm.wire.identity import REFERENCE, TOPOLOGY, VIEWER, ProcessId
from swarm.wire.keys import Keys, check_namespace, robot_id_of, step_range
from swarm.wire.report import Report


def _sample_of(rid, step, pose, command, rest, incarnation=0, active=True):
    return msg.Sample(rid, step, list(pose), list(command), list(rest), incarnation, active).encode()


def _sample(rid, step):
    return _sample_of(rid, step, [1.0, 2.0, 0.5], [6.0, 0.5], [0.0] * 7)


def test_state_round_trip_and_rejections():
    payload = msg.RobotState(3, 17, [0.1, 0.2, 0.3, 0.4], [1.0, 2.0, 3.0], 0.5, [2.0, 1.5]).encode()
    m = msg.RobotState.decode(payload)
    assert (m.robot_id, m.step, m.exchanged, m.pose, m.zhat3) == (3, 17, [0.1, 0.2, 0.3, 0.4], [1.0, 2.0, 3.0], 0.5)
    # the complete state, in swarm.law's rows: what a restarted robot takes back from a neighbour
    assert m.full_state() == [0.1, 0.2, 0.3, 0.4, 0.5, 1.0, 2.0, 3.0, 2.0, 1.5]
    assert [ZETA1, ZHAT1, ZHAT2, UHAT1_PREV, ZHAT3, X, Y, THETA] == list(range(8))
    bad = [
        (b"\xc1", "not msgpack"),
        (msgpack.packb([1, 2]), "expected a map"),
        (msgpack.packb({"v": 2, "t": "state"}), "schema version 2"),
        (msgpack.packb({"v": 1, "t": "ref"}), "message type 'ref', expected 'state'"),
        (msgpack.packb({"v": 1, "t": "state", "id": 3, "k": -1, "x": [0.0] * 4, "p": [0.0] * 3}), "k: expected an int >= 0, got -1"),
        (msgpack.packb({"v": 1, "t": "state", "id": 3, "k": 1, "x": [0.0] * 3, "p": [0.0] * 3}), "x: expected 4 numbers, got"),
        (msgpack.packb({"v": 1, "t": "state", "id": 3, "k": 1, "x": [0.0, 0.0, float("nan"), 0.0], "p": [0.0] * 3}),
         r"x: expected finite floats, got \[0.0, 0.0, nan, 0.0\]"),
        (msgpack.packb({"v": 1, "t": "state", "id": "3", "k": 1, "x": [0.0] * 4, "p": [0.0] * 3, "z": 0.0}),
         "id: expected an int >= 1, got '3'"),
        (msgpack.packb({"v": 1, "t": "state", "id": 3, "k": 1, "x": [0.0] * 4, "p": [0.0] * 3}), "state: missing 'z'"),
        (msgpack.packb({"v": 1, "t": "state", "id": 3, "k": 1, "x": [0.0] * 4, "p": [0.0] * 3, "z": 0.0}),
         "state: missing 'r'"),
    ]
    for payload, why in bad:
        with pytest.raises(msg.MessageError, match=why):
            msg.RobotState.decode(payload)


def test_reference_batches_and_plans_round_trip():
    batch = msg.ReferenceBatch.decode(msg.ReferenceBatch.pack(10, [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]],
                                                             [[6.0, 0.5], [6.0, 0.5]], [12.0, 12.5]))
    assert [(r.step, r.q0, r.z20) for r in batch.states()] == [(10, [1.0, 2.0, 3.0], 12.0),
                                                               (11, [4.0, 5.0, 6.0], 12.5)]
    with pytest.raises(msg.MessageError, match="q, u, z: expected lists of the same length, got 2, 2, 1"):
        msg.ReferenceBatch.decode(msg.ReferenceBatch.pack(10, [[1.0] * 3] * 2, [[6.0, 0.5]] * 2, [12.0]))
    epochs = [Epoch(0, 500, ((2, 2.0),)), Epoch(500, 1000, ((3, 2.0), (5, 1.5)))]
    assert msg.TopologyPlan.decode(msg.TopologyPlan(4, epochs).encode()) == msg.TopologyPlan(4, epochs)


def test_keys_are_built_and_parsed_in_one_place():
    k = Keys("run-1")
    assert k.robot_state(7) == "swarm/run-1/robot/7/state"
    assert robot_id_of(k.robot_sample(12)) == 12 and robot_id_of(k.reference_state) is None
    with pytest.raises(ValueError, match="--namespace: 'a/b' is not valid"):
        check_namespace("a/b")
    assert k.token_process(k.token(ProcessId.robot(3))) == ProcessId.robot(3)
    assert k.token_process(k.token(REFERENCE)) == REFERENCE and k.token(REFERENCE) == "swarm/run-1/alive/reference"
    assert k.token_process("swarm/other/alive/robot/3") is None and k.token_process(k.alive("robot") + "/x") is None
    assert k.token_process(k.alive("robot", 3) + "/x") is None and k.token_process(k.alive("done")) is None
    assert k.parse_start(k.start_token("realtime", 12.5)) == ("realtime", 12.5)
    assert k.parse_start(k.alive("start") + "/warp/1") is None
    assert k.parse_launcher(k.launcher_token(True)) is True and k.parse_launcher(k.launcher_token(False)) is False
    assert k.parse_resume(k.resume(ProcessId.robot(4))) == ProcessId.robot(4)
    assert k.parse_resume(k.resume(TOPOLOGY)) == TOPOLOGY and k.resume(TOPOLOGY).endswith("/supervisor/resume/topology")
    assert k.parse_resume(k.resume(VIEWER)) is None  # only the supervised processes ask
    assert k.moved(ProcessId.robot(3)) == "swarm/run-1/moved/robot-3" and k.dropped(VIEWER) == "swarm/run-1/dropped/viewer"
    assert k.plan_robot_id(k.topology_plan(9)) == 9 and k.plan_robot_id(k.all_plans) is None
    assert k.heard_robot_id(k.heard_of(5)) == 5 and k.heard_robot_id(k.heard_of(5, 2)) == 5
    assert step_range({"from": "10", "to": "20"}) == (10, 20) and step_range({"from": "10"}) == (10, 11)
    assert step_range({"from": "x"}) is None and step_range({"from": "5", "to": "5"}) is None


def test_plan_follows_the_schedule_and_merges_equal_epochs():
    p = TopologyPlanner(load_scenario("paper-switching"), horizon_steps=1200)
    assert p.plan(1, 0) == [Epoch(0, 500, ((2, 2.0),)), Epoch(500, 1000, ((3, 2.0),)),
                            Epoch(1000, 1200, ((2, 2.0),))]
    # robot 2 has neighbours 1, 3 in Fig. 2 and 4, 5 in Fig. 7 (file order)
    assert p.plan(2, 400)[:2] == [Epoch(400, 500, ((1, 2.0), (3, 2.0))), Epoch(500, 1000, ((4, 2.0), (5, 2.0)))]
    fixed = TopologyPlanner(load_scenario("paper-fixed"), horizon_steps=1000)
    assert fixed.plan(3, 0) == [Epoch(0, 1000, ((2, 2.0), (4, 2.0)))]


def test_live_change_starts_after_what_was_handed_out():
    p = TopologyPlanner(load_scenario("paper-fixed"), horizon_steps=1000)
    p.plan(1, 0)
    p.plan(2, 300)  # handed out up to step 1300
    start, name = p.set_live(edges=[[1, 3], [3, 5], [5, 2], [2, 4]])
    assert (start, name) == (1300, "live-1")
    assert p.plan(1, 1000) == [Epoch(1000, 1300, ((2, 2.0),)), Epoch(1300, 2000, ((3, 2.0),))]
    with pytest.raises(ScenarioError, match=r"graph 'live-2' is disconnected \(2 components\): robots 1, 2 are cut off"):
        p.set_live(edges=[[1, 2], [3, 4], [4, 5]])
    with pytest.raises(ScenarioError, match=r"graph: 'fig9' is not defined \(defined: fig2, live-1\)"):
        p.set_live(graph="fig9")
    with pytest.raises(ScenarioError, match=r"edge \[1, 9\] names robot 9"):
        p.set_live(edges=[[1, 9]])


class _Sample:
    """A zenoh sample as a subscriber gets it: on robot `rid`'s sample (or report) key, by default its own."""

    def __init__(self, payload: bytes, rid: int | None = None, kind: str = "sample"):
        self.payload = type("P", (), {"to_bytes": lambda _self: payload})()
        rid = msg.Sample.decode(payload).robot_id if rid is None and kind == "sample" else rid
        self.key_expr = f"swarm/t/robot/{rid}/{kind}"


def test_collector_names_what_is_missing_and_drops_garbage():
    from agents.launcher.collection import Collected

    scn = load_scenario("paper-fixed").with_duration(0.03)  # record steps 0, 10, 20, 30
    c = Collected(scn)
    for rid in scn.robot_ids:
        for k in (0, 10, 20, 30):
            if not (rid == 4 and k in (10, 30)):
                c.on_sample(_Sample(_sample_of(rid, k, [1.0, 2.0, 0.5], [6.0, 0.5], [0.0] * 7)))
    c.on_sample(_Sample(b"garbage", 1))
    c.on_sample(_Sample(_sample(2, 20), 3))  # robot 2's sample on robot 3's key
    c.on_sample(_Sample(_sample_of(99, 0, [0.0] * 3, [0.0] * 2, [0.0] * 7)))  # not a robot of the scenario
    c.on_sample(_Sample(_sample_of(1, 31, [0.0] * 3, [0.0] * 2, [0.0] * 7)))  # past the end of the run
    c.on_sample(_Sample(_sample_of(1, 5, [9.0] * 3, [0.0] * 2, [0.0] * 7)))  # a checkpoint, not a record step
    assert not c.complete()
    assert c.missing_summary() == "robot 4 (steps 10, 30)"
    assert c.holes(margin_steps=0) == [(4, 10, 11)]  # step 30 is robot 4's newest: not known to be missing yet
    assert c.dropped_count() == 4
    assert not np.isnan(c.pose).any(axis=0)[:, 0].any()  # robot 1's samples, none from step 5
    # every robot's newest sample is the last before the end (20: robot 4) or the end (30): none has reported, so
    # each may have finished with its report lost: they are asked for it
    assert c.unreported_finished() == [1, 2, 3, 4, 5]
    report = Report(robot_id=2, steps=30, first_step=0, incarnation=0, late_steps=0, age_bin_s=0.001, age_hist=[],
                        dropped=0, pulls=0, peak_rss_mb=40.0, wall_seconds=1.0, pid=1, received={}, held=0)
    c.on_report(_Sample(report.encode(), 2, "report"))
    assert c.unreported_finished() == [1, 3, 4, 5]
    # robot 4 reports: its newest sample too (step 30) is due now, so it is asked for with the others
    c.on_report(_Sample(dataclasses.replace(report, robot_id=4).encode(), 4, "report"))
    assert c.holes(margin_steps=0) == [(4, 10, 31)]
    # a robot whose session went down well before the end: asked for its report once another robot has reported
    c = Collected(scn)
    c.on_sample(_Sample(_sample_of(1, 0, [1.0, 2.0, 0.5], [6.0, 0.5], [0.0] * 7)))
    assert 1 not in c.unreported_finished()
    c.on_report(_Sample(report.encode(), 2, "report"))
    assert c.unreported_finished() == [1, 3, 4, 5]


def test_lockstep_checkpoints_resume_every_restart_from_one_consistent_step():
    """The store keeps only steps from the newest one every robot has reached; a restart resumes from there and
    forgets the robot's later checkpoints, so a neighbour restarted a moment later resumes from the same step
    (each can then re-read the other's messages), and what a dead incarnation still had in flight is ignored."""
    cp = LockstepCheckpoints({1: [0.0] * 8, 2: [0.0] * 8, 3: [0.0] * 8})
    state = lambda rid, k: [float(rid), float(k)] + [0.0] * 6  # noqa: E731
    for k in (10, 20):
        for rid in (1, 2, 3):
            cp.add(rid, k, state(rid, k), 0)
    cp.add(1, 30, state(1, 30), 0)
    cp.add(2, 30, state(2, 30), 0)  # robot 3 is behind: 30 is not complete
    assert cp.complete == 20 and set(cp.by_step) == {20, 30} and cp.held == 5
    assert cp.resume(1) == (20, state(1, 20), 1)
    cp.add(3, 30, state(3, 30), 0)  # robot 3 reaches 30, but robot 1 must earn 30 again: still 20
    assert cp.complete == 20
    assert cp.resume(2) == (20, state(2, 20), 1)  # the neighbour resumes from the same step
    cp.add(1, 30, [9.0] * 8, 0)  # a dead incarnation's message in flight
    cp.add(1, 30, state(1, 30), 1)
    cp.add(2, 30, state(2, 30), 1)
    assert cp.complete == 30 and set(cp.by_step) == {30} and cp.floor == 30
    assert cp.by_step[30][1] == state(1, 30)


def test_realtime_checkpoints_keep_each_robot_newest():
    cp = RealtimeCheckpoints({1: [0.0] * 8, 2: [0.0] * 8})
    cp.add(1, 10, [1.0] * 8, 0)
    cp.add(1, 5, [5.0] * 8, 0)  # older: ignored
    assert cp.resume(1) == (10, [1.0] * 8, 1) and cp.resume(2) == (0, [0.0] * 8, 1) and cp.held == 2


@pytest.mark.parametrize("text,message", [
    ("kill-robot-3@1", "--fault: 'kill-robot-3@1' is not ACTION:PROCESS@T (e.g. kill:robot-3@20)"),
    ("nuke:robot-3@1", "--fault: 'nuke:robot-3@1': action 'nuke' is not one of kill, stop, term, cont"),
    ("kill:robot-9@1", "--fault: 'kill:robot-9@1': process 'robot-9' is not robot-N (N one of 1, 2, 3, 4, 5), "
                       "reference or topology"),
    ("kill:launcher@1", "--fault: 'kill:launcher@1': process 'launcher' is not robot-N"),
    ("kill:robot-3@soon", "--fault: 'kill:robot-3@soon': time 'soon' is not a number of simulated seconds in [0, 60)"),
    ("kill:robot-3@60", "--fault: 'kill:robot-3@60': time '60' is not a number of simulated seconds in [0, 60)"),
    ("kill:robot-3@nan", "--fault: 'kill:robot-3@nan': time 'nan' is not a number"),
])
def test_bad_faults_are_named(text, message):
    with pytest.raises(ValueError) as exc:
        parse_fault(text, [1, 2, 3, 4, 5], 60.0)
    assert str(exc.value).startswith(message)


def test_faults_parse():
    f = parse_fault("stop:robot-3@20.5", [1, 2, 3], 60.0)
    assert (f.action, str(f.process), f.at_s, int(f.signal)) == ("stop", "robot 3", 20.5, 19)
    assert str(parse_fault("term:topology@0", [1], 1.0).process) == "topology"


def test_planner_state_restores_live_changes_and_what_was_handed_out():
    scn = load_scenario("paper-fixed")
    p = TopologyPlanner(scn, horizon_steps=1000)
    p.plan(1, 0)
    start, name = p.set_live(edges=[[1, 3], [3, 5], [5, 2], [2, 4]])
    p.plan(2, 600)  # handed out to 1600 now
    state = msg.PlannerState.decode(msg.PlannerState.of(p.state()).encode()).as_dict()
    q = TopologyPlanner(scn, horizon_steps=1000)
    q.restore(state)
    assert q.issued_until == 1600 and q.overrides == [(1000, "live-1")]
    assert q.plan(1, 900) == p.plan(1, 900)
    assert q.set_live(graph="fig2") == (1900, "fig2")  # after what either handed out


def test_resume_round_trip():
    planner = msg.PlannerState(5, [[10, "g", [[1, 2, 2.0]]]], [[40, 3, "lost", "chain"]])
    r = msg.Resume(True, 2, 1230, [0.5] * 10, 1300, planner, absent=True)
    assert msg.Resume.decode(r.encode()) == r
    assert msg.Resume.decode(msg.Resume(False).encode()) == msg.Resume(False)
    with pytest.raises(msg.MessageError, match=r"planner.changes\[0\]\[2\]: expected one of \"lost\" \| \"joined\""):
        msg.Resume.decode(msg.Resume(True, planner=msg.PlannerState(5, [], [[40, 3, "gone", "chain"]])).encode())


def test_samples_of_a_dead_incarnation_are_dropped_but_not_the_launchers_own_stand_ins():
    """A robot restarted (incarnation 1): what its dead predecessor (0) still had in flight is dropped; the
    launcher's own stand-in samples for a robot out of the team are kept whatever their number (they are
    collected, then recorded, and the robot may rejoin in between)."""
    from agents.launcher.collection import Collected

    scn = load_scenario("paper-fixed").with_duration(0.03)
    c = Collected(scn)
    c.checkpoints.resume(5)  # robot 5 restarted: incarnation 1
    c.take(_sample_of(5, 10, [1.0, 2.0, 0.5], [0.0, 0.0], [0.0] * 7, incarnation=0))
    assert np.isnan(c.pose[0, 1, 4])
    c.take(_sample_of(5, 10, [1.0, 2.0, 0.5], [0.0, 0.0], [0.0] * 7, incarnation=0, active=False), own=True)
    assert c.pose[0, 1, 4] == 1.0 and c.checkpoints.latest[5] == 10
