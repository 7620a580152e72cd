"""The launcher's parts held alone, with no zenoh session and no process: what it collects, its failure policy,
its resume answers, the journal's tap, the standbys' turns, and the supervisor's handling of a child that will not die."""

from __future__ import annotations

import subprocess
import threading
from pathlib import Path

import msgpack
import numpy as np
import pytest

from agents.kinds import OnFailure, ProcessId, WhenExhausted
from agents.launcher.collection import Collected
from agents.launcher.journal import Journal, Kind
from agents.launcher.policy import Action, FailurePolicy, failure_text
from agents.launcher.resume import NotYet, Refused, ResumeService
from agents.launcher.standby import Turns
from agents.runtime.receipt import Drops
from agents.supervision.supervisor import Child, SupervisionError, Supervisor
from swarm.law import initial_state
from swarm.scenarios import load_scenario
from swarm.wire import messages as msg
from swarm.wire.messages import Asker

SCN = load_scenario("paper-fixed")
IDS = SCN.robot_ids


def sample(rid: int, step: int, incarnation: int = 0, active: bool = True, x: float | None = None) -> bytes:
    j = SCN.index_of[rid]
    pose = SCN.initial_poses[:, j].tolist()
    if x is not None:
        pose[0] = x
    return msg.Sample(rid, step, pose, [0.0, 0.0], [0.0] * 7, incarnation, active).encode()


def collected(**kw) -> Collected:
    return Collected(SCN, **kw)


# ---- collection ----------------------------------------------------------------------------------------------------


def test_collection_fills_the_trajectory_and_reports_its_holes():
    c = collected()
    every = SCN.record_every
    for rid in IDS:
        for k in (0, every, 3 * every):  # step 2 * every lost on the way
            c.take(sample(rid, k, x=float(k)))
    assert not c.complete()
    holes = c.holes(margin_steps=0)
    assert holes == [(rid, 2 * every, 2 * every + 1) for rid in IDS]
    for rid in IDS:
        c.take(sample(rid, 2 * every, x=1.0))
    assert c.holes(margin_steps=0) == []
    traj = c.trajectory()
    assert traj.x[1, 0] == float(every) and traj.x[2, 0] == 1.0


def test_collection_drops_malformed_foreign_and_stale_samples():
    c = collected()
    c.take(b"junk")
    c.take(msg.Sample(999, 0, [0.0, 0.0, 0.0], [0.0, 0.0], [0.0] * 7).encode())  # not a robot of the scenario
    assert c.dropped_count() == 2
    rid = IDS[0]
    c.resume(rid)  # incarnation 1 now
    c.take(sample(rid, SCN.record_every, incarnation=0, x=42.0))  # what the dead one still had in flight
    assert np.isnan(c.trajectory().x[1, 0])


def test_lockstep_checkpoints_resume_from_the_consistent_cut():
    c = collected()
    every = SCN.record_every
    for rid in IDS:
        c.take(sample(rid, every))
    for rid in IDS[:-1]:  # the last robot has not reached 2 * every
        c.take(sample(rid, 2 * every))
    step, held, incarnation, swarm_step = c.resume(IDS[0])
    assert (step, incarnation, swarm_step) == (every, 1, 2 * every)  # every robot has step `every`; not 2 * every
    assert held.network is None and held.counters is None  # no [network], no [safety]
    assert c.resume_floor() == every
    assert c.next_incarnation(IDS[0]) == 2


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_journal_sync_checkpoint_fsyncs_once_each_time_the_teams_checkpoint_moves(tmp_path, monkeypatch, mode):
    """--journal-sync checkpoint: an fsync of the journal each time every robot has a newer checkpoint (lockstep:
    the consistent one; realtime: the oldest of the newest), not once per sample; none without it."""
    from agents.launcher.journal import Journal

    synced = []
    monkeypatch.setattr("os.fsync", lambda fd: synced.append(fd))
    journal = Journal(tmp_path / "journal.swr", {"run": "test"})
    c = collected(mode=mode, journal=journal, sync_at_checkpoints=True)
    every = SCN.record_every
    for k in (every, 2 * every, 3 * every):
        for rid in IDS:
            c.take(sample(rid, k))
        assert c.syncs == len(synced) == k // every  # only the last robot's sample moved it
    c.take(sample(IDS[0], 4 * every))
    assert c.syncs == 3
    plain = collected(mode=mode, journal=Journal(tmp_path / "plain.swr", {"run": "test"}))
    for rid in IDS:
        plain.take(sample(rid, every))
    assert plain.syncs == 0 and len(synced) == 3


