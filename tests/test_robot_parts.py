"""The robot's parts held alone, with no zenoh session: its stores, its plan over a fetch the test answers, both
step syncs over stores the test fills, and the process skeleton's signal handling. Each runs in milliseconds (the
last in a Python start)."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import msgpack
import pytest

from agents.robot.inbox import Inbox, NeighbourStore, ReferenceStore, TeamProgress
from agents.robot.plan import Plan, PlanRefused
from agents.robot.sync import Inputs, Lockstep, Realtime
from agents.runtime.errors import RunAborted
from agents.runtime.receipt import Drops
from swarm.law import N_EXCHANGED, ZETA1, ZHAT1, ZHAT2
from swarm.planner import Epoch
from swarm.wire import messages as msg

# ---- helpers -------------------------------------------------------------------------------------------------------


def state(rid: int, step: int, zhat1: float = 0.0) -> bytes:
    """A neighbour's step message: zeta1 = its step, zhat2 = its id, zhat1 as given (rows of swarm.law)."""
    exchanged = [0.0] * N_EXCHANGED
    exchanged[ZETA1], exchanged[ZHAT1], exchanged[ZHAT2] = float(step), zhat1, float(rid)
    return msg.RobotState(rid, step, exchanged, [0.0, 0.0, 0.0], 0.5, [2.0, 2.0]).encode()


def reference(step: int) -> bytes:
    return msg.ReferenceBatch(step, [[0.0, 0.0, 0.1 * step]], [[1.0, 0.2]], [0.0]).encode()


class FakeManager:
    """A topology manager the test answers by hand: `asked` lists the from-steps; `reply(i, answer)` answers
    request i (epochs, or PlanRefused) and ends it."""

    def __init__(self):
        self.asked: list[int] = []
        self.pending: list[tuple] = []

    def ask(self, from_step, answer, done):
        self.asked.append(from_step)
        self.pending.append((answer, done))

    def reply(self, i: int, answer=None) -> None:
        give, done = self.pending[i]
        if answer is not None:
            give(answer)
        done()


def epochs(*spans, neighbours=((2, 1.0),)):
    return [Epoch(a, b, tuple(neighbours)) for a, b in spans]


def answering(plan_for):
    """An `ask` that answers at once, on another thread (as zenoh's callbacks come), with plan_for(from_step)."""
    def ask(from_step, answer, done):
        def later():
            answer(plan_for(from_step))
            done()
        threading.Thread(target=later).start()
    return ask


def inputs(*, informed=False, pulls=None, check=lambda: 0.0, give_up_s=5.0):
    inbox = Inbox()
    nb = NeighbourStore(inbox, Drops())
    ref = ReferenceStore(inbox, Drops()) if informed else None
    pulled = pulls if pulls is not None else []
    return Inputs(inbox, nb, ref, lambda i, lo, hi: pulled.append((i, lo, hi)),
                  lambda lo, hi: pulled.append(("ref", lo, hi)), check, give_up_s)


# ---- stores --------------------------------------------------------------------------------------------------------


def test_a_neighbour_store_drops_malformed_and_foreign_messages_and_counts_them():
    drops = Drops()
    nb = NeighbourStore(Inbox(), drops)
    nb.offer(b"\x00garbage", sender=2)
    nb.offer(state(3, 0), sender=2)  # robot 3's message on robot 2's key
    nb.offer(state(2, 0), sender=2)
    assert drops.count == 2
    assert nb.complete(0, [2]) and nb.missing(0, [2, 3]) == [3]
    assert nb.newest_payload(2) == state(2, 0)


def test_a_neighbour_store_keeps_runs_of_steps_heard_and_ignores_steps_below_its_floor():
    nb = NeighbourStore(Inbox(), Drops())
    nb.start_at(1)
    for k in (0, 1, 2, 5):
        nb.offer(state(2, k), sender=2)
    assert nb.received() == {"2": [[0, 2], [5, 5]]}
    assert nb.held() == 3 and not nb.complete(0, [2])  # step 0 is below the floor
    nb.forget(2)
    assert nb.newest_payload(2) is None


