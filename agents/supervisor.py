"""Supervision of a swarm's processes (the launcher's part): the robots' checkpoints, injected faults, and the
children themselves: started, watched (exit, kill, hang), restarted with the same role and id.

The model is an Erlang/OTP supervisor: the launcher owns its children, restarts a dead one with the same identity
and escalates (ends the run with one error line) past `max_restarts`. A child's state lives where it survives the
child: a robot's complete state reaches the launcher at every checkpoint step (in its samples), the topology
manager's planner state on every change; the reference has none (its table is a function of the scenario).
"""

from __future__ import annotations

import ctypes
import json
import math
import os
import select
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from agents.defaults import HANG_GRACE_S, KILL_WAIT_S, LINK_GRACE_S, TERMINATE_GRACE_S

# ---- checkpoints -------------------------------------------------------------------------------------------------


class LockstepCheckpoints:
    """The robots' checkpoints as the launcher receives them, and the step a restarted robot resumes from.

    A restarted robot resumes from `complete`, the newest step at which every robot has a checkpoint (a
    consistent snapshot, as in Flink), and re-reads the messages it needs to redo the steps after it from its
    neighbours, which keep their last messages. Resuming there is what keeps a run with restarts exactly equal to
    one without: two neighbours restarted around the same time resume from the same step, so each can re-read
    the other's messages from there. To keep it so, a restart forgets the robot's checkpoints after that step
    (its new incarnation earns them again) and ignores what an older incarnation still had in flight. Only steps
    from `complete` on are kept: a handful in a healthy run."""

    def __init__(self, initial: dict[int, list[float]]):
        self.ids = tuple(initial)
        self.by_step: dict[int, dict[int, list[float]]] = {0: dict(initial)}
        self.latest = {rid: 0 for rid in self.ids}
        self.incarnation = {rid: 0 for rid in self.ids}
        self.complete = 0

    def add(self, robot_id: int, step: int, state: list[float], incarnation: int) -> None:
        if self.incarnation.get(robot_id, -1) > incarnation or step < self.complete:
            return
        at = self.by_step.setdefault(step, {})
        at[robot_id] = state
        self.latest[robot_id] = max(self.latest[robot_id], step)
        if step > self.complete and len(at) == len(self.ids):
            self.complete = step
            for s in [s for s in self.by_step if s < step]:
                del self.by_step[s]

    def resume(self, robot_id: int) -> tuple[int, list[float], int]:
        """(step, state, incarnation) for a restart of `robot_id`."""
        self.incarnation[robot_id] += 1
        step = self.complete
        for s, states in self.by_step.items():
            if s > step:
                states.pop(robot_id, None)
        self.latest[robot_id] = step
        return step, self.by_step[step][robot_id], self.incarnation[robot_id]

    def newest(self, robot_id: int) -> tuple[int, list[float]]:
        step = self.latest[robot_id]
        return step, self.by_step[step][robot_id]

    @property
    def floor(self) -> int:
        """No robot needs anything from before this step to resume (the reference restarts from here)."""
        return self.complete

    @property
    def held(self) -> int:
        return sum(len(v) for v in self.by_step.values())


class RealtimeCheckpoints:
    """Realtime needs no consistent snapshot: a restarted robot rejoins at the current wall-clock step from its
    own newest checkpoint (or from the newer message its neighbours hold, see agents.robot). One per robot."""

    def __init__(self, initial: dict[int, list[float]]):
        self._newest = {rid: (0, state) for rid, state in initial.items()}
        self.incarnation = {rid: 0 for rid in initial}

    def add(self, robot_id: int, step: int, state: list[float], incarnation: int) -> None:
        if self.incarnation.get(robot_id, -1) > incarnation:
            return
        if step >= self._newest[robot_id][0]:
            self._newest[robot_id] = (step, state)

    def resume(self, robot_id: int) -> tuple[int, list[float], int]:
        self.incarnation[robot_id] += 1
        step, state = self._newest[robot_id]
        return step, state, self.incarnation[robot_id]

    def newest(self, robot_id: int) -> tuple[int, list[float]]:
        return self._newest[robot_id]

    @property
    def floor(self) -> int:
        return 0  # the realtime reference restarts from the wall clock

    @property
    def held(self) -> int:
        return len(self._newest)


