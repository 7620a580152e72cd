"""A launcher that may die: everything it knows is in the run folder's journal as the run goes, the others hold
while no launcher leads the run, and `swarm run --resume RUN_DIR` completes it. Lockstep resumed runs equal
`swarm simulate` bit for bit, whether the launcher alone was SIGKILLed (its processes went on holding) or the
whole process group (everything is started again from the journal). (A realtime resume, on another host:
tests/test_sites.py.) The journal's format, its torn tail, and
the one-line refusals come first, without a network.
"""

from __future__ import annotations

import json
import os
import signal
import struct

import numpy as np
import pytest
from procs import Proc, journal_step, pids_with, wait_until
from test_distributed import LOADED_MARGIN_S
from test_faults import simulate_to

from agents.defaults import ROUTER_LINGER_S
from agents.launcher.collection import Collected
from agents.launcher.journal import FORMAT_VERSION, JOURNAL_NAME, Journal, JournalError, Kind, frame, read
from agents.router import RunWatch
from agents.runtime.moves import RouterLinks
from swarm.law import initial_state
from swarm.scenarios import load_scenario
from swarm.wire import messages as msg
from swarm.wire.keys import Keys

SCENARIO, DURATION = "paper-fixed", "8"


# ---- the journal, without a network -----------------------------------------------------------------------------
def _sample(scn, rid, step, incarnation=0):
    state = initial_state(*scn.initial_poses, scn.gains)[:, scn.index_of[rid]].tolist()
    return msg.Sample(rid, step, state[:3], [0.1, 0.2], state[3:], incarnation, True).encode()


def test_a_torn_tail_is_ignored_and_cut_off_before_the_next_append(tmp_path):
    path = tmp_path / JOURNAL_NAME
    j = Journal(path, {"run": 1})
    j.append(Kind.SAMPLE, b"one")
    j.append(Kind.SAMPLE, b"two")
    j.close()
    whole = path.stat().st_size
    with open(path, "ab") as f:  # the writer died half way through a record
        f.write(frame(Kind.SAMPLE, b"three")[:-2])
    r = read(path)
    assert r.torn and r.good_bytes == whole
    assert r.of(Kind.SAMPLE) == [b"one", b"two"]
    Journal(path, truncate_at=r.good_bytes).append(Kind.REPORT, b"after")  # what a resumed launcher does
    assert [p for _, p in read(path).records] == [b"one", b"two", b"after"] and not read(path).torn


def test_a_flipped_byte_ends_the_journal_there(tmp_path):
    path = tmp_path / JOURNAL_NAME
    j = Journal(path, {"run": 1})
    j.append(Kind.SAMPLE, b"good")
    j.append(Kind.SAMPLE, b"bad!")
    j.close()
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    path.write_bytes(bytes(data))
    assert read(path).of(Kind.SAMPLE) == [b"good"] and read(path).torn


def test_folders_that_are_not_a_resumable_run_are_named(tmp_path):
    with pytest.raises(JournalError, match=r"not a run folder of swarm run \(no journal.swr\)"):
        read(tmp_path / JOURNAL_NAME)
    path = tmp_path / JOURNAL_NAME
    Journal(path, {"run": 1}).close()
    data = bytearray(path.read_bytes())
    header = json.loads(data[9:])
    header["version"] = FORMAT_VERSION + 1
    payload = json.dumps(header).encode()
    path.write_bytes(frame(Kind.HEADER, payload))
    with pytest.raises(JournalError, match=rf"incompatible version of swarm \(journal format {FORMAT_VERSION + 1}; "
                                           rf"this swarm reads format {FORMAT_VERSION}\)"):
        read(path)
    path.write_bytes(struct.pack("<IIB", 3, 0, 2) + b"abc")
    with pytest.raises(JournalError, match="has no header record"):
        read(path)


def test_replaying_a_journal_rebuilds_what_the_launcher_knew(tmp_path):
    """Samples, a restart's resume (its incarnation, the checkpoints it forgot) and a stale incarnation's sample,
    replayed in order: the trajectory, the checkpoints and the incarnations come out as they were."""
    scn = load_scenario("paper-fixed")
    first = Collected(scn, journal=Journal(tmp_path / JOURNAL_NAME, {"run": 1}))
    for step in (10, 20, 30):
        for rid in scn.robot_ids:
            if not (step == 30 and rid == 3):
                first.take(_sample(scn, rid, step))
    first.resume(3)  # robot 3 restarted: from step 20, incarnation 1
    first.take(_sample(scn, 2, 40, incarnation=0))
    first.take(_sample(scn, 3, 30, incarnation=0))  # in flight from the dead incarnation: ignored
    first.take(_sample(scn, 3, 30, incarnation=1))
    first.journal.close()
    (tmp_path / "again").mkdir()
    again = Collected(scn, journal=Journal(tmp_path / "again" / JOURNAL_NAME, {"run": 1}))
    again.replay(read(tmp_path / JOURNAL_NAME).records)
    again.journal.close()
    assert read(tmp_path / "again" / JOURNAL_NAME).records == []  # a replay is not journaled a second time
    assert np.array_equal(again.pose, first.pose, equal_nan=True)
    assert again.checkpoints.incarnation == first.checkpoints.incarnation == {**{r: 0 for r in scn.robot_ids}, 3: 1}
    assert again.checkpoints.complete == first.checkpoints.complete == 30
    assert again.checkpoints.by_step.keys() == first.checkpoints.by_step.keys()