def test_the_reference_store_holds_the_newest_earlier_step_in_realtime():
    drops = Drops()
    ref = ReferenceStore(Inbox(), drops)
    ref.offer(reference(3))
    ref.offer(b"junk")
    assert drops.count == 1
    assert ref.at(2) is None
    assert ref.at(5).step == 3  # zero-order hold
    assert ref.take(3).step == 3 and not ref.has(3) and ref.held() == 0


def test_team_progress_waits_for_a_step_and_gives_up_naming_it():
    drops = Drops()
    progress = TeamProgress(drops)
    progress.offer(msgpack.packb({"v": 1, "t": "progress", "k": "7"}))  # malformed: counted, not taken
    threading.Timer(0.05, progress.offer, [msg.TeamProgress(7).encode()]).start()
    progress.wait_for(7, 5.0, lambda: 0.0)
    with pytest.raises(RunAborted, match="the team did not reach step 9 within 0.1 s"):
        progress.wait_for(9, 0.1, lambda: 0.0)
    assert drops.count == 1


# ---- the plan ------------------------------------------------------------------------------------------------------


def test_a_plan_fetches_from_its_start_and_knows_its_epochs():
    plan = Plan(answering(lambda k: epochs((k, 3000))), steps=3000, timeout_s=5.0)
    plan.fetch(0)
    assert plan.until == 3000
    assert plan.epoch_at(10).neighbours == ((2, 1.0),)
    with pytest.raises(RunAborted, match="no topology plan covers step 3000"):
        plan.epoch_at(3000)


def test_a_plan_prefetches_ahead_of_need_without_blocking_the_step():
    mgr = FakeManager()
    plan = Plan(mgr.ask, steps=5000, timeout_s=5.0)
    mgr_thread = threading.Timer(0.02, mgr.reply, [0, epochs((0, 1000))])
    mgr_thread.start()
    plan.fetch(0)
    assert plan.ensure(100) is False and mgr.asked == [0]  # far from the end: nothing asked
    plan.ensure(500)  # PREFETCH_STEPS (500) before the end: the next part is asked, not awaited
    assert mgr.asked == [0, 1000]
    assert plan.until == 1000
    mgr.reply(1, epochs((1000, 2000), neighbours=((3, 0.5),)))
    assert plan.ensure(501) is True  # merged at the next look
    assert plan.until == 2000 and plan.epoch_at(1500).neighbours == ((3, 0.5),)


def test_a_plan_answer_that_never_comes_is_asked_again_then_given_up_on():
    mgr = FakeManager()
    plan = Plan(mgr.ask, steps=5000, timeout_s=0.3)
    threading.Timer(0.05, mgr.reply, [0]).start()  # ended unanswered: asked again
    with pytest.raises(RunAborted, match="no plan from the topology manager for step 0 within 0.3 s"):
        plan.fetch(0)
    assert mgr.asked[:2] == [0, 0]


def test_a_refused_plan_ends_the_run_with_the_managers_words():
    plan = Plan(answering(lambda k: PlanRefused("topology manager refused the plan: no such robot")), steps=10,
                timeout_s=5.0)
    with pytest.raises(RunAborted, match="no such robot"):
        plan.fetch(0)


def test_a_change_arriving_mid_plan_cuts_the_epoch_it_reaches_into():
    plan = Plan(answering(lambda k: epochs((0, 2000)) if k == 0 else epochs((k, 2000), neighbours=((4, 1.0),))),
                steps=2000, timeout_s=5.0)
    plan.fetch(0)
    plan.revise(700)
    plan.revise(900)
    revised = plan.take_revision()
    assert revised == 700 and plan.take_revision() is None  # the earliest, once
    plan.fetch(revised)
    assert plan.epoch_at(699).neighbours == ((2, 1.0),)
    assert plan.epoch_at(700).neighbours == ((4, 1.0),)
    assert [(e.start, e.end) for e in plan.epochs] == [(0, 700), (700, 2000)]