# ---- injected faults ------------------------------------------------------------------------------------------------

FAULT_SIGNALS = {"kill": signal.SIGKILL, "stop": signal.SIGSTOP, "term": signal.SIGTERM}


@dataclass(frozen=True)
class Fault:
    """`--fault ACTION:PROCESS@T`: send ACTION's signal to PROCESS when the swarm reaches T simulated seconds."""

    action: str  # kill | stop | term
    process: str  # the child's name: "robot 3", "reference", "topology"
    at_s: float

    @property
    def signal(self) -> signal.Signals:
        return FAULT_SIGNALS[self.action]


def parse_fault(text: str, robot_ids, duration_s: float) -> Fault:
    """ACTION:PROCESS@T -> Fault; raises ValueError with a one-line message naming the part that is wrong."""
    form = f"--fault: {text!r} is not ACTION:PROCESS@T (e.g. kill:robot-3@20)"
    action, sep, rest = text.partition(":")
    process, sep2, at = rest.partition("@")
    if not (sep and sep2):
        raise ValueError(form)
    if action not in FAULT_SIGNALS:
        raise ValueError(f"--fault: {text!r}: action {action!r} is not one of {', '.join(FAULT_SIGNALS)}")
    ids = list(robot_ids)
    shown = ", ".join(map(str, ids[:10])) + (", ..." if len(ids) > 10 else "")
    name = None
    if process in ("reference", "topology"):
        name = process
    elif process.startswith("robot-") and process[6:].isdigit() and int(process[6:]) in ids:
        name = f"robot {int(process[6:])}"
    if name is None:
        raise ValueError(f"--fault: {text!r}: process {process!r} is not robot-N (N one of {shown}), reference or "
                         f"topology")
    try:
        at_s = float(at)
    except ValueError:
        at_s = math.nan
    if not (math.isfinite(at_s) and 0.0 <= at_s < duration_s):
        raise ValueError(f"--fault: {text!r}: time {at!r} is not a number of simulated seconds in [0, "
                         f"{duration_s:g})")
    return Fault(action, name, at_s)


# ---- the fork server (agents.forkserver), the launcher's side ------------------------------------------------------

PR_SET_CHILD_SUBREAPER = 36
TITLE_ROOM = 4096  # bytes of command line reserved for the children's (a robot's is ~300, with a secure config ~400)
FORKED_COMMANDS = ("agent", "topology", "reference")  # what the server starts (the viewer's rerun forbids fork)


class ForkServerError(RuntimeError):
    pass


class ForkedProcess:
    """A process the fork server started and this process adopted: pid, poll, wait, send_signal, terminate, kill
    and returncode, as subprocess.Popen has them (wait without a busy loop: a pidfd turns readable at the exit)."""

    def __init__(self, pid: int, args: list[str]):
        self.pid, self.args = pid, args
        self.returncode: int | None = None
        self._fd = os.pidfd_open(pid)
        self._lock = threading.Lock()

    def poll(self) -> int | None:
        with self._lock:
            if self.returncode is None:
                try:
                    pid, status = os.waitpid(self.pid, os.WNOHANG)
                except ChildProcessError:  # reaped elsewhere: it is gone, its code unknown
                    pid, status = self.pid, None
                if pid == self.pid:
                    self.returncode = os.waitstatus_to_exitcode(status) if status is not None else -signal.SIGKILL
                    os.close(self._fd)
            return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if self.poll() is None:
            select.select([self._fd], [], [], timeout)
            if self.poll() is None:
                raise subprocess.TimeoutExpired(self.args, timeout)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def become_subreaper() -> bool:
    """Make this process adopt its orphaned descendants (Linux); False where it cannot."""
    if not sys.platform.startswith("linux") or not hasattr(os, "pidfd_open"):
        return False
    try:
        os.close(os.pidfd_open(os.getpid()))  # a kernel (or a sandbox) without pidfds: processes by exec
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