def test_the_first_restart_resumes_from_the_initial_state():
    c = collected()
    step, held, incarnation, _ = c.resume(IDS[2])
    assert step == 0 and incarnation == 1
    assert held.state == initial_state(*SCN.initial_poses, SCN.gains)[:, 2].tolist()


def test_a_restarted_robot_counts_as_resumed_once_its_new_incarnation_passes_where_it_was():
    c = collected()
    rid = IDS[1]
    c.watch_resume(rid, past_step=SCN.record_every)
    c.resume(rid)
    c.take(sample(rid, SCN.record_every, incarnation=1))
    assert c.resumed_at(rid) is None  # not past it yet
    c.take(sample(rid, 2 * SCN.record_every, incarnation=1))
    assert c.resumed_at(rid) is not None


def test_a_lost_robot_is_taken_out_once_its_samples_show_it_out():
    c = collected()
    rid = IDS[3]
    c.take(sample(rid, SCN.record_every))
    assert c.take_out_if_gone(rid, out_from=2 * SCN.record_every) is None
    c.take(sample(rid, 2 * SCN.record_every, active=False))
    step, _, incarnation = c.take_out_if_gone(rid, out_from=2 * SCN.record_every)
    assert (step, incarnation) == (2 * SCN.record_every, 0)
    assert c.is_excused(rid)


# ---- the failure policy --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("policy, is_robot, restarts, leaving, action", [
    (FailurePolicy(), True, 0, False, Action.RESTART),
    (FailurePolicy(), True, 3, False, Action.FAIL),  # exhausted: --max-restarts 3
    (FailurePolicy(when_exhausted=WhenExhausted.DROP), True, 3, False, Action.LOSE),
    (FailurePolicy(when_exhausted=WhenExhausted.DROP), False, 3, False, Action.FAIL),  # a service is never lost
    (FailurePolicy(OnFailure.DROP), True, 0, False, Action.LOSE),
    (FailurePolicy(OnFailure.DROP), False, 0, False, Action.RESTART),
    (FailurePolicy(OnFailure.DROP), True, 0, True, Action.RESTART),  # running once more until out: not lost twice
    (FailurePolicy(OnFailure.FAIL), True, 0, False, Action.FAIL),
])
def test_the_failure_policy_for_a_child(policy, is_robot, restarts, leaving, action):
    assert policy.for_child(is_robot=is_robot, restarts=restarts, leaving=leaving) is action


def test_the_failure_policy_for_a_remote_robot_waits_for_the_step_timeout_first():
    policy = FailurePolicy()
    assert policy.for_remote(gone_for_s=5.0, step_timeout_s=10.0) is Action.WAIT
    assert policy.for_remote(gone_for_s=11.0, step_timeout_s=10.0) is Action.FAIL
    assert FailurePolicy(OnFailure.DROP).for_remote(gone_for_s=11.0, step_timeout_s=10.0) is Action.LOSE
    assert FailurePolicy(OnFailure.FAIL).for_remote(gone_for_s=0.0, step_timeout_s=10.0) is Action.FAIL


def test_failure_lines_name_what_happened():
    assert failure_text("hung", None).startswith("hung (its liveliness token went away")
    assert failure_text("exited with 1", 1) == "exited with code 1"
    assert failure_text("killed by signal 9", -9) == "was killed by signal 9"
    assert FailurePolicy().limit_note(3) == " (restarted 3 times already: --max-restarts 3)"
    assert FailurePolicy(OnFailure.FAIL).limit_note(0) == ""


# ---- the resume answers --------------------------------------------------------------------------------------------


def service(c: Collected, *, running=(), child_pids=()) -> ResumeService:
    return ResumeService(SCN, c, absent=None, is_running=lambda pid: pid in running,
                         is_child=lambda pid, asker: asker is not None and asker.pid in child_pids,
                         planner_state=lambda: msg.PlannerState(7, [], []), drops=DROPS)