def test_the_wanted_neighbours_look_ahead_to_a_coming_switch():
    plan = Plan(answering(lambda k: [Epoch(0, 1000, ((2, 1.0),)), Epoch(1000, 3000, ((3, 1.0),))]), steps=3000,
                timeout_s=5.0)
    plan.fetch(0)
    assert plan.wanted(0) == ({2}, 800)  # robot 3 is subscribed LOOKAHEAD_STEPS (200) before the switch
    assert plan.wanted(800) == ({2, 3}, 1000)
    assert plan.wanted(1000) == ({3}, 3000)


# ---- lockstep ------------------------------------------------------------------------------------------------------


def lockstep(inp, catch_up_until=0):
    return Lockstep(inp, catch_up_until=catch_up_until, keep_sent=300, idle_lag_steps=20,
                    wait_team=lambda step: None)


def test_lockstep_waits_for_every_step_k_input_and_consumes_it():
    inp = inputs(informed=True)
    sync = lockstep(inp)
    inp.neighbours.offer(state(2, 0), sender=2)
    threading.Timer(0.05, inp.neighbours.offer, [state(3, 0)], {"sender": 3}).start()
    threading.Timer(0.08, inp.reference.offer, [reference(0)]).start()
    values, ref = sync.gather(0, [3, 2])
    assert [v[ZHAT2] for v in values] == [3.0, 2.0]  # in the order asked (the law's neighbour-sum order)
    assert ref.step == 0
    assert inp.neighbours.held() == 0 and not inp.reference.has(0)
    inp.neighbours.offer(state(2, 0), sender=2)  # a late duplicate of a consumed step is not kept
    assert inp.neighbours.held() == 0 and inp.neighbours.missing(0, [2]) == [2]


def test_lockstep_fetches_a_missing_message_again_from_its_sender():
    pulls = []
    inp = inputs(pulls=pulls)
    sync = lockstep(inp)

    def pull(i, lo, hi):
        pulls.append((i, lo, hi))
        inp.neighbours.offer(state(i, lo), sender=i)

    inp.pull_neighbour = pull
    values, _ = sync.gather(4, [2])
    assert pulls == [(2, 4, 5)] and sync.pulls == 1
    assert values[0][ZETA1] == 4.0


def test_lockstep_catching_up_fetches_the_whole_replay_at_once():
    pulls = []
    inp = inputs(pulls=pulls)
    sync = lockstep(inp, catch_up_until=50)

    def pull(i, lo, hi):
        pulls.append((i, lo, hi))
        for k in range(lo, hi):
            inp.neighbours.offer(state(i, k), sender=i)

    inp.pull_neighbour = pull
    for k in range(10, 13):
        sync.gather(k, [2])
    assert pulls == [(2, 10, 51)]  # once, up to the catch-up step, not once per step


def test_lockstep_gives_up_naming_who_is_missing():
    inp = inputs(informed=True, give_up_s=0.3)
    inp.neighbours.offer(state(2, 0), sender=2)
    with pytest.raises(RunAborted, match="no step-0 message from robot 3 and the reference within 0.3 s"):
        lockstep(inp).gather(0, [2, 3])


def test_lockstep_a_joiners_seed_leaves_the_step_for_its_own_gather():
    inp = inputs()
    sync = lockstep(inp)
    inp.neighbours.offer(state(2, 0), sender=2)
    assert sync.seed_values(0, [2])[0][ZHAT2] == 2.0
    assert sync.gather(0, [2])[0][0][ZHAT2] == 2.0


# ---- realtime ------------------------------------------------------------------------------------------------------


