"""Robots out of the team for good: lost (`--on-failure drop`), or, with `--external-agents`, not there when the
run starts (a robot whose scenario schedule brings it in later). The launcher takes care of them, so that the
rest of the swarm sees nothing unusual.

A lost robot leaves the team from a step every robot switches at, as for any membership change:

* lockstep: the first step not yet handed out to any robot (the topology manager's rule for every change). Until
  then the team still counts on the robot's messages, so the launcher starts its process once more (a restart:
  it resumes exactly, agents.supervision.supervisor); its plan takes it out at that step, and it stays frozen where it left
  for the rest of the run. The run stays exactly `swarm simulate` of the scenario recorded in the run folder;
* realtime: the current wall-clock step and a margin, LOSS_LEAD_S (every robot is told before it gets
  there; meanwhile its neighbours hold its last message). The launcher stands in for its samples, frozen at the
  newest state its neighbours heard.

A robot not there when its schedule makes it active counts as lost from that step. A robot that comes back
(`swarm agent` started against the running swarm) asks the launcher where it stands, then the manager to join;
the stand-in ends where it joins.
"""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass

import zenoh

from agents.defaults import ACTIVATION_LOOKAHEAD_STEPS, DROP_ASK_S, LOSS_LEAD_S
from agents.kinds import Mode
from agents.launcher.journal import Kind
from agents.robot.sensing import track_range, tracks
from agents.runtime.errors import NoAnswer, Refused
from agents.runtime.receipt import Drops
from agents.runtime.waits import ask, newest_heard
from swarm.law import N_EXCHANGED, RHO1, RHO2, THETA, ZHAT3, X, Y, rest_of
from swarm.scenarios import Scenario
from swarm.wire import messages as msg
from swarm.wire.keys import Keys


class DropRefused(RuntimeError):
    """The topology manager would not take the robot out (no informed robot left, a graph left cut)."""


@dataclass
class StandIn:
    robot_id: int
    from_step: int  # the launcher publishes its samples from here
    state: list[float]  # frozen
    incarnation: int
    until: int | None = None  # where it joins again
    next_step: int = 0  # the next checkpoint step to publish


