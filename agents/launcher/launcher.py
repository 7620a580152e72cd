"""`swarm run`: start a distributed swarm, supervise it, collect the run (the orchestration; its parts are the
modules beside this one).

Without `connect` (the default), the run has its own router, a process of its own (`swarm router --for-run`) on a
free loopback port with multicast scouting off, so that it outlives this process; the launcher starts it, the
topology manager, the reference and one `swarm agent` process per robot, joins the router as a client, waits for
all of them on liveliness, gives the start signal, records every robot's samples (`collection`), and gives the
done signal once it has them all. With `connect` (one router, or several of a mesh in order of preference), it
joins routers that are there already (and with `external_agents`, waits for robots started elsewhere).

It supervises what it started (agents.supervision): a child that exits with an error, is killed or hangs is
started again with the same role and id and resumes where the run stands (`resume`), or is taken out of the team,
or ends the run with one error line naming it, as the failure policy says (`policy`). Ctrl-C or SIGTERM stops
every child within a couple of seconds.

Everything it learns goes to the run folder's journal as it comes (`journal`, `durable`). If it dies, the
others hold (no new step) for --launcher-grace, and `swarm run --resume RUN_DIR` starts a launcher that replays
the journal, starts again the processes that are not there, and completes the run.
"""

from __future__ import annotations

import os
import secrets
import socket
import threading
import time
from functools import partial

import zenoh

from agents.defaults import (
    CONNECT_TIMEOUT_S,
    EXIT_WAIT_S,
    HOLE_CHECK_S,
    JOIN_POLL_S,
    MOVE_GRACE_S,
    SAMPLES_GRACE_S,
    START_LEAD_S,
    SUPERVISE_POLL_S,
    VIEWER_EXIT_WAIT_S,
    VIEWER_JOIN_S,
)
from agents.kinds import LAUNCHER, REFERENCE, ROUTER, TOPOLOGY, VIEWER, Mode, ProcessId
from agents.launcher.adopted import AdoptedServices
from agents.launcher.children import FORK_PLAN, Commands
from agents.launcher.config import RunConfig
from agents.launcher.context import Launch, RunContext, build
from agents.launcher.durable import (
    Received,
    Restored,
    fetch_missed,
    header_of,
    journaled,
    router_answers,
)
from agents.launcher.failures import LaunchError
from agents.launcher.journal import JOURNAL_NAME, Journal, Kind
from agents.launcher.link import RouterLink, RouterLost
from agents.launcher.mirror import JournalMirror
from agents.launcher.resumption import Resumption
from agents.runtime.moves import watch_moves
from agents.runtime.presence import Presence
from agents.runtime.receipt import Drops, decoded
from agents.supervision.supervisor import Child, Supervisor
from swarm.law import initial_state
from swarm.planner import TopologyPlanner
from swarm.scenarios import scenario_to_toml
from swarm.simulator import Trajectory
from swarm.wire import messages as msg
from swarm.wire.keys import Keys
from swarm.wire.messages import Asker