ME = Asker("host", 123, "10.0.0.5")
DROPS = Drops()


class Query:
    """A resume query as the queryable gets it (key, payload), recording its one answer."""

    def __init__(self, key: str, payload: bytes | None):
        self.key_expr, self.answer = key, None
        self.payload = None if payload is None else type("P", (), {"to_bytes": lambda _self: payload})()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def reply(self, key, payload):
        self.answer = ("ok", msg.Resume.decode(payload))

    def reply_err(self, text):
        self.answer = ("err", text)


def test_a_resume_query_that_does_not_say_who_asks_is_refused_and_counted():
    from swarm.wire.keys import Keys

    keys, s = Keys("t"), service(collected())
    before = DROPS.count
    for payload in (None, b"junk", msgpack.packb({"v": 1, "t": "asker", "host": 5, "pid": 1})):
        q = Query(keys.resume(ProcessId.robot(IDS[0])), payload)
        s.on_query(keys, q)
        assert q.answer[0] == "err" and q.answer[1].startswith("who asks: ")
    q = Query("swarm/t/supervisor/resume/viewer", ME.encode())
    s.on_query(keys, q)
    assert q.answer == ("err", "no such process: swarm/t/supervisor/resume/viewer")
    assert DROPS.count - before == 4
    q = Query(keys.resume(ProcessId.robot(IDS[0])), ME.encode())
    s.on_query(keys, q)
    assert q.answer[0] == "ok" and not q.answer[1].started


def test_before_the_start_every_process_starts_fresh():
    s = service(collected())
    r = msg.Resume.decode(s.answer(ProcessId.robot(IDS[0]), ME))
    assert not r.started
    assert s.robot_addresses[IDS[0]] == "10.0.0.5"


def test_after_the_start_a_robot_resumes_from_its_checkpoint_and_the_same_asker_gets_the_same_answer():
    c = collected()
    s = service(c)
    s.start(lambda: None)
    first = s.answer(ProcessId.robot(IDS[0]), ME)
    assert s.answer(ProcessId.robot(IDS[0]), ME) == first  # its first answer came late: the same, not a 2nd restart
    r = msg.Resume.decode(first)
    assert r.started and r.incarnation == 1 and r.step == 0
    again = msg.Resume.decode(s.answer(ProcessId.robot(IDS[0]), Asker("host", 124, "")))
    assert again.incarnation == 2  # another process: another restart


def test_resume_refusals_name_the_reason():
    c = collected()
    s = service(c, running={ProcessId.robot(IDS[1])})
    s.start(lambda: None)
    with pytest.raises(Refused, match="robot 99 is not a robot of scenario 'paper-fixed'"):
        s.answer(ProcessId.robot(99), ME)
    with pytest.raises(Refused, match=f"robot {IDS[1]} is running already"):
        s.answer(ProcessId.robot(IDS[1]), ME)
    s_fail = service(collected(checkpoints=False))
    s_fail.start(lambda: None)
    with pytest.raises(Refused, match="does not restart processes"):
        s_fail.answer(ProcessId.robot(IDS[0]), ME)


def test_a_robot_out_of_the_team_whose_last_process_still_holds_its_token_is_told_to_ask_again():
    """The launcher stopped a lost robot's process and stands in for it; that process's token goes a moment
    later. A robot started meanwhile to join again is not refused (it would end): it asks again."""
    c = collected()
    standing = type("Absent", (), {"standing": {IDS[4]: object()}})()
    s = ResumeService(SCN, c, absent=standing, is_running=lambda pid: pid == ProcessId.robot(IDS[4]),
                      is_child=lambda pid, asker: False, planner_state=lambda: None, drops=DROPS)
    s.start(lambda: None)
    with pytest.raises(NotYet):
        s.answer(ProcessId.robot(IDS[4]), ME)
    with pytest.raises(Refused, match=f"robot {IDS[1]} is running already"):
        ResumeService(SCN, c, absent=standing, is_running=lambda pid: True, is_child=lambda pid, asker: False,
                      planner_state=lambda: None, drops=DROPS, started=True).answer(ProcessId.robot(IDS[1]), ME)
    with pytest.raises(NotYet):  # the launcher's own restart of it: the token is its dead predecessor's
        ResumeService(SCN, c, absent=None, is_running=lambda pid: True, is_child=lambda pid, asker: True,
                      planner_state=lambda: None, drops=DROPS, started=True).answer(ProcessId.robot(IDS[1]), ME)