class _Puts:
    """A session that only takes puts (what a stand-in publishes)."""

    def __init__(self):
        self.steps = []

    def put(self, key, payload, **_):
        self.steps.append(msg.Sample.decode(payload).step)


def _absentees(scn, journal, collected):
    from agents.launcher.absent import Absentees
    return Absentees(_Puts(), Keys("t"), scn, mode="lockstep", repair="auto", drops=collected.drops,
                     checkpoint_every=lambda k: k % scn.record_every == 0, journal=journal,
                     record=lambda payload: collected.take(payload, own=True))


def test_a_resumed_launcher_stands_in_again_where_its_predecessor_stopped(tmp_path):
    """Robot 3 out of the team from step 1205: the first launcher publishes its stand-in samples up to step 1500;
    a second one, restored from the journal, goes on from the next checkpoint step, with the state and the
    incarnation the journal holds; robot 3 joining again at step 1800 ends the stand-in there, and an older join
    (of a stay out of the team before this one) does not."""
    scn = load_scenario("paper-fixed")
    path = tmp_path / JOURNAL_NAME
    journal = Journal(path, {"run": 1})
    first_record = Collected(scn, journal=journal)
    first = _absentees(scn, journal, first_record)
    state = initial_state(*scn.initial_poses, scn.gains)[:, scn.index_of[3]].tolist()
    first.stand_in(3, 1205, state, 2)
    first.publish_up_to(1500)
    journal.close()
    again = _absentees(scn, None, Collected(scn))
    again.restore(read(path).records, [[900, 3, "joined", "auto"], [1200, 3, "lost", "auto"]])
    (s,) = again.standing.values()
    assert (s.robot_id, s.from_step, s.state, s.incarnation, s.until) == (3, 1205, state, 2, None)
    again.publish_up_to(1700)
    again.joined(3, 1800)
    again.publish_up_to(3000)
    assert first.session.steps == list(range(1210, 1501, 10))
    assert again.session.steps == list(range(1510, 1800, 10))


def test_a_move_is_another_router_after_a_lost_link_and_a_reconnection_is_not():
    links = RouterLinks("robot 3", "tcp/10.0.0.2:7447")
    links.removed("tcp/10.0.0.2:7447", wall_s=100.0, mono_s=5.0)
    assert links.added("tcp/10.0.0.2:7447", mono_s=5.5) is None  # its router came back
    links.removed("tcp/10.0.0.2:7447", wall_s=101.0, mono_s=6.0)
    move = links.added("tcp/10.0.0.1:7447", mono_s=6.25)
    assert (move.process, move.from_endpoint, move.to_endpoint, move.at_wall_s, move.away_s) == \
        ("robot 3", "tcp/10.0.0.2:7447", "tcp/10.0.0.1:7447", 101.0, 0.25)
    assert links.moves == [move]


def test_the_runs_own_router_ends_only_once_the_run_has_no_process_left():
    keys = Keys("demo")
    watch = RunWatch(keys)
    assert not watch.over(100.0)  # nobody there yet: the run is starting
    watch.on_token(keys.alive("robot", 1), True, 0.0)
    watch.on_token(keys.alive("launcher") + "/client", True, 0.0)
    watch.on_token(keys.alive("launcher") + "/client", False, 1.0)  # the launcher died: robot 1 holds
    assert not watch.over(60.0)
    watch.on_token(keys.alive("robot", 1), False, 61.0)  # its grace is over
    assert not watch.over(62.0) and watch.over(61.0 + 3.1)


# ---- runs --------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    return simulate_to(tmp_path_factory.mktemp("sim"), SCENARIO, DURATION)


def _started_run(run_dir, *extra) -> Proc:
    p = Proc("run", "--viewer", "none", SCENARIO, "--duration", DURATION, "--out", run_dir, *extra)
    wait_until(lambda: journal_step(run_dir) > 3000, 90, "the run to get past step 3000")
    return p


def _resume(run_dir, *extra):
    code, out, err = Proc("run", "--resume", run_dir, "--json", *extra).finish(timeout_s=180)
    assert code == 0, err
    return json.loads(out.strip().splitlines()[-1]), err