class Launcher:
    """One run of `config`. `progress(step)` is told the slowest robot's step as the run goes; `status(line)`
    every line worth a person's attention (joins, restarts, losses, partitions, warnings)."""

    def __init__(self, config: RunConfig, *, progress=None, status=None, resumed: Restored | None = None):
        self.config = cfg = config
        self.scn, self.mode = cfg.scn, cfg.mode
        self.keys = Keys(cfg.namespace or f"run-{secrets.token_hex(4)}")
        self.progress = progress
        self.status = status or (lambda line: None)
        self.keep_serving = cfg.serves_after
        self.finished = False  # the run went to its end (a kept viewer then serves it)
        self.final_scenario = cfg.scn  # what happened (membership and graph changes), once the run is over
        self.membership: list[dict] = []
        # robot-side processes do no linear algebra: one BLAS thread saves a third of their start-up CPU
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", **cfg.extra_env}
        moving = MOVE_GRACE_S if cfg.connect and "," in cfg.connect else 0.0  # several routers: children may move
        self.supervisor = Supervisor(cfg.work_dir / "logs", env, label=self.keys.ns, move_grace_s=moving,
                                     fork=FORK_PLAN)
        self.endpoint = ""  # the router every child joins, once chosen (run)
        self._commands: Commands | None = None  # their command lines, once the endpoint is known
        self._link: RouterLink | None = None  # this process's own router link, once its session is open
        self._launched = 0.0  # perf_counter at run()'s start
        self.startup_s = 0.0  # from then to the start signal
        self.drops = Drops()  # what the launcher itself dropped: malformed or foreign messages and queries
        self.resumed = resumed  # a run resumed from its folder (swarm run --resume): what its journal held
        self.resumption = None if resumed is None else Resumption(resumed, cfg, self.keys)
        self.planner_state: msg.PlannerState | None = resumed.planner_state if resumed is not None else None
        self._planner_lock = threading.Lock()
        self._fault_lock = threading.Lock()
        self._pending_faults = list(cfg.faults)
        self._observer_gone = False
        self.journal: Journal | None = None  # opened first thing in run()
        self.ctx: RunContext | None = None  # the run's collaborators, built once its session is open
        self.adopted: set[int] = set()  # robots of a resumed run that went on by themselves (watched by token)
        self.adopted_services: AdoptedServices | None = None  # and its reference, topology manager (started again)
        self.outages: list[dict] = list(resumed.outages) if resumed is not None else []

    @property
    def started(self) -> bool:
        return self.ctx is not None and self.ctx.service.started

    @property
    def restarts(self) -> list[msg.Restart]:
        return self.ctx.failures.restarts if self.ctx is not None else []

    @property
    def reports(self) -> list[dict]:
        """Each robot's report (reports.json), once the run is over."""
        return self.ctx.record.reports if self.ctx is not None else []

    # ---- processes ----------------------------------------------------------------------------------------
    def _start_children(self) -> None:
        self._spawn_service(TOPOLOGY)
        self._spawn_service(REFERENCE)
        if not self.config.external_agents:
            for rid in self.scn.robot_ids:
                self._spawn_robot(rid)
        if self.config.viewer is not None:
            self.supervisor.spawn(VIEWER, self._commands.viewer(), self.keys.token(VIEWER), observer=True)

    def _spawn_service(self, ident: ProcessId) -> Child:
        """The topology manager or the reference, here."""
        command = (self._commands.topology(self.config.work_dir / "scenario.toml") if ident == TOPOLOGY
                   else self._commands.reference())
        return self.supervisor.spawn(ident, command, self.keys.token(ident))

    def _spawn_robot(self, rid: int) -> Child:
        """A robot process here (also for a robot started elsewhere that is gone: it runs until the team lets it
        go)."""
        pid = ProcessId.robot(rid)
        return self.supervisor.spawn(pid, self._commands.robot(rid), self.keys.token(pid))

    def _watch_observer(self) -> None:
        c = self.supervisor.children.get(VIEWER)
        if c is not None and not self._observer_gone and c.proc.poll() is not None:
            self._observer_gone = True
            self.status(f"warning: the viewer (pid {c.proc.pid}) exited with code {c.proc.returncode}; the run goes on")

    def stop_children(self) -> None:
        """All of them; a kept web viewer (--keep-serving) only if the run did not finish (it serves a finished one)."""
        self.supervisor.stop_all(keep=[VIEWER] if self.keep_serving and self.finished else [])

    def serve_finished_run(self) -> None:
        """--keep-serving: the viewer goes on serving the run's recording; wait for it until Ctrl-C (or its end),
        then stop it."""
        c = self.supervisor.children.get(VIEWER)
        try:
            if c is not None and c.proc.poll() is None:
                c.proc.wait()
        except KeyboardInterrupt:
            pass
        finally:
            self.supervisor.stop_all()

    # ---- faults and failures ------------------------------------------------------------------------------
    def _fire_faults(self, step: int) -> None:
        """From the sample callback: send each injected fault whose time the swarm has reached."""
        if not self._pending_faults:
            return
        with self._fault_lock:
            due = [f for f in self._pending_faults if step * self.scn.dt >= f.at_s - 1e-9]
            self._pending_faults = [f for f in self._pending_faults if f not in due]
        for f in due:
            self.supervisor.signal(f.process, f.signal)

    # ---- what the children ask and tell the launcher -------------------------------------------------------
    def _is_child(self, ident: ProcessId, asker: Asker | None) -> bool:
        """Whether `asker` is the process this launcher runs as `ident`."""
        child = self.supervisor.children.get(ident)
        return (asker is not None and child is not None and asker.host == socket.gethostname()
                and child.proc.pid == asker.pid)

    def _on_planner_state(self, sample: zenoh.Sample) -> None:
        state = decoded(msg.PlannerState.decode, sample.payload.to_bytes(), self.drops)
        if state is None:
            return
        with self._planner_lock:
            old = self.planner_state
            if old is None or state.rank() >= old.rank():
                if state != old:
                    self.journal.append(Kind.PLANNER, sample.payload.to_bytes())
                self.planner_state = state
                for step, rid, kind, _ in state.changes:
                    if kind == "joined":
                        self.ctx.absent.joined(rid, step)

    # ---- the run ------------------------------------------------------------------------------------------
    def run(self) -> tuple[Trajectory, float, dict]:
        from swarm.wire.transport import JoinError, free_loopback_endpoint, open_client

        cfg = self.config
        self._launched = time.perf_counter()
        cfg.work_dir.mkdir(parents=True, exist_ok=True)
        (cfg.work_dir / "scenario.toml").write_text(scenario_to_toml(self.scn), encoding="utf-8")  # the topology's
        own_router = not cfg.connect
        if self.resumption is not None:
            self.endpoint = self.resumption.endpoint
        else:
            self.endpoint = cfg.connect or free_loopback_endpoint("tls" if cfg.secure else "tcp")
        self._commands = Commands(cfg, self.endpoint, self.keys.ns)
        try:
            self.journal = self._open_journal(own_router)
            if own_router and (self.resumed is None or not router_answers(self.endpoint, cfg)):
                # the run's own router, a process of its own: it outlives this launcher, and the others hold on it
                self.supervisor.spawn(ROUTER, self._commands.router(), None)
            if self.resumed is None:
                # children first: forking is cheaper before this process has zenoh's threads and memory, and they
                # import while the router opens (their connect retries until it is up)
                self._start_children()
            own = str(cfg.secure / "launcher.json5") if cfg.secure else cfg.zenoh_config
            try:
                session = open_client(self.endpoint, connect_timeout_ms=int(CONNECT_TIMEOUT_S * 1000),
                                      config_file=own)
            except JoinError as exc:
                raise LaunchError(f"--connect: {exc}" if cfg.connect else f"the run's router: {exc}") from None
            with session:
                start_rest = lambda: None  # noqa: E731
                if self.resumption is not None:  # who goes on, asked first thing
                    start_rest = partial(self._start_missing, self.resumption.who_goes_on(session, self.endpoint))
                return self._run_in(session, start_rest)
        except RouterLost as exc:
            raise LaunchError(str(exc)) from None
        finally:
            self.stop_children()
            if self.journal is not None:
                self.journal.flush()  # closed by finish(), once the folder is written

    def _open_journal(self, own_router: bool) -> Journal:
        """The run folder's journal: a new one with the run's configuration, or the resumed one."""
        path = self.config.work_dir / JOURNAL_NAME
        if self.resumption is not None:
            return self.resumption.journal(path)
        return Journal(path, header_of(self.config, namespace=self.keys.ns, endpoint=self.endpoint,
                                       own_router=own_router))

    def _build(self, session: zenoh.Session) -> RunContext:
        launch = Launch(self.config, self.keys, self.journal, self.drops, self.supervisor, self.status,
                        on_step=self._fire_faults, is_child=self._is_child, planner_state=lambda: self.planner_state,
                        spawn_robot=self._spawn_robot)
        return build(launch, session, self.resumed)

    def _start_missing(self, alive: set[str]) -> None:
        """A resumed run: what is not there is started here (agents.launcher.resumption); the others go on."""
        self.adopted, self.adopted_services = self.resumption.start_missing(
            alive, self.ctx, self.supervisor, spawn_service=self._spawn_service, spawn_robot=self._spawn_robot,
            status=self.status)

    def _run_in(self, session: zenoh.Session, start_children) -> tuple[Trajectory, float, dict]:
        """The run's phases in order: declare what the children ask of the launcher, start them, wait for them
        to join (and for the viewer, briefly), start, supervise until everything is collected, finish."""
        keys = self.keys
        ctx = self.ctx = self._build(session)
        collected, presence = ctx.collected, ctx.presence
        # plain callbacks run on a Python thread of their own: a callback on zenoh's network thread would hold up
        # the session whenever it waits for the GIL
        handlers = {t: journaled(self.journal, t, h) for t, h in ctx.handlers().items()}
        decls = [
            session.declare_queryable(keys.all_resume, partial(ctx.service.on_query, keys)),
            session.declare_subscriber(keys.topology_state, self._on_planner_state),
            session.declare_subscriber(keys.topology_partition, handlers["partition"]),
            session.declare_subscriber(keys.all_samples, collected.on_sample),
            session.declare_subscriber(keys.all_reports, collected.on_report),
            session.declare_subscriber(keys.robot_event("*"), handlers["robot_event"]),
            session.declare_subscriber(keys.all_moved, handlers["moved"]),
            session.declare_subscriber(keys.all_dropped, handlers["dropped"]),
            watch_moves(session, LAUNCHER, lambda m: handlers["moved"](Received(m.encode()))),
        ]
        mirror = JournalMirror(session, keys, self.journal, self.drops)  # for the standbys, if any come
        start_children()
        launcher_token = session.liveliness().declare_token(keys.launcher_token(False))
        self._link = RouterLink(session, self.endpoint, self.config.step_timeout_s)
        self._await_joins(session, presence)
        start_token = self._begin(session, presence)
        started = time.perf_counter()
        self.startup_s = started - self._launched
        self._supervise_until_collected(session, presence)
        wall = time.perf_counter() - started
        ctx.failures.resolve_restarts(time.monotonic())
        self._record_what_happened()
        self._watch_observer()
        done_token = session.liveliness().declare_token(keys.alive("done"))
        self._await_exits(presence)
        mirror.close()
        del decls, launcher_token, start_token, done_token
        figures = ctx.record.figures(mode=self.mode, restarts=self.restarts, membership=self.membership,
                                     startup_s=self.startup_s, endpoint=self.endpoint, namespace=keys.ns,
                                     start_wall_s=ctx.absent.start_wall_s, outages=self.outages)
        result = collected.trajectory(self.final_scenario), wall, figures
        self.finished = True
        return result

    def finish(self) -> None:
        """The run folder is written: the journal says so (a resume of it is refused)."""
        if self.journal is not None:
            self.journal.append_json(Kind.FINISHED, {"at": time.time()})
            self.journal.sync()
            self.journal.close()

    def _await_joins(self, session: zenoh.Session, presence: Presence) -> None:
        """Every process the start needs (robots started elsewhere that the schedule brings in later need not be
        there), supervised meanwhile; then the viewer, an observer, for at most VIEWER_JOIN_S so that the
        recording has the start (it never holds up the run)."""
        keys, scn = self.keys, self.scn
        at_start = scn.membership.active_at(0)
        waited_for = [r for r, a in zip(scn.robot_ids, at_start) if (a or not self.config.external_agents)
                      and not self.ctx.collected.is_excused(r)]  # a resumed run's robots out for good
        wanted = {keys.token(TOPOLOGY), keys.token(REFERENCE)} | {keys.token(ProcessId.robot(r)) for r in waited_for}
        timeout_s = self.config.join_timeout
        deadline = time.monotonic() + timeout_s
        while True:
            with presence.cond:
                missing = wanted - presence.alive
                if not missing:
                    break
                presence.cond.wait(JOIN_POLL_S)
            self._supervise(session, presence)
            if time.monotonic() > deadline:
                names = sorted(keys.alive_name(k) for k in missing)
                raise LaunchError(f"timed out after {timeout_s:g} s waiting for {', '.join(names[:10])}"
                                  f"{' ...' if len(names) > 10 else ''} to join")
        if self.config.viewer is not None:
            viewer = self.supervisor.children[VIEWER]
            token = keys.token(VIEWER)
            joined = presence.wait_until(lambda alive: token in alive or viewer.proc.poll() is not None,
                                         VIEWER_JOIN_S) and token in presence.alive
            if not joined:
                self.status(f"warning: the viewer did not join within {VIEWER_JOIN_S:g} s; starting without it")
        self.status(f"{len(wanted)} processes joined {time.perf_counter() - self._launched:.2f} s after launch; "
                    f"running {scn.name} ({self.mode.value}, {len(scn.robots)} robots, namespace {keys.ns})")

    def _begin(self, session: zenoh.Session, presence: Presence):
        """The start: robots started elsewhere that are not there yet are stood in for (out of the team until
        they come), then the start token, declared under the resume service's lock. A resumed run declares the
        start token it had, and records the outage."""
        keys, scn = self.keys, self.scn
        if self.resumption is not None:
            return self.resumption.begin(self.ctx, session, self.journal, self.outages)
        self.ctx.absent.start_wall_s = time.time() + (START_LEAD_S if self.mode == Mode.REALTIME else 0.0)
        if self.config.external_agents:
            with presence.cond:
                missing = [r for r in scn.robot_ids if keys.token(ProcessId.robot(r)) not in presence.alive]
            initial = initial_state(*scn.initial_poses, scn.gains)
            for rid in missing:
                self.ctx.absent.stand_in(rid, 0, initial[:, scn.index_of[rid]].tolist(), 0)
                self.ctx.collected.excuse(rid)
        token_key = keys.start_token(self.mode.value, self.ctx.absent.start_wall_s)
        self.journal.append_json(Kind.START, [self.mode.value, self.ctx.absent.start_wall_s])
        self.journal.flush()
        return self.ctx.service.start(lambda: session.liveliness().declare_token(token_key))

    def _supervise_until_collected(self, session: zenoh.Session, presence: Presence) -> None:
        """The run itself, from the launcher's side: a supervision tick every SUPERVISE_POLL_S until every sample
        and report is in (the data arrives by callback)."""
        collected, scn = self.ctx.collected, self.scn
        all_reported_at = None
        next_hole_check = time.monotonic() + HOLE_CHECK_S
        while not collected.complete():
            with presence.cond:
                presence.cond.wait(SUPERVISE_POLL_S)  # ok-sleep: supervision poll; data arrives by callback
            reported = collected.reported()
            for rid in reported:
                child = self.supervisor.children.get(ProcessId.robot(rid))
                if child is not None:
                    child.finished = True
            if len(reported) == len(scn.robots):
                # every robot has finished: its samples were sent before its report, so they are due now
                all_reported_at = all_reported_at or time.monotonic()
                if time.monotonic() - all_reported_at > SAMPLES_GRACE_S:
                    raise LaunchError(f"samples never arrived from {collected.missing_summary()} (the robots "
                                      f"finished {SAMPLES_GRACE_S:g} s ago)")
            self._supervise(session, presence, reported)
            self.ctx.failures.keep_the_team(session)
            if time.monotonic() > next_hole_check:
                fetch_missed(session, self.keys, self.ctx.collected, margin_steps=2 * self.scn.record_every)
                next_hole_check = time.monotonic() + HOLE_CHECK_S
            if self.progress is not None:
                self.progress(max(0, collected.slowest_step()))

    def _await_exits(self, presence: Presence) -> None:
        """After the done signal: each child gets EXIT_WAIT_S to exit by itself (the viewer longer; a kept web
        viewer does not exit, it has logged and flushed everything once its token is gone; the run's router is
        stopped with the rest: it would wait for this launcher to go)."""
        for c in self.supervisor.children.values():
            if c.ident == ROUTER:
                continue
            if c.ident == VIEWER and self.keep_serving:
                if not presence.wait_until(lambda alive, c=c: self.keys.token(VIEWER) not in alive
                                           or c.proc.poll() is not None, VIEWER_EXIT_WAIT_S):
                    self.status(f"warning: the viewer did not finish within {VIEWER_EXIT_WAIT_S:g} s; it may lack "
                                "the end of the run")
                continue
            try:
                c.proc.wait(timeout=VIEWER_EXIT_WAIT_S if c.observer else EXIT_WAIT_S)
            except Exception:
                pass
        if self.resumption is not None:
            self.resumption.await_exits(presence)

    def _record_what_happened(self) -> None:
        """The run as it happened: the scenario with its membership and graph changes (swarm simulate replays
        it), and the membership changes for metrics.json."""
        if self.planner_state is None:
            return
        planner = TopologyPlanner(self.scn)
        planner.restore(self.planner_state.as_dict())
        self.final_scenario = planner.as_scenario()
        self.membership = planner.membership_records()

    def _supervise(self, session: zenoh.Session, presence: Presence, reported: set[int] = frozenset()) -> None:
        """One look at everything that can fail: this launcher's router link, its children, remote robots."""
        now = time.monotonic()
        self._link.check(now)
        with presence.cond:
            alive = set(presence.alive)
            gone = set(presence.gone)
        for failure in self.supervisor.failures(alive, now, self._link.ok_since):
            self.ctx.failures.handle(failure, now, session)
        if self.adopted_services is not None:
            for ident, gone_s in self.adopted_services.due(alive, now, self._link.ok_since):
                self.ctx.failures.replace_adopted(ident, gone_s, partial(self._spawn_service, ident), now, session)
        self.ctx.failures.resolve_restarts(now)
        self._watch_observer()
        if (self.config.external_agents or self.adopted) and self.started:
            self.ctx.failures.watch_remote_robots(alive, gone, reported, now, link_up=self._link.ok_since is not None,
                                              endpoint=self.endpoint)
        self.journal.flush()  # what came in since the last tick survives this process from now on