class ForkServer:
    """The launcher's handle on its fork server: `spawn(command, log)` starts `command` (a `swarm agent |
    topology | reference` command line) as a ForkedProcess writing to `log`."""

    def __init__(self, env: dict, label: str = ""):
        """`label` goes on the server's command line (the launcher names its run's namespace)."""
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "agents.forkserver", *([label] if label else []), "x" * TITLE_ROOM],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env)
        self.lock = threading.Lock()
        if self.proc.stdout.readline().strip() != b"ready":
            self.close()
            raise ForkServerError("the fork server did not start")

    @staticmethod
    def can_start(command: list[str]) -> bool:
        return command[:3] == [sys.executable, "-m", "swarm"] and command[3:4] != [] and command[3] in FORKED_COMMANDS

    def spawn(self, command: list[str], log: Path) -> ForkedProcess:
        with self.lock:
            try:
                self.proc.stdin.write(json.dumps({"argv": command[3:], "log": str(log)}).encode() + b"\n")
                self.proc.stdin.flush()
                answer = json.loads(self.proc.stdout.readline() or b'{"error": "the fork server is gone"}')
            except (OSError, ValueError) as exc:
                raise ForkServerError(f"the fork server failed: {exc}") from None
        if "pid" not in answer:
            raise ForkServerError(answer.get("error", "no answer"))
        return ForkedProcess(answer["pid"], command)

    def close(self) -> None:
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


# ---- children --------------------------------------------------------------------------------------------------------


@dataclass
class Child:
    """One supervised process (or the viewer, an observer that is watched but never restarted)."""

    name: str  # "robot 3", "reference", "topology", "viewer"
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

    def __init__(self, log_dir: Path, env: dict, label: str = ""):
        self.log_dir, self.env, self.label = log_dir, env, label
        self.children: dict[str, Child] = {}
        self.forkserver: ForkServer | None = None
        self._fork = env.get("SWARM_FORKSERVER", "1") != "0" and become_subreaper()

    def spawn(self, name: str, command: list[str], token: str | None, observer: bool = False) -> Child:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        if self._fork and self.forkserver is None and ForkServer.can_start(command):
            try:
                self.forkserver = ForkServer(self.env, self.label)
            except (OSError, ForkServerError):
                self._fork = False
        c = Child(name, command, self.log_dir / f"{name.replace(' ', '-')}.log", token, observer, self.env)
        c.start(self.forkserver)
        self.children[name] = c
        return c

    def failures(self, alive: set[str], now: float, link_ok_since: float | None) -> list[Failure]:
        """Children that exited (but robots done with their work), were killed, or hang: their token has been
        gone HANG_GRACE_S while the process lives, judged only once this launcher's own router link has been up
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
                        and now - c.token_lost_at > HANG_GRACE_S):
                    out.append(Failure(c, "hung", c.fault_at if c.fault_at is not None else c.token_lost_at))
        return out

    def restart(self, c: Child) -> int:
        """Start a failed child again (same command: it asks the launcher where to resume); returns its pid."""
        old = c.proc
        if old.poll() is None:  # hung: it must go before its successor takes its identity
            old.kill()
            old.wait(timeout=KILL_WAIT_S)
        c.dead.append(old)
        c.restarts += 1
        c.start(self.forkserver)
        return c.proc.pid

    def signal(self, name: str, sig: int) -> None:
        c = self.children[name]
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
        procs = [p for c in self.children.values() if c.name not in keep for p in (c.proc, *c.dead) if p is not None]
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
                p.wait(timeout=KILL_WAIT_S)