def _assert_bit_for_bit(run_dir, simulated):
    run = np.load(run_dir / "trajectory.npz")
    for key in ("t", "x", "y", "theta", "ref"):
        assert np.array_equal(run[key], simulated[key]), key


def test_the_launcher_alone_killed_then_resumed_equals_simulate(tmp_path, simulated):
    """SIGKILL of the launcher's process alone mid-run: its robots, reference, topology manager and router go on
    and hold; `swarm run --resume` leads them again (none is started twice) and the finished folder's trajectory
    is simulate's, bit for bit; metrics.json has the outage. The folder is then refused for a second resume."""
    run_dir = tmp_path / "run"
    p = _started_run(run_dir)
    ns = read(run_dir / JOURNAL_NAME).header["namespace"]
    before = set(pids_with(ns)) - {p.p.pid}
    os.kill(p.p.pid, signal.SIGKILL)
    p.finish(timeout_s=10)
    logs = [run_dir / "logs" / f"robot-{r}.log" for r in range(1, 6)]
    wait_until(lambda: all("no launcher leads the run" in f.read_text() for f in logs), 30, "every robot to hold")
    m, err = _resume(run_dir)
    assert "8 processes of the run go on, 0 started again" in err, err
    _assert_bit_for_bit(run_dir, simulated)
    assert m["restarts"] == [] and m["router_moves"] == []
    (outage,) = m["launcher_outages"]
    assert 0 < outage["from_s"] < outage["to_s"] and outage["steps_held"] == 0
    assert outage["held_processes"] == [f"robot {r}" for r in range(1, 6)], outage
    assert outage["held_at_step"] >= outage["at_step"] > 3000
    # they end with the run (the router last, ROUTER_LINGER_S after)
    wait_until(lambda: not (set(pids_with(ns)) & before), ROUTER_LINGER_S + LOADED_MARGIN_S, "the run's processes to end")
    code, _, err = Proc("run", "--resume", run_dir).finish(timeout_s=30)
    assert code == 2 and err.strip().splitlines()[-1] == (
        f"error: --resume: {run_dir}: this run has finished (its metrics.json is written): nothing to resume"), err


def test_the_whole_process_group_killed_then_resumed_equals_simulate(tmp_path, simulated):
    """SIGKILL of every process of the run (its process group: launcher, router, fork server, robots, reference,
    topology manager): the resume starts the router again on its endpoint and every process from the last
    consistent checkpoint on disk; still simulate's trajectory, bit for bit. The run asked for `--journal-sync
    checkpoint`, and its resumed launcher goes on syncing at every checkpoint the team has (the journal's header
    keeps the option)."""
    run_dir = tmp_path / "run"
    p = _started_run(run_dir, "--journal-sync", "checkpoint")
    ns = read(run_dir / JOURNAL_NAME).header["namespace"]
    p.kill_group()
    p.finish(timeout_s=10)
    wait_until(lambda: not pids_with(ns), 10, "every process of the run to be gone")
    at = journal_step(run_dir)
    m, err = _resume(run_dir)
    assert "0 processes of the run go on, 7 started again" in err, err
    _assert_bit_for_bit(run_dir, simulated)
    # from the journal's consistent checkpoint, not from the start: every robot's first step is past step 3000
    reports = json.loads((run_dir / "reports.json").read_text())
    assert all(3000 < r["first_step"] <= at for r in reports), [r["first_step"] for r in reports]
    (outage,) = m["launcher_outages"]
    assert outage["held_processes"] == [] and outage["at_step"] > 3000
    # one fsync per record step the team checkpointed after the resume (a few fall within one sync's time)
    resumed_from = min(r["first_step"] for r in reports)
    assert 0.5 * (8000 - resumed_from) / 10 <= m["journal_syncs"] <= (8000 - resumed_from) / 10 + 1, m["journal_syncs"]


