"""What a resumed launcher (`swarm run --resume`, or a standby's takeover) does differently from a new one, in the
order the run meets it: the endpoint and the journal it had, who goes on (and the refusal of a run still led), the
processes started again here (the rest adopted: agents.launcher.adopted), the start signal it had with the outage
recorded, and the wait for the processes that went on, which are not its children, to end."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import zenoh

from agents.defaults import EXIT_WAIT_S
from agents.kinds import REFERENCE, ROUTER, TOPOLOGY, ProcessId
from agents.launcher.adopted import AdoptedServices
from agents.launcher.config import RunConfig
from agents.launcher.durable import Restored, live_tokens, outage
from agents.launcher.failures import LaunchError
from agents.launcher.journal import Journal, Kind
from agents.runtime.presence import Presence
from swarm.wire.keys import Keys

SERVICES = (TOPOLOGY, REFERENCE)


class Resumption:
    def __init__(self, restored: Restored, config: RunConfig, keys: Keys):
        self.restored, self.config, self.keys = restored, config, keys

    @property
    def endpoint(self) -> str:
        """Where the run's processes joined (or the endpoints a takeover joins)."""
        return self.restored.replay.header["endpoint"]

    def journal(self, path: Path) -> Journal:
        """The run folder's journal, its torn tail cut off (its records are replayed into the run's collaborators
        as they are built: agents.launcher.context)."""
        replay = self.restored.replay
        return Journal(path, truncate_at=replay.good_bytes if replay.torn else None)

    def who_goes_on(self, session: zenoh.Session, endpoint: str) -> set[str]:
        """The run's live tokens, asked first thing (see live_tokens; a standby's: those its subscriber held);
        LaunchError if a launcher still leads the run."""
        takeover = self.restored.takeover
        alive = set(takeover.alive) if takeover is not None else live_tokens(session, self.keys)
        if any(self.keys.parse_launcher(k) is not None for k in alive):
            raise LaunchError(f"--resume: {self.config.work_dir}: this run is still led by a live launcher (its "
                              f"token is on the router at {endpoint}): stop it first, or let it finish")
        return alive

    def start_missing(self, alive: set[str], ctx, supervisor, *, spawn_service: Callable, spawn_robot: Callable,
                      status: Callable[[str], None]) -> tuple[set[int], AdoptedServices]:
        """The processes of the run that are not there (the whole machine was lost, or they ended meanwhile),
        started here: they resume from the journal's checkpoints; the others go on. Returns the robots that went
        on and the services that did (watched: started here once gone)."""
        keys, scn = self.keys, self.config.scn
        for service in SERVICES:
            if keys.token(service) not in alive:
                spawn_service(service)
        services = AdoptedServices(keys, [s for s in SERVICES if keys.token(s) in alive],
                                   step_timeout_s=self.config.step_timeout_s)
        leaving = ctx.service.leaving
        if not self.config.external_agents:
            for rid in scn.robot_ids:
                if keys.token(ProcessId.robot(rid)) not in alive and not ctx.collected.is_excused(rid):
                    spawn_robot(rid).leaving = rid in leaving
        adopted = {r for r in scn.robot_ids if keys.token(ProcessId.robot(r)) in alive}
        for rid in adopted & set(leaving):  # lost, its last run going on: it ends by itself, frozen out of the
            del leaving[rid]  # team to the end, and reports (not stood in for)
        status(f"resuming {self.config.work_dir}: {len(alive)} processes of the run go on, "
               f"{len(supervisor.children) - (ROUTER in supervisor.children)} started again")
        return adopted, services

    def begin(self, ctx, session: zenoh.Session, journal: Journal, outages: list[dict]):
        """The start token the run had, declared again (under the resume service's lock), and the outage this
        resume ends, recorded."""
        mode, ctx.absent.start_wall_s = self.restored.start
        outages.append(outage(self.restored, ctx.absent.start_wall_s, ctx.collected.team_step()))
        journal.append_json(Kind.OUTAGE, outages[-1])
        return ctx.service.start(lambda: session.liveliness().declare_token(
            self.keys.start_token(mode, ctx.absent.start_wall_s)))

    def await_exits(self, presence: Presence) -> None:
        """The processes that went on are not this launcher's children: they end by themselves."""
        def supervised(key: str) -> bool:
            process = self.keys.token_process(key)
            return process is not None and process.supervised

        presence.wait_until(lambda alive: not any(map(supervised, alive)), EXIT_WAIT_S)


__all__ = ["Resumption"]