def test_a_second_reference_or_topology_manager_is_refused_while_the_first_holds_its_token():
    """Never two incarnations: another process of the role is refused while the token is alive; the launcher's own
    restart of it is told to ask again (the token is its dead predecessor's); once the token is gone, it resumes."""
    from agents.kinds import REFERENCE, TOPOLOGY

    c = collected()
    for role in (TOPOLOGY, REFERENCE):
        s = service(c, running={role}, child_pids={456})
        s.start(lambda: None)
        with pytest.raises(Refused, match=f"the {role} is running already .*never two at once"):
            s.answer(role, ME)
        with pytest.raises(NotYet):
            s.answer(role, Asker("host", 456, ""))
        assert msg.Resume.decode(service(c).answer(role, ME)).started is False  # before the start: fresh
        later = service(c)
        later.start(lambda: None)
        assert msg.Resume.decode(later.answer(role, ME)).started


def test_an_adopted_service_is_started_again_once_gone_past_its_own_give_up_and_only_with_the_link_up():
    from agents.defaults import ADOPTED_MARGIN_S, LINK_GRACE_S
    from agents.kinds import REFERENCE, TOPOLOGY
    from agents.launcher.adopted import AdoptedServices
    from swarm.wire.keys import Keys

    keys = Keys("t")
    watch = AdoptedServices(keys, [TOPOLOGY, REFERENCE], step_timeout_s=4.0)
    both = {keys.token(TOPOLOGY), keys.token(REFERENCE)}
    assert watch.due(both, 100.0, link_ok_since=0.0) == []
    assert watch.due({keys.token(REFERENCE)}, 101.0, link_ok_since=0.0) == []  # the topology manager goes
    assert watch.due({keys.token(REFERENCE)}, 101.0 + 4.0 + ADOPTED_MARGIN_S, link_ok_since=0.0) == []
    assert watch.due(set(), 110.0, link_ok_since=None) == []  # this launcher's own link is down: nothing counts
    t = 120.0 + LINK_GRACE_S
    ref = {keys.token(REFERENCE)}
    assert watch.due(ref, t, link_ok_since=120.0) == []  # gone from here on
    assert watch.due(ref, t + 4.0 + ADOPTED_MARGIN_S + 0.1, link_ok_since=120.0) == [
        (TOPOLOGY, pytest.approx(4.0 + ADOPTED_MARGIN_S + 0.1))]
    assert watch.watched == {REFERENCE}
    assert watch.due(set(), t + 10.0, link_ok_since=120.0) == []  # the reference goes now
    assert [d for d, _ in watch.due(set(), t + 16.5, link_ok_since=120.0)] == [REFERENCE] and not watch.watched
    assert watch.due(set(), t + 100.0, link_ok_since=120.0) == []  # started again once: the supervisor's now


def test_a_lost_robot_still_running_once_more_is_answered_only_for_the_launchers_own_child():
    s = service(collected(), child_pids={123})
    s.start(lambda: None)
    s.leaving[IDS[2]] = 500
    with pytest.raises(NotYet):
        s.answer(ProcessId.robot(IDS[2]), Asker("elsewhere", 9, ""))
    assert msg.Resume.decode(s.answer(ProcessId.robot(IDS[2]), ME)).started


def test_the_reference_and_the_topology_manager_get_the_floor_and_the_planner_state():
    c = collected()
    s = service(c)
    s.start(lambda: None)
    from agents.kinds import REFERENCE, TOPOLOGY
    assert msg.Resume.decode(s.answer(REFERENCE, ME)).step == 0
    assert msg.Resume.decode(s.answer(TOPOLOGY, ME)).planner.issued_until == 7


# ---- the supervisor ------------------------------------------------------------------------------------------------