class Clock:
    """A wall clock the test moves: `sleep` advances it."""

    def __init__(self, t: float):
        self.t = t

    def __call__(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += s


def realtime(inp, clock, *, dt=0.01, window=0.5, resumed=False):
    return Realtime(inp, start_wall_s=1000.0, dt=dt, receive_window=window, resumed=resumed, clock=clock,
                    sleep=clock.sleep)


def test_realtime_sleeps_to_the_tick_and_counts_late_steps():
    clock = Clock(1000.0)
    sync = realtime(inputs(), clock)
    sync.before(3, 0.0)
    assert clock.t == pytest.approx(1000.03)
    sync.after(3)
    assert sync.late_steps == 0
    clock.t = 1000.05
    sync.after(3)
    assert sync.late_steps == 1


def test_realtime_holds_a_late_neighbours_newest_message_shifting_its_zhat1():
    clock = Clock(1000.1)  # step 10's tick, with no receive window: what is in by the tick is used
    inp = inputs()
    sync = realtime(inp, clock, window=0.0)
    inp.neighbours.offer(state(2, 7, zhat1=1.0), sender=2)
    for k in range(7, 11):
        sync.own_history[k] = 0.1 * k  # this robot's own zhat1 moved by 0.3 since step 7
    values, ref = sync.gather(10, [2], own_zhat1=1.0)
    assert ref is None
    assert values[0][ZETA1] == 7.0  # step 7's message, held
    assert values[0][ZHAT1] == pytest.approx(1.0 + (1.0 - 0.7))
    assert sum(sync.age_hist) == 1 and sync.age_hist[int(3 * 0.01 / 1e-4)] == 1  # 3 steps = 30 ms old


def test_realtime_uses_step_k_when_it_is_in_and_ages_it_zero():
    clock = Clock(1000.1)
    inp = inputs()
    sync = realtime(inp, clock)
    inp.neighbours.offer(state(2, 10, zhat1=5.0), sender=2)
    values, _ = sync.gather(10, [2], own_zhat1=0.0)
    assert values[0][ZHAT1] == 5.0 and sync.age_hist[0] == 1


def test_realtime_waits_within_the_receive_window_for_a_fresh_message():
    inp = inputs()
    sync = Realtime(inp, start_wall_s=time.time(), dt=0.2, receive_window=0.9)
    inp.neighbours.offer(state(2, 0), sender=2)
    threading.Timer(0.05, inp.neighbours.offer, [state(2, 1)], {"sender": 2}).start()
    values, _ = sync.gather(1, [2], own_zhat1=0.0)
    assert values[0][ZETA1] == 1.0  # came within the window: used fresh, not held


def test_realtime_blocks_for_a_neighbour_never_heard_then_gives_up_naming_it():
    clock = Clock(1000.5)  # half a second past step 0's tick
    inp = inputs(give_up_s=0.1)
    with pytest.raises(RunAborted, match=r"nothing from robot 4 within 0.1 s \(step 0\)"):
        realtime(inp, clock).gather(0, [4], own_zhat1=0.0)




def test_realtime_a_restart_far_behind_its_tick_jumps_to_the_wall_clock_but_never_ahead_of_its_team():
    clock = Clock(1000.0 + 12.345)  # step 1234's tick has passed; the robot resumes from step 200
    inp = inputs()
    sync = realtime(inp, clock, resumed=True)
    assert sync.behind(200) == 1234
    inp.neighbours.offer(state(2, 1234), sender=2)
    assert sync.rejoined(1234, [2], after=200) == 1234 and sync.own_history == {}
    clock.t += 0.05  # the jump's own work took 5 steps, and the neighbour kept up
    inp.neighbours.offer(state(2, 1238), sender=2)
    assert sync.rejoined(1234, [2], after=200) == 1239
    clock.t += 3.0  # the neighbour is 3 s behind the wall clock (a machine too slow for the rate)
    assert sync.rejoined(1234, [2], after=200) == 1239  # it rejoins where its team is, not ahead of it
    assert sync.rejoined(1234, [], after=200) == int(round((clock.t - 1000.0) / 0.01))  # alone: the wall clock


def test_realtime_a_freeze_jumps_but_a_robot_falling_behind_step_by_step_keeps_stepping():
    clock = Clock(1000.0)
    sync = realtime(inputs(), clock)  # dt = 10 ms
    assert sync.behind(0) is None  # on time
    for k in range(300):  # each step takes 11 ms: 0.3 s behind after 300 steps, no step paused
        sync.before(k, 0.0)
        clock.t += 0.011
        sync.after(k)
        assert sync.behind(k + 1) is None  # caught up step by step, as on a machine too slow for the rate
    sync.before(300, 0.0)
    clock.t += 0.2  # a stall of 0.2 s: caught up step by step too
    assert sync.behind(301) is None
    sync.sleep(0.6)  # then a freeze of 0.6 s, in its sleep to the next tick or in its work
    assert sync.behind(302) == int(round((clock.t - 1000.0) / 0.01))


def test_a_restart_a_step_behind_rejoins_at_once_but_a_fresh_start_a_step_late_catches_up():
    clock = Clock(1000.0 + 0.055)  # step 5's tick has passed
    assert realtime(inputs(), clock, resumed=True).behind(3) == 5  # the run went on without it
    assert realtime(inputs(), clock).behind(3) is None  # the start itself: caught up step by step


def test_lockstep_never_jumps():
    assert lockstep(inputs()).behind(10**6) is None


def test_a_thawed_robot_seeds_from_messages_of_its_tick_not_from_what_it_held_before():
    inp = inputs()
    sync = Realtime(inp, start_wall_s=time.time(), dt=0.01, receive_window=0.5)
    inp.neighbours.offer(state(2, 5, zhat1=1.0), sender=2)  # held from before the freeze
    threading.Timer(0.05, inp.neighbours.offer, [state(2, 90, zhat1=4.0)], {"sender": 2}).start()
    assert sync.seed_values(90, [2], fresh=True)[0][ZHAT1] == 4.0
    assert sync.seed_values(95, [2], fresh=False)[0][ZHAT1] == 4.0  # a joiner takes the newest at once


def test_realtime_does_not_wait_for_a_step_its_neighbour_has_gone_past():
    """A robot behind its neighbours (restarted, or slow) would wait a whole window every step for a message
    that was sent before it listened: it steps at once instead, and so catches up."""
    inp = inputs()
    clock = Clock(1003.0)  # at step 3's tick, with a window of 0.9 of a step still to run
    sync = realtime(inp, clock, dt=1.0, window=0.9)
    inp.neighbours.offer(state(2, 9, zhat1=1.0), sender=2)
    waits = []
    def wait(timeout=None, until=None):  # a wait that lets the test's clock run (so that a regression ends)
        waits.append(timeout)
        clock.sleep(timeout or 0.05)

    inp.inbox.wait = wait
    values, _ = sync.gather(3, [2], own_zhat1=0.0)
    assert waits == []  # it did not wait at all
    assert values[0][ZETA1] == 9.0


# ---- the process skeleton's signals ------------------------------------------------------------------------------

CLEANUP_UNDER_A_SECOND_SIGNAL = """
import os, signal, sys
from agents.runtime.process import install_signal_handlers
install_signal_handlers()
first, then = (getattr(signal, name) for name in sys.argv[1:3])
try:
    os.kill(os.getpid(), first)  # Ctrl-C to the run's process group, or the launcher's SIGTERM
except KeyboardInterrupt:
    print("interrupted", flush=True)
finally:
    os.kill(os.getpid(), then)  # the launcher's stop arriving while this process cleans up, or Ctrl-C again
    print("cleaned up", flush=True)  # a ROS 2 robot's zero Twist
"""


def _signalled(first: str, then: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", CLEANUP_UNDER_A_SECOND_SIGNAL, first, then], capture_output=True,
                          text=True, timeout=30)


@pytest.mark.parametrize("first", ["SIGINT", "SIGTERM"])
def test_the_first_stop_signal_interrupts_and_a_sigterm_after_it_does_not_cut_the_cleanup_short(first):
    done = _signalled(first, "SIGTERM")
    assert done.returncode == 0 and done.stdout.split() == ["interrupted", "cleaned", "up"], done


def test_a_second_ctrl_c_interrupts_the_cleanup():
    done = _signalled("SIGINT", "SIGINT")
    assert done.stdout.split() == ["interrupted"] and "KeyboardInterrupt" in done.stderr, done
