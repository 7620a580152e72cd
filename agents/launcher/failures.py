"""The launcher's failure handling: what it does, as the failure policy says, about a child that failed (restart
it, take a robot out of the team, end the run), about a robot started elsewhere whose token is gone, and about
the team as robots leave it (stand-ins, a robot the schedule brings in that never came). Its records: `restarts`.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import zenoh

from agents.kinds import Mode, OnFailure, ProcessId
from agents.launcher.absent import Absentees, DropRefused
from agents.launcher.collection import Collected
from agents.launcher.config import RunConfig
from agents.launcher.journal import Kind
from agents.launcher.policy import Action, FailurePolicy, failure_text
from agents.launcher.resume import ResumeService
from agents.supervision.supervisor import Child, Failure, SupervisionError, Supervisor
from swarm.wire import messages as msg
from swarm.wire.keys import Keys


class LaunchError(RuntimeError):
    """The distributed run failed; the message names the process and what happened."""


class Failures:
    """`spawn_robot(rid)` starts a robot process here; `absent` takes robots out of the team; each restart record,
    as it stands, goes to `journal`; `restarts`: those of the run so far (a resumed run's, from its journal)."""

    def __init__(self, config: RunConfig, keys: Keys, *, supervisor: Supervisor, collected: Collected,
                 service: ResumeService, absent: Absentees, journal, spawn_robot: Callable[[int], Child],
                 status: Callable[[str], None], restarts: list[msg.Restart] = ()):
        self.config, self.keys = config, keys
        self.scn, self.mode = config.scn, config.mode
        self.policy = FailurePolicy(config.on_failure, config.max_restarts, config.when_exhausted)
        self.supervisor, self.collected, self.service = supervisor, collected, service
        self.spawn_robot, self.status = spawn_robot, status
        self.absent, self.journal = absent, journal
        self.restarts: list[msg.Restart] = list(restarts)
        self._restarted_at: dict[int, float] = {}  # index in self.restarts -> when, until resumed
        self._remote_gone: dict[int, float] = {}  # remote robot -> since when its token is gone

    def _add(self, record: msg.Restart) -> None:
        self.restarts.append(record)
        self._journal_restart(len(self.restarts) - 1)

    def _journal_restart(self, i: int) -> None:
        self.journal.append_json(Kind.RESTART, [i, self.restarts[i].as_record()])

    def at_step(self, ident: ProcessId) -> int:
        """A robot: its newest checkpoint (where it resumes from at the latest); others: how far the swarm got."""
        if ident.is_robot:
            return max(0, self.collected.newest_step(ident.robot_id))
        return max(0, self.collected.swarm_step())

    def handle(self, failure: Failure, now: float, session: zenoh.Session) -> None:
        c = failure.child
        why = failure_text(failure.cause, c.proc.returncode)
        record = msg.Restart(process=c.ident, pid=c.proc.pid, new_pid=None, cause=failure.cause,
                             at_step=self.at_step(c.ident), detected_after_s=now - failure.symptom_at,
                             resumed_after_s=None)
        action = self.policy.for_child(is_robot=c.ident.is_robot, restarts=c.restarts, leaving=c.leaving)
        if action is Action.LOSE:
            self.lose(c.ident.robot_id, f"{c.name} (pid {c.proc.pid}) {why}", record, child=c, session=session)
        elif action is Action.FAIL:
            self._add(record)
            if failure.cause == "hung":
                c.proc.kill()
            tail = c.tail()
            raise LaunchError(f"{c.name} (pid {c.proc.pid}) {why}{self.policy.limit_note(c.restarts)}"
                              + (f": {tail}" if tail else ""))
        else:
            self.restart(c, record, now, session)

    def restart(self, c: Child, record: msg.Restart, now: float, session: zenoh.Session) -> None:
        if c.ident.is_robot:  # resumed once its new incarnation reports a step past where it had got
            self.collected.watch_resume(c.ident.robot_id, record.at_step)
        try:
            new_pid = self.supervisor.restart(c)
        except SupervisionError as exc:
            raise LaunchError(str(exc)) from None
        record = dataclasses.replace(record, new_pid=new_pid)
        self._add(record)
        self._restarted_at[len(self.restarts) - 1] = now
        session.put(self.keys.supervisor_event, record.encode())
        self.status(f"restart: {c.name} (pid {record.pid} -> {new_pid}) {record.cause} at step {record.at_step}, "
                    f"detected after {record.detected_after_s:.2f} s ({c.restarts} of {self.config.max_restarts})")

    def replace_adopted(self, ident: ProcessId, gone_s: float, start: Callable[[], Child], now: float,
                        session: zenoh.Session) -> None:
        """A reference or topology manager that went on through a resume, its token gone `gone_s`: one is started
        here (`start`), and recorded as a restart (no pid for the one that went: this launcher never knew it)."""
        child = start()
        record = msg.Restart(process=ident, pid=None, new_pid=child.proc.pid, cause="gone", at_step=self.at_step(ident),
                             detected_after_s=gone_s, resumed_after_s=None)
        self._add(record)
        self._restarted_at[len(self.restarts) - 1] = now
        session.put(self.keys.supervisor_event, record.encode())
        self.status(f"restart: the {ident} that went on through the resume is gone (its token for {gone_s:.1f} s); "
                    f"started again here (pid {child.proc.pid}) at step {record.at_step}")

    def lose(self, rid: int, why: str, record: msg.Restart | None, *, child: Child | None = None,
              session=None) -> None:
        """A robot gone for good: out of the team (agents.launcher.absent). In lockstep it runs once more until it
        is out (its own process restarted, or, for a robot started elsewhere, one started here); in realtime it is
        out from a moment later and the launcher stands in for its samples."""
        active, checkpoint, incarnation = self.collected.standing_of(rid)

        def run_until_out() -> None:
            local = child if child is not None else self.spawn_robot(rid)
            local.leaving = True
            if child is not None:
                self.restart(child, record, time.monotonic(), session)

        if self.mode != Mode.LOCKSTEP:
            if child is not None:
                child.dropped = True
                if child.proc.poll() is None:
                    child.proc.kill()
            if record is not None:
                self._add(record)
            self.collected.excuse(rid)
        try:
            answer = self.absent.lose(rid, active=active, checkpoint=checkpoint, incarnation=incarnation,
                                      run_until_out=run_until_out)
        except DropRefused as exc:
            raise LaunchError(f"{why}; it cannot be taken out of the team: {exc}") from None
        if self.mode == Mode.LOCKSTEP and answer.from_step < self.scn.steps:
            self.service.leaving[rid] = answer.from_step
            self.journal.append_json(Kind.LEAVING, [rid, answer.from_step])
        edges = answer.edges_added or []
        repaired = f"; repaired with {', '.join(f'{a}-{b}' for a, b, *_ in edges)}" if edges else ""
        self.status(f"lost: {why}; out of the team from step {answer.from_step}{repaired}")

    def resolve_restarts(self, now: float) -> None:
        """Fill in resumed_after_s: a robot works again once its new incarnation has a sample past the step it
        had got to; the reference and the topology manager once their token is back."""
        for i, at in list(self._restarted_at.items()):
            r = self.restarts[i]
            ident = r.process
            seen = (self.collected.resumed_at(ident.robot_id) if ident.is_robot
                    else now if self.supervisor.children[ident].token_seen else None)
            if seen is not None:
                self.restarts[i] = dataclasses.replace(r, resumed_after_s=max(0.0, seen - at))
                self._journal_restart(i)
                del self._restarted_at[i]

    def keep_the_team(self, session: zenoh.Session) -> None:
        """Each supervision tick: the team's progress for robots out of it, a lost robot that has run until it
        is out (it is stopped, and stood in for), the absent robots' samples, and an absent robot that its
        schedule is about to bring in (it never came: lost from then)."""
        for rid, out_from in list(self.service.leaving.items()):
            out = self.collected.take_out_if_gone(rid, out_from)
            if out is not None:
                step, state, incarnation = out
                child = self.supervisor.children[ProcessId.robot(rid)]
                child.dropped = True
                child.proc.terminate()
                self.absent.stand_in(rid, step + 1, state, incarnation)
                del self.service.leaving[rid]
        team = self.collected.team_step()
        session.put(self.keys.supervisor_progress, msg.TeamProgress(team).encode())
        try:
            for answer in self.absent.take_out_if_due(team):
                self.status(f"lost: robot {answer.robot} never came; out of the team from step "
                            f"{answer.from_step}")
        except DropRefused as exc:
            raise LaunchError(f"a robot the schedule brings in never came and cannot be taken out: {exc}") from None
        self.absent.publish_up_to(self.collected.swarm_step() + 2 * self.scn.record_every)

    def watch_remote_robots(self, alive, gone, reported, now, *, link_up: bool, endpoint: str) -> None:
        """Robots started elsewhere cannot be restarted from here: one whose token is gone must come back by
        itself (a restart on its host, a link that returns) within --step-timeout, or the run ends."""
        timeout_s = self.config.step_timeout_s
        for rid in self.scn.robot_ids:
            key = self.keys.token(ProcessId.robot(rid))
            if self.collected.is_excused(rid) or self._runs_here(rid):
                continue
            if key in alive or rid in reported or key not in gone or not link_up:
                self._remote_gone.pop(rid, None)
                continue
            since = self._remote_gone.setdefault(rid, now)
            action = self.policy.for_remote(gone_for_s=now - since, step_timeout_s=timeout_s)
            if action is Action.LOSE:
                self._remote_gone.pop(rid, None)
                fail_at_once = self.config.on_failure == OnFailure.FAIL
                extra = "" if fail_at_once else f" and did not come back within {timeout_s:g} s"
                self.lose(rid, f"robot {rid} left the swarm{extra}", None)
            elif action is Action.FAIL and self.config.on_failure == OnFailure.FAIL:
                raise LaunchError(f"robot {rid} left the swarm before the end of the run (its liveliness token "
                                  f"disappeared at about step {self.collected.newest_step(rid)})")
            elif action is Action.FAIL:
                raise LaunchError(self.unreachable_line(endpoint))

    def _runs_here(self, rid: int) -> bool:
        """A robot process this launcher started and supervises (not one started elsewhere, or by a launcher
        before it)."""
        c = self.supervisor.children.get(ProcessId.robot(rid))
        return c is not None and not c.dropped and not c.leaving and not self.config.external_agents

    def unreachable_line(self, endpoint: str) -> str:
        """The robots started elsewhere that cannot be reached, with where they joined from."""
        gone = sorted(self._remote_gone)
        hosts: dict[str, list[int]] = {}
        for rid in gone:
            hosts.setdefault(self.service.robot_addresses.get(rid) or "an unknown host", []).append(rid)
        where = "; ".join(f"{addr} (robot{'s' if len(ids) > 1 else ''} {', '.join(map(str, ids))})"
                          for addr, ids in hosts.items())
        return (f"robot{'s' if len(gone) > 1 else ''} {', '.join(map(str, gone))} could not be reached for "
                f"{self.config.step_timeout_s:g} s (--step-timeout), from the router at {endpoint}: joined "
                f"from {where}")