class Stubborn:
    """A child that outlives its SIGKILL (a stopped process the kernel is slow to reap): `wait` times out
    `slow` times."""

    def __init__(self, slow: int):
        self.pid, self.returncode, self.slow, self.kills = 4242, None, slow, 0

    def poll(self):
        return self.returncode

    def kill(self):
        self.kills += 1

    def wait(self, timeout=None):
        if self.slow > 0:
            self.slow -= 1
            raise subprocess.TimeoutExpired("stubborn", timeout)
        self.returncode = -9
        return -9


def stubborn_child(tmp_path: Path, slow: int) -> tuple[Supervisor, Child]:
    sup = Supervisor(tmp_path, {"SWARM_FORKSERVER": "0"})
    child = Child(ProcessId.robot(3), ["true"], tmp_path / "robot-3.log", None)
    child.proc = Stubborn(slow)
    child.start = lambda forkserver=None: setattr(child, "proc", Stubborn(0))  # its successor
    return sup, child


def test_a_child_slow_to_die_after_sigkill_is_waited_for_again_and_restarted(tmp_path):
    sup, child = stubborn_child(tmp_path, slow=1)
    old = child.proc
    sup.restart(child)
    assert old.kills == 2 and old.returncode == -9 and child.restarts == 1 and child.dead == [old]


def test_a_child_that_outlives_every_sigkill_is_reported_in_one_line_naming_it(tmp_path):
    sup, child = stubborn_child(tmp_path, slow=5)
    with pytest.raises(SupervisionError) as err:
        sup.restart(child)
    assert str(err.value) == "robot 3 (pid 4242) is still there 10 s after SIGKILL; it cannot be restarted"
    assert "\n" not in str(err.value)


def test_a_standby_whose_token_went_after_the_launcher_still_has_its_turn():
    """Two ready standbys, "a" the older; the launcher goes at 10 s. "a" takes over and undeclares its ready
    token at 12.5 s; "b", looking at 12.55 s, must not find itself the oldest (it did, and led a second launcher:
    CI). If "a" never leads, "b" stands again after the hold; a standby gone before the launcher went is gone."""
    b = Turns("b", hold_s=12.5)
    b.seen("a", True, 1.0)
    assert not b.mine(gone_at=10.0, now=12.45)  # "a" is older and ready
    b.seen("a", False, 12.5)  # "a" hands over
    assert not b.mine(gone_at=10.0, now=12.55)
    assert b.mine(gone_at=10.0, now=22.6)  # no launcher came within the hold: "a" failed, "b" stands again
    assert b.mine(gone_at=13.0, now=13.1)  # a later outage: "a" left before it began
    b.seen("a", True, 30.0)  # "a" back, ready
    assert not b.mine(gone_at=40.0, now=42.5)
    b.seen("z", False, 41.0)  # a token it never saw come: nothing
    assert Turns("a", hold_s=12.5).mine(gone_at=10.0, now=12.5)  # the oldest alone: its turn


def test_the_journals_untap_waits_for_a_tap_that_is_running(tmp_path):
    """The standbys' mirror puts each record from the thread that appends it, and undeclares its publisher when the
    run ends: a put still in flight then raised 'Already borrowed' through the run's end (seen in a test of two
    standbys). `untap` returns only once no tap runs, and none is called after it."""
    journal = Journal(tmp_path / "journal.swr", {"run": "test"})
    inside, release, untapped, calls = threading.Event(), threading.Event(), threading.Event(), []

    def tap(offset: int, record: bytes) -> None:
        calls.append(offset)
        inside.set()
        release.wait(10)

    journal.tap = tap
    appender = threading.Thread(target=journal.append_json, args=(Kind.REPORT, {"n": 1}))
    appender.start()
    assert inside.wait(10)
    closer = threading.Thread(target=lambda: (journal.untap(), untapped.set()))
    closer.start()
    assert not untapped.wait(0.2)  # the tap still runs: untap waits for it
    release.set()
    assert untapped.wait(10)
    appender.join(10)
    closer.join(10)
    journal.append_json(Kind.REPORT, {"n": 2})
    assert len(calls) == 1
    journal.close()