def test_a_run_with_a_robot_lost_for_good_is_resumed_and_equals_the_replay(tmp_path):
    """Robot 3 killed under --on-failure drop (out of the team for good, the chain repaired with 2-4, the launcher
    standing in for its samples), then the launcher SIGKILLed: the resume stands in again where its predecessor
    was, and the finished folder equals `swarm simulate` of its scenario.toml (the loss in it), bit for bit."""
    from test_membership_runs import replay_equals_run

    run_dir = tmp_path / "run"
    p = Proc("run", "--viewer", "none", SCENARIO, "--duration", DURATION, "--out", run_dir, "--on-failure", "drop",
             "--fault", "kill:robot-3@1.0")

    def stood_in_past(step):
        try:
            replay = read(run_dir / JOURNAL_NAME)
        except JournalError:
            return False
        own = [msg.Sample.decode(s).step for s in replay.of(Kind.OWN_SAMPLE)]
        return bool(replay.of(Kind.STAND_IN)) and bool(own) and max(own) > step

    wait_until(lambda: stood_in_past(3000), 90, "the launcher to stand in for robot 3 past step 3000")
    os.kill(p.p.pid, signal.SIGKILL)
    p.finish(timeout_s=10)
    m, err = _resume(run_dir)
    assert "7 processes of the run go on, 0 started again" in err, err
    assert [(c["robot"], c["change"]) for c in m["membership"]] == [(3, "lost"), (3, "repaired")], m["membership"]
    assert m["partitions"] == [] and "partition" not in err  # a robot out for good is not cut off
    run = replay_equals_run(tmp_path, run_dir, float(DURATION))
    assert not run["active"][-1, 2] and len(set(run["x"][run["t"] >= 3.0, 2])) == 1  # frozen where it stopped
    assert json.loads((run_dir / "reports.json").read_text())[2]["robot_id"] != 3  # no report of its own


def _cmdline(pid) -> str:
    try:
        return open(f"/proc/{pid}/cmdline", "rb").read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def test_a_reference_and_topology_manager_that_went_on_are_started_again_when_they_die(tmp_path, simulated):
    """The launcher alone SIGKILLed, the run resumed: its reference and topology manager went on (adopted, not the
    new launcher's children). Both SIGKILLed after the resume: once their tokens have been gone --step-timeout +
    ADOPTED_MARGIN_S (the time one cut off would go on by itself), one of each is started here, and the run ends
    equal to simulate, bit for bit, with two restarts in metrics.json (no pid for those that went)."""
    from agents.defaults import ADOPTED_MARGIN_S

    run_dir = tmp_path / "run"
    p = _started_run(run_dir, "--step-timeout", "8")  # the robots wait 2 x 8 s for them, a restart comes after 10
    ns = read(run_dir / JOURNAL_NAME).header["namespace"]
    os.kill(p.p.pid, signal.SIGKILL)
    p.finish(timeout_s=10)
    resumed = Proc("run", "--resume", run_dir, "--json")
    try:
        resumed.wait_for_line("processes of the run go on", timeout_s=60)
        services = [q for q in pids_with(ns) if " swarm topology " in _cmdline(q) or " swarm reference " in _cmdline(q)]
        assert len(services) == 2, [_cmdline(q)[:80] for q in pids_with(ns)]
        for q in services:
            os.kill(q, signal.SIGKILL)
        code, out, err = resumed.finish(timeout_s=180)
    finally:
        resumed.kill_group()
    assert code == 0, err
    m = json.loads(out.strip().splitlines()[-1])
    _assert_bit_for_bit(run_dir, simulated)
    assert sorted(r["process"] for r in m["restarts"]) == ["reference", "topology"], m["restarts"]
    for r in m["restarts"]:
        assert r["pid"] is None and r["new_pid"] is not None and r["cause"] == "gone", r
        assert 8.0 + ADOPTED_MARGIN_S <= r["detected_after_s"] < 8.0 + ADOPTED_MARGIN_S + LOADED_MARGIN_S, r
        assert r["resumed_after_s"] is not None, r
    assert "restart: the topology that went on through the resume is gone" in err, err


def test_resume_refuses_what_it_cannot_resume_in_one_line(tmp_path):
    cases = [(["--resume", tmp_path / "nowhere"], f"error: --resume: {tmp_path / 'nowhere'}: no such folder"),
             (["--resume", tmp_path], f"error: --resume: {tmp_path}: not a run folder of swarm run (no journal.swr)"),
             (["paper-fixed", "--resume", tmp_path], "error: --resume: SCENARIO cannot be given with it (a resumed "
              "run keeps the scenario and options of its folder; only --connect and --json may be)"),
             (["--resume", tmp_path, "--mode", "realtime"], "error: --resume: --mode cannot be given with it")]
    for args, line in cases:
        code, _, err = Proc("run", *args).finish(timeout_s=30)
        assert code == 2 and err.strip().splitlines()[-1].startswith(line), (args, err)


def test_a_run_still_led_by_its_launcher_is_not_resumed(tmp_path):
    run_dir = tmp_path / "run"
    p = Proc("run", "--viewer", "none", SCENARIO, "--duration", "30", "--out", run_dir)
    try:
        wait_until(lambda: journal_step(run_dir) > 100, 90, "the run to start")
        code, _, err = Proc("run", "--resume", run_dir).finish(timeout_s=60)
        assert code == 1 and err.strip().splitlines()[-1].startswith(
            f"error: --resume: {run_dir}: this run is still led by a live launcher"), err
    finally:
        p.kill_group()
