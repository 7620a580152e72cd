"""`swarm standby`: its mirror of the journal held alone (gaps, duplicates, another launcher), the folders and
namespaces it refuses in one line, and, as processes on loopback, two standbys of which the oldest takes over a
killed launcher's run: lockstep equal to simulate, one run result, the takeover in metrics.json. (The launcher's
host cut off for good, across network-namespace hosts: tests/test_hosts.py.)"""

from __future__ import annotations

import json
import os
import secrets
import signal

import numpy as np
import pytest
from conftest import realtime_scenario_file
from procs import Proc, journal_step, wait_until
from test_distributed import LOADED_MARGIN_S, assert_within_realtime_bounds
from test_faults import simulate_to

from agents.defaults import MOVE_GRACE_S, STANDBY_GRACE_S
from agents.launcher.journal import JOURNAL_NAME, Journal
from agents.launcher.standby import Mirror, StandbyError, check_folder, standby_name
from swarm.wire import messages as msg


class FakeLauncher:
    """A launcher's journal file as bytes, answered in stretches of `chunk` bytes."""

    def __init__(self, leader: str, data: bytes, chunk: int = 700):
        self.leader, self.data, self.chunk, self.asked = leader, data, chunk, []

    def fetch(self, offset: int) -> msg.JournalChunk:
        self.asked.append(offset)
        return msg.JournalChunk(offset, self.data[offset:offset + self.chunk], len(self.data), self.leader)

    def live(self, lo: int, hi: int) -> msg.JournalChunk:
        return msg.JournalChunk(lo, self.data[lo:hi], hi, self.leader)


def test_the_mirror_catches_up_fills_gaps_ignores_duplicates_and_follows_a_new_launcher(tmp_path):
    a = FakeLauncher("a", secrets.token_bytes(3000))
    m = Mirror(tmp_path / "journal.swr", lambda offset: source.fetch(offset))
    source = a
    assert m.catch_up() and m.size == 3000 and m.complete
    a.data += secrets.token_bytes(900)
    m.take(a.live(3000, 3300))  # in order
    m.take(a.live(3600, 3900))  # 3300-3600 lost on the way: fetched
    m.take(a.live(3100, 3300))  # a duplicate
    m.close()
    assert (tmp_path / "journal.swr").read_bytes() == a.data and 3300 in a.asked
    b = FakeLauncher("b", a.data[:3500] + secrets.token_bytes(400))  # the new launcher's own file
    m = Mirror(tmp_path / "journal.swr", lambda offset: source.fetch(offset))
    source = a
    m.catch_up()
    source = b
    m.take(b.live(3500, 3900))  # another leader: its file from the start
    m.close()
    assert (tmp_path / "journal.swr").read_bytes() == b.data


def test_a_standby_refuses_a_folder_of_another_run_in_one_line(tmp_path):
    check_folder(tmp_path / "new", "demo")  # new
    (tmp_path / "empty").mkdir()
    check_folder(tmp_path / "empty", "demo")
    other = tmp_path / "other"
    other.mkdir()
    Journal(other / JOURNAL_NAME, {"namespace": "elsewhere"}).close()
    check_folder(other, "elsewhere")  # its own run's mirror: taken up again
    with pytest.raises(StandbyError, match=r"--out: .*other holds another run \(namespace 'elsewhere', not 'demo'\)"):
        check_folder(other, "demo")
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "notes.txt").write_text("x")
    with pytest.raises(StandbyError, match="holds files but no run journal"):
        check_folder(tmp_path / "junk", "demo")


def test_standby_names_sort_oldest_first():
    first = standby_name()
    assert sorted([standby_name(), first])[0] == first


# ---- processes ----------------------------------------------------------------------------------------------------
@pytest.mark.processes
def test_no_run_in_the_namespace_is_one_line(router, tmp_path):
    code, _, err = Proc("standby", "--connect", router, "--namespace", "nobody", "--out", tmp_path / "sb",
                        "--wait", "1").finish(timeout_s=60)
    assert code == 2 and err.strip().splitlines()[-1] == ("error: --namespace: no run in namespace 'nobody' (no "
                                                          "launcher's token on the routers within 1 s, --wait)"), err


