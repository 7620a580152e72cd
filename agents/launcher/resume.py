"""The launcher's resume service: every process of the run asks it where to start (`Resume`) before it joins. A
fresh start before the run begins; after it, the step and state a robot resumes from (its checkpoints), where the
reference restarts, the planner state a restarted topology manager takes back.

The decisions are `answer()`, over the run's collected state; `on_query` answers the launcher's queryable with
them (duck-typed: no zenoh import here). The same process asking twice (its first answer came after its query
timed out) gets the same answer: otherwise a second restart would be counted and its samples taken for an older
incarnation's.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from agents.kinds import ProcessId, RoleKind
from agents.launcher.absent import Absentees
from agents.launcher.collection import Collected
from agents.runtime.receipt import Drops
from swarm.scenarios import Scenario
from swarm.wire import messages as msg
from swarm.wire.messages import Asker
from swarm.wire.spec import MessageError


class Refused(Exception):
    """The question gets an error reply naming why."""


class NotYet(Exception):
    """No answer for now: the asker asks again (a lost robot whose last run is not over)."""


class ResumeService:
    """`is_running(pid)`: another process holds that process's token; `is_child(pid, asker)`: the asker is the
    process this launcher runs as `pid`; `planner_state()`: the newest planner state the launcher holds. A query
    that does not say who asks (its Asker malformed or missing) is counted in `drops` and refused."""

    def __init__(self, scn: Scenario, collected: Collected, *, absent: Absentees | None,
                 is_running: Callable[[ProcessId], bool], is_child: Callable[[ProcessId, Asker | None], bool],
                 planner_state: Callable[[], msg.PlannerState | None], drops: Drops, started: bool = False):
        """`started`: a resumed run has (a process started again gets the journal's checkpoint, not a fresh
        start, before the start token is declared again)."""
        self.scn, self.collected, self.absent, self.drops = scn, collected, absent, drops
        self.is_running, self.is_child, self.planner_state = is_running, is_child, planner_state
        self.lock = threading.Lock()
        self.started = started
        self.leaving: dict[int, int] = {}  # lost robot running once more (lockstep) -> the step it is out from
        self.robot_addresses: dict[int, str] = {}  # where each robot joined from (named if it cannot be reached)
        self._answers: dict[ProcessId, tuple[Asker, bytes]] = {}

    def start(self, declare_start: Callable[[], object]) -> object:
        """The run starts: from now on, answers resume; `declare_start` (the start token) under the same lock."""
        with self.lock:
            self.started = True
            return declare_start()

    def answer(self, pid: ProcessId, asker: Asker | None) -> bytes:
        """The encoded Resume for `pid`, asked by `asker`; raises Refused or NotYet."""
        if pid.is_robot and asker is not None:
            self.robot_addresses[pid.robot_id] = asker.address
        with self.lock:
            earlier = self._answers.get(pid)
            if asker is not None and earlier is not None and earlier[0] == asker:
                return earlier[1]
            payload = self._decide(pid, asker).encode()
            if asker is not None:
                self._answers[pid] = (asker, payload)
            return payload

    def on_query(self, keys, query) -> None:
        """The launcher's resume queryable: the answer, an error reply naming why not, or none for now."""
        with query:
            pid = keys.parse_resume(str(query.key_expr))
            if pid is None:
                self.drops()
                query.reply_err(f"no such process: {query.key_expr}")
                return
            try:
                asker = Asker.decode(query.payload.to_bytes() if query.payload is not None else b"")
            except MessageError as exc:
                self.drops()
                query.reply_err(f"who asks: {exc}")
                return
            try:
                payload = self.answer(pid, asker)
            except Refused as exc:
                query.reply_err(str(exc))
                return
            except NotYet:
                return
            query.reply(str(query.key_expr), payload)

    def _decide(self, pid: ProcessId, asker: Asker | None) -> msg.Resume:
        c, started = self.collected, self.started
        if started and not c.restarts_enabled:
            raise Refused("this run does not restart processes (--on-failure fail)")
        if not pid.is_robot and started and self.is_running(pid):
            if self.is_child(pid, asker):  # its own restart: the token is the last incarnation's, gone a moment later
                raise NotYet
            raise Refused(f"the {pid} is running already (another process holds its token): never two at once")
        if pid.role is RoleKind.REFERENCE:
            return msg.Resume(started, step=c.resume_floor() if started else 0, swarm_step=c.swarm_step())
        if pid.role is not RoleKind.ROBOT:
            return msg.Resume(started, planner=self.planner_state())
        rid = pid.robot_id
        if rid not in self.scn.index_of:
            raise Refused(f"robot {rid} is not a robot of scenario {self.scn.name!r}")
        if rid in self.leaving and not self.is_child(pid, asker):
            raise NotYet  # lost, its last run not over: a new process for it is answered once it is out
        if self.is_running(pid):
            if self.is_child(pid, asker) or (self.absent is not None and rid in self.absent.standing):
                # the launcher's own restart of it, or a robot out for good: the token is its last process's,
                # stopped, and gone a moment later (the one asking asks again)
                raise NotYet
            raise Refused(f"robot {rid} is running already (another process holds its token)")
        if not started:
            return msg.Resume(False)
        out = self.absent is not None and rid in self.absent.standing
        standing = self.absent.rejoining(rid, c.next_incarnation(rid)) if out else None
        if standing is not None:
            # out of the team for good: it may join again (it asks the topology manager next); its stand-in goes
            # on, as this new incarnation, until it joins
            _, _, inc, swarm_step = c.resume(rid, rejoining=True)
            return msg.Resume(True, inc, standing.from_step, list(standing.state), swarm_step, absent=True)
        step, held, inc, swarm_step = c.resume(rid)
        return msg.Resume(True, inc, step, list(held.state), swarm_step, network=held.network,
                          counters=held.counters, links=held.links, link_counts=held.link_counts)

