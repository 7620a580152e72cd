"""One run's collaborators, built once its session is open, in the order they need each other, each given what it
needs by its constructor (none is wired to another afterwards): the run's presence, what it collects (journaled as
it comes), its record, the robots out of the team, the resume service, the failure handling. A resumed run's
journal is replayed into them as they are built.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from agents.defaults import CHECKPOINT_MAX_STEPS
from agents.kinds import JournalSync
from agents.launcher.absent import Absentees
from agents.launcher.collection import Collected
from agents.launcher.config import RunConfig
from agents.launcher.durable import Received, Restored
from agents.launcher.failures import Failures
from agents.launcher.journal import Journal
from agents.launcher.record import RunRecord
from agents.launcher.resume import ResumeService
from agents.runtime.presence import Presence
from agents.runtime.receipt import Drops
from agents.supervision.supervisor import Supervisor
from swarm.wire.keys import Keys


@dataclass(frozen=True)
class RunContext:
    presence: Presence
    collected: Collected
    record: RunRecord
    absent: Absentees
    service: ResumeService
    failures: Failures

    def handlers(self) -> dict:
        """What the launcher subscribes to besides samples and reports, by journal topic (each is journaled)."""
        r = self.record
        return {"partition": r.on_partition, "robot_event": r.on_robot_event, "moved": r.on_moved,
                "dropped": r.on_dropped}


@dataclass(frozen=True)
class Launch:
    """What the launcher gives the run's collaborators: its configuration and keys, its journal, its count of what
    it dropped, its supervisor, and its own parts they call back (`status` for a line to show, `on_step` for each
    sample's step, `is_child`, `planner_state`, `spawn_robot`)."""

    config: RunConfig
    keys: Keys
    journal: Journal
    drops: Drops
    supervisor: Supervisor
    status: Callable[[str], None]
    on_step: Callable[[int], None]
    is_child: Callable
    planner_state: Callable
    spawn_robot: Callable


def build(launch: Launch, session: zenoh.Session, resumed: Restored | None) -> RunContext:
    """The run's collaborators on `session`; a resumed run's journal replayed into them."""
    cfg, keys, scn = launch.config, launch.keys, launch.config.scn
    presence = Presence(session, keys, router_timeout_s=cfg.step_timeout_s)
    collected = Collected(scn, mode=cfg.mode, checkpoints=cfg.keeps_checkpoints, drops=launch.drops,
                          on_step=launch.on_step, journal=launch.journal,
                          sync_at_checkpoints=cfg.journal_sync is JournalSync.CHECKPOINT)
    record = RunRecord(scn, collected, launch.status, launch.drops)
    if resumed is not None:
        collected.replay(resumed.replay.records)
    absent = Absentees(session, keys, scn, mode=cfg.mode, repair=cfg.repair.value, drops=launch.drops,
                       checkpoint_every=lambda k: k % scn.record_every == 0 or k % CHECKPOINT_MAX_STEPS == 0
                       or k == scn.steps,
                       record=lambda payload: collected.take(payload, own=True), journal=launch.journal,
                       plans_until=lambda: getattr(launch.planner_state(), "issued_until", 0))
    if resumed is not None:  # the stand-ins its predecessor had, going on where they were
        absent.restore(resumed.replay.records, resumed.planner_state.changes if resumed.planner_state else [])
    service = ResumeService(scn, collected, absent=absent, is_running=lambda pid: keys.token(pid) in presence.alive,
                            is_child=launch.is_child, planner_state=launch.planner_state, drops=launch.drops,
                            started=resumed is not None)
    if resumed is not None:
        service.leaving.update(resumed.leaving)
    failures = Failures(cfg, keys, supervisor=launch.supervisor, collected=collected, service=service,
                        absent=absent, journal=launch.journal, spawn_robot=launch.spawn_robot, status=launch.status,
                        restarts=resumed.restarts if resumed is not None else ())
    ctx = RunContext(presence, collected, record, absent, service, failures)
    if resumed is not None:
        handlers = ctx.handlers()
        for topic, payload in resumed.events:
            handlers[topic](Received(payload))
    return ctx