@pytest.mark.processes
def test_two_standbys_the_oldest_takes_over_a_killed_launcher_and_equals_simulate(router, tmp_path):
    """The launcher SIGKILLed alone mid-run (its robots, reference and topology manager go on and hold): the
    oldest standby takes the run over from its own mirror within the move grace + its grace (and a margin), the
    run completes in its folder equal to `swarm simulate`, and the other standby, which went on mirroring the new
    launcher, ends when the run does, with no run result of its own."""
    ns = f"sb{secrets.token_hex(3)}"
    run_dir, first_dir, second_dir = tmp_path / "run", tmp_path / "first", tmp_path / "second"
    launcher = Proc("run", "paper-fixed", "--connect", router, "--namespace", ns, "--duration", "8", "--viewer",
                    "none", "--out", run_dir)
    first = Proc("standby", "--connect", router, "--namespace", ns, "--out", first_dir, "--json")
    first.wait_for_line("standing by", timeout_s=60)
    second = Proc("standby", "--connect", router, "--namespace", ns, "--out", second_dir)
    second.wait_for_line("standing by", timeout_s=60)
    try:
        wait_until(lambda: journal_step(run_dir) > 3000, 90, "the run to get past step 3000")
        os.kill(launcher.p.pid, signal.SIGKILL)
        launcher.finish(timeout_s=10)
        code, stdout, err = first.finish(timeout_s=180)
        assert code == 0, err
        code2, _, err2 = second.finish(timeout_s=60)
        assert code2 == 0, err2
    finally:
        for p in (launcher, first, second):
            p.kill_group()
    assert "the run finished under its launcher" in err2 and not (second_dir / "metrics.json").exists()
    sim = simulate_to(tmp_path / "sim", "paper-fixed", "8")
    run = np.load(first_dir / "trajectory.npz")
    for key in ("t", "x", "y", "theta", "ref"):
        assert np.array_equal(run[key], sim[key]), key
    m = json.loads(stdout.strip().splitlines()[-1])
    (outage,) = m["launcher_outages"]
    assert outage["taken_over_by"].startswith("standby ") and outage["held_processes"] == [
        f"robot {r}" for r in range(1, 6)], outage
    # the target: led again at most 3 s beyond the move grace (here: its grace, then the resume itself)
    assert MOVE_GRACE_S + STANDBY_GRACE_S <= outage["takeover_s"] <= MOVE_GRACE_S + 3.0 + LOADED_MARGIN_S, outage
    print(f"takeover: {outage['takeover_s']:.2f} s after the standby saw the launcher's token go")
    assert m["restarts"] == []


def kill_the_launcher_once_past(launcher: Proc, standby: Proc, run_dir, step: int, timeout_s: float = 180):
    """Once the standby stands by and the run is past `step`: SIGKILL the launcher alone; the standby's (exit code,
    stdout, stderr) once it has ended (both killed whatever happens)."""
    try:
        standby.wait_for_line("standing by", timeout_s=60)
        wait_until(lambda: journal_step(run_dir) > step, 90, f"the run to get past step {step}")
        os.kill(launcher.p.pid, signal.SIGKILL)
        launcher.finish(timeout_s=10)
        return standby.finish(timeout_s=timeout_s)
    finally:
        launcher.kill_group()
        standby.kill_group()


@pytest.mark.realtime
@pytest.mark.processes
def test_realtime_a_standby_takes_over_and_the_formation_converges(router, tmp_path):
    """Realtime (the suite's 100 Hz scenario, 30 s): the launcher SIGKILLed at about 10 s; the robots stand still
    while no launcher leads, the standby leads them again, they jump to the wall clock, and the formation
    converges; the outage in metrics.json has the steps held and who took over."""
    ns = f"sb{secrets.token_hex(3)}"
    run_dir, standby_dir = tmp_path / "run", tmp_path / "standby"
    scenario = realtime_scenario_file(tmp_path, 30.0)
    launcher = Proc("run", scenario, "--mode", "realtime", "--connect", router, "--namespace", ns, "--viewer",
                    "none", "--out", run_dir)
    standby = Proc("standby", "--connect", router, "--namespace", ns, "--out", standby_dir, "--json")
    code, stdout, err = kill_the_launcher_once_past(launcher, standby, run_dir, 1000, timeout_s=120)
    assert code == 0, err
    m = json.loads(stdout.strip().splitlines()[-1])
    assert_within_realtime_bounds(m)
    (outage,) = m["launcher_outages"]
    assert outage["taken_over_by"].startswith("standby ") and outage["steps_held"] > 0, outage
