"""Supervision of a swarm's processes (the launcher's part): the children, started, watched (exit, kill, hang),
restarted with the same role and id. Their checkpoints are in `checkpoints`, injected faults in `faults`, the
fork server's launcher side in `forking`.

The model is an Erlang/OTP supervisor: the launcher owns its children, restarts a dead one with the same identity
and escalates (ends the run with one error line) past `max_restarts`. A child's state lives where it survives the
child: a robot's complete state reaches the launcher at every checkpoint step (in its samples), the topology
manager's planner state on every change; the reference has none (its table is a function of the scenario).
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

from agents.defaults import HANG_GRACE_S, KILL_WAIT_S, LINK_GRACE_S, TERMINATE_GRACE_S
from agents.kinds import ProcessId
from agents.supervision.forking import ForkedProcess, ForkPlan, ForkServer, ForkServerError, become_subreaper


class SupervisionError(RuntimeError):
    """A child could not be handled (it outlived its SIGKILL): the message names it, on one line."""

# ---- children --------------------------------------------------------------------------------------------------------


@dataclass
class Child:
    """One supervised process (or the viewer, an observer that is watched but never restarted)."""

    ident: ProcessId
    command: list[str]
    log_path: Path
    token: str | None  # its liveliness token: gone while the process lives = hung
    observer: bool = False
    env: dict = field(default_factory=dict)
    proc: subprocess.Popen | ForkedProcess | None = None
    restarts: int = 0
    finished: bool = False  # a robot that has sent its report may exit (0) at the end
    dropped: bool = False  # lost for good (--on-failure drop, realtime): no longer watched
    leaving: bool = False  # lost, running once more until the team lets it go (lockstep)
    token_seen: bool = False  # its token appeared since this incarnation started
    token_lost_at: float | None = None
    fault_at: float | None = None  # when an injected fault hit this incarnation
    dead: list[subprocess.Popen | ForkedProcess] = field(default_factory=list)  # earlier incarnations, reaped at the end

    def start(self, forkserver: ForkServer | None = None) -> None:
        """Start (again) its command: forked by `forkserver` if it is given and can, else by exec."""
        with open(self.log_path, "ab") as log:
            if self.restarts:
                log.write(f"--- restart {self.restarts} ---\n".encode())
                log.flush()
            self.proc = None
            if forkserver is not None and ForkServer.can_start(self.command):
                try:
                    self.proc = forkserver.spawn(self.command, self.log_path)
                except ForkServerError as exc:  # started the usual way instead
                    log.write(f"({exc}: started by exec)\n".encode())
                    log.flush()
            if self.proc is None:
                self.proc = subprocess.Popen(self.command, stdout=log, stderr=subprocess.STDOUT,
                                             stdin=subprocess.DEVNULL, env=self.env)
        self.token_seen, self.token_lost_at, self.fault_at, self.finished = False, None, None, False

    @property
    def name(self) -> str:
        """Its name in messages and error lines: "robot 3", "reference", "topology", "viewer"."""
        return str(self.ident)

    def tail(self, lines: int = 5) -> str:
        try:
            text = self.log_path.read_text(encoding="utf-8", errors="replace").strip().splitlines()
        except OSError:
            return ""
        return " | ".join(text[-lines:])


@dataclass(frozen=True)
class Failure:
    child: Child
    cause: str  # "killed by signal 9", "exited with 1", "hung"
    symptom_at: float  # monotonic time of the injected fault, or of the first sign of it


class Supervisor:
    """Starts children, tells which have failed, restarts them."""

    def __init__(self, log_dir: Path, env: dict, label: str = "", move_grace_s: float = 0.0,
                 fork: ForkPlan | None = None):
        """`move_grace_s`: with several routers, a child's token may be gone this long more before it counts as
        hung (it moves to another router: MOVE_GRACE_S). `fork`: what a fork server runs for the children it can
        start (None: every child by exec)."""
        self.log_dir, self.env, self.label, self.move_grace_s = log_dir, env, label, move_grace_s
        self.children: dict[ProcessId, Child] = {}
        self.forkserver: ForkServer | None = None
        self.fork_plan = fork
        self._fork = fork is not None and env.get("SWARM_FORKSERVER", "1") != "0" and become_subreaper()

    def spawn(self, ident: ProcessId, command: list[str], token: str | None, observer: bool = False) -> Child:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        if self._fork and self.forkserver is None and ForkServer.can_start(command):
            try:
                self.forkserver = ForkServer(self.env, self.fork_plan, self.label)
            except (OSError, ForkServerError):
                self._fork = False
        c = Child(ident, command, self.log_dir / f"{ident.slug}.log", token, observer, self.env)
        c.start(self.forkserver)
        self.children[ident] = c
        return c

    def failures(self, alive: set[str], now: float, link_ok_since: float | None) -> list[Failure]:
        """Children that exited (but robots done with their work), were killed, or hang: their token has been
        gone HANG_GRACE_S (+ move_grace_s) while the process lives, judged only once this launcher's own router link has been up
        for LINK_GRACE_S (a router restart takes every token away for a moment)."""
        out = []
        for c in self.children.values():
            if c.observer or c.dropped:
                continue
            code = c.proc.poll()
            if code is not None:
                if c.finished:  # its report is in: whatever happens to it now changes nothing
                    continue
                cause = f"exited with {code}" if code >= 0 else f"killed by signal {-code}"
                out.append(Failure(c, cause, c.fault_at if c.fault_at is not None else now))
                continue
            if c.token is None:
                continue
            if c.token in alive:
                c.token_seen, c.token_lost_at = True, None
            elif c.token_seen:
                if c.token_lost_at is None:
                    c.token_lost_at = now
                if (link_ok_since is not None and now - link_ok_since > LINK_GRACE_S
                        and now - c.token_lost_at > HANG_GRACE_S + self.move_grace_s):
                    out.append(Failure(c, "hung", c.fault_at if c.fault_at is not None else c.token_lost_at))
        return out

    def restart(self, c: Child) -> int:
        """Start a failed child again (same command: it asks the launcher where to resume); returns its pid."""
        old = c.proc
        if old.poll() is None:  # hung: it must go before its successor takes its identity
            self._kill(c, old)
        c.dead.append(old)
        c.restarts += 1
        c.start(self.forkserver)
        return c.proc.pid

    @staticmethod
    def _kill(c: Child, proc, tries: int = 2) -> None:
        """SIGKILL `proc` (an incarnation of `c`) and wait for it, again if it takes longer than KILL_WAIT_S (a
        stopped process under load can); SupervisionError, naming it, if it still lives."""
        for _ in range(tries):
            proc.kill()
            try:
                proc.wait(timeout=KILL_WAIT_S)
                return
            except subprocess.TimeoutExpired:
                continue
        raise SupervisionError(f"{c.name} (pid {proc.pid}) is still there {tries * KILL_WAIT_S:g} s after SIGKILL; "
                               f"it cannot be restarted")

    def signal(self, ident: ProcessId, sig: int) -> None:
        c = self.children[ident]
        c.fault_at = time.monotonic()
        try:
            os.kill(c.proc.pid, sig)
        except ProcessLookupError:
            pass

    def close_forkserver(self) -> None:
        """No more processes to start (the ones it started go on)."""
        if self.forkserver is not None:
            self.forkserver.close()
            self.forkserver = None

    def stop_all(self, keep=()) -> None:
        """SIGTERM everyone (SIGCONT for a stopped one) but the children named in `keep`, then SIGKILL whoever is
        still there after the grace."""
        self.close_forkserver()
        procs = [p for c in self.children.values() if c.ident not in keep for p in (c.proc, *c.dead) if p is not None]
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                p.send_signal(signal.SIGCONT)
        deadline = time.monotonic() + TERMINATE_GRACE_S
        for p in procs:
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                try:
                    p.wait(timeout=KILL_WAIT_S)
                except subprocess.TimeoutExpired:  # the kernel will reap it; nothing more to do at the end
                    pass