class Absentees:
    def __init__(self, session: zenoh.Session, keys: Keys, scn: Scenario, *, mode: str, repair: str,
                 checkpoint_every, record, drops: Drops, journal=None, plans_until=lambda: 0):
        self.drops = drops  # the launcher's count of what it dropped
        self.journal = journal  # each stand-in begun goes to it (a resumed launcher stands in again: restore)
        self.plans_until = plans_until  # () -> the step plans were handed out up to (a robot joins again only after)
        # with [safety] (or [communication]), a robot out of the team is an obstacle where it stopped: its pose on
        # its cell, so that no robot waits for its step messages
        self.cell_size = track_range(scn.safety, scn.limits.v_max, scn.communication) if tracks(scn) else None
        self.session, self.keys, self.scn, self.mode, self.repair = session, keys, scn, mode, repair
        self.checkpoint_every = checkpoint_every  # step -> is a checkpoint step
        self.record = record  # the launcher's own record of a sample (bytes): a stand-in goes in there directly
        self.standing: dict[int, StandIn] = {}
        self.lock = threading.Lock()  # the stand-ins: the launcher's loop and its callbacks (resume, planner state)
        self._taken_out: set[int] = set()
        self.start_wall_s: float | None = None

    # ---- a robot lost --------------------------------------------------------------------------------------
    def lose(self, robot_id: int, *, active: bool, checkpoint: tuple[int, list[float]], incarnation: int,
             run_until_out) -> msg.MemberAck:
        """Take `robot_id` out of the team for good. `active`: whether its newest sample had it in the team;
        `checkpoint`: its newest checkpoint (step, state); `run_until_out()` starts its process once more
        (lockstep). Returns the topology manager's answer. Raises DropRefused."""
        if self.mode == Mode.LOCKSTEP:
            answer = self._ask_drop(robot_id, None)
            run_until_out()
            return answer
        newest = newest_heard(self.session, self.keys, robot_id, self.drops) if active else None
        state = newest.full_state() if newest is not None else checkpoint[1]
        now_step = int((time.time() - self.start_wall_s) / self.scn.dt)
        answer = self._ask_drop(robot_id, now_step + int(round(LOSS_LEAD_S / self.scn.dt)))
        self.stand_in(robot_id, checkpoint[0] + 1, state, incarnation)
        return answer

    def take_out_if_due(self, swarm_step: int) -> list[msg.MemberAck]:
        """Absent robots whose schedule brings them into the team soon: lost from that step (they never came)."""
        out = []
        for rid, s in list(self.standing.items()):
            if s.until is not None or rid in self._taken_out:
                continue
            nxt = self._next_activation(rid, s.from_step)
            if nxt is not None and swarm_step + ACTIVATION_LOOKAHEAD_STEPS >= nxt:
                out.append(self._ask_drop(rid, nxt))
                self._taken_out.add(rid)
        return out

    def _next_activation(self, robot_id: int, after: int) -> int | None:
        j = self.scn.index_of[robot_id]
        starts = [a for a, _ in self.scn.membership.intervals[j] if a >= after]
        return min(starts) if starts else None

    def _ask_drop(self, robot_id: int, first: int | None) -> msg.MemberAck:
        key = self.keys.topology_membership
        try:
            return ask(self.session, key, msg.MemberAck.decode, timeout_s=DROP_ASK_S, drops=self.drops,
                       payload=msg.MembershipRequest(drop=robot_id, from_step=first, repair=self.repair).encode(),
                       refuses=True, accept=lambda a: a.robot == robot_id and a.change == "lost")
        except Refused as exc:
            raise DropRefused(exc.text) from None
        except NoAnswer as exc:
            raise DropRefused(f"no topology manager answered on {key}{exc.note()}") from None

    # ---- standing in ------------------------------------------------------------------------------------------
    def stand_in(self, robot_id: int, from_step: int, state: list[float], incarnation: int) -> None:
        with self.lock:
            s = self.standing[robot_id] = StandIn(robot_id, from_step, list(state), incarnation, next_step=from_step)
            self._journal(s)

    def _journal(self, s: StandIn) -> None:
        if self.journal is not None:
            self.journal.append_json(Kind.STAND_IN, [s.robot_id, s.from_step, s.state, s.incarnation])

    def rejoining(self, robot_id: int, incarnation: int) -> StandIn | None:
        """A robot out of the team asks to come back: its stand-in goes on as its new incarnation until it
        joins; None if it is not out of the team for good."""
        with self.lock:
            s = self.standing.get(robot_id)
            if s is None or s.until is not None:
                return None
            s.incarnation = incarnation
            self._journal(s)
            return s

    def joined(self, robot_id: int, step: int) -> None:
        """It is back from `step` (its own process publishes from there); a join before its stand-in began is an
        earlier stay out of the team's (a robot lost again after it came back)."""
        with self.lock:
            s = self.standing.get(robot_id)
            if s is not None and s.until is None and step >= s.from_step:
                s.until = step

    def restore(self, records, changes) -> None:
        """A resumed launcher stands in again as its predecessor did: the stand-ins of the journal's `records`,
        each going on after the last sample of it the journal holds, and the planner's membership `changes`
        (step, robot, kind, ...) since: who has joined again, who was taken out already."""
        own_steps: dict[int, list[int]] = {}
        with self.lock:
            for kind, payload in records:
                if kind is Kind.STAND_IN:
                    rid, from_step, state, incarnation = json.loads(payload)
                    self.standing[rid] = StandIn(rid, from_step, state, incarnation, next_step=from_step)
                elif kind is Kind.OWN_SAMPLE:
                    s = msg.Sample.decode(payload)
                    own_steps.setdefault(s.robot_id, []).append(s.step)
            for s in self.standing.values():
                done = [k for k in own_steps.get(s.robot_id, ()) if k >= s.from_step]
                s.next_step = max(done) + 1 if done else s.from_step
        for step, rid, kind, *_ in changes:
            if kind == "joined":
                self.joined(rid, step)
            elif kind == "lost" and rid in self.standing:
                self._taken_out.add(rid)

    def publish_up_to(self, step: int) -> None:
        """Samples of every absent robot, at its checkpoint steps up to `step` (taken under the lock, recorded and
        published after it: recording takes the launcher's own lock, which its resume answer holds while it
        takes this one)."""
        due = []
        with self.lock:
            for s in self.standing.values():
                end = min(step, self.scn.steps, s.until if s.until is not None else self.scn.steps)
                while s.next_step <= end:
                    if self.checkpoint_every(s.next_step) and s.next_step != s.until:
                        due.append((s.robot_id, s.next_step, s.state, s.incarnation))
                    s.next_step += 1
        for robot_id, k, state, incarnation in due:
            self._publish(robot_id, k, state, incarnation, False)
        if self.cell_size is not None:
            self._publish_obstacles()

    def _publish_obstacles(self) -> None:
        """Each absent robot's frozen pose on the key of its cell, for the steps it is out for as far as plans were
        handed out (it can join again only after), for the others' safety filters (agents.robot.sensing)."""
        with self.lock:
            out = [(s.robot_id, s.from_step, s.until if s.until is not None else self.plans_until(), s.state)
                   for s in self.standing.values()]
        for rid, first, until, state in out:
            if until <= first:
                continue
            cell = (math.floor(state[X] / self.cell_size), math.floor(state[Y] / self.cell_size))
            payload = msg.RobotState.pack(rid, first, state[:N_EXCHANGED], (state[X], state[Y], state[THETA]),
                                          state[ZHAT3], (state[RHO1], state[RHO2]), None, (first, until))
            self.session.put(self.keys.pose_cell(*cell, rid), payload)

    def _publish(self, robot_id: int, step: int, state: list[float], incarnation: int, active: bool) -> None:
        """Into the launcher's record at once (published and received back, it could come in after the robot
        asked to join again and be taken for a dead incarnation's), and out for observers."""
        payload = msg.Sample.pack(robot_id, step, (state[X], state[Y], state[THETA]), (0.0, 0.0),
                                  rest_of(state), incarnation, active, False)
        self.record(payload)
        self.session.put(self.keys.robot_sample(robot_id), payload, congestion_control=zenoh.CongestionControl.BLOCK)
