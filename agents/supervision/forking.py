"""The launcher's side of the fork server (agents.runtime.forkserver): `ForkServer` asks it for a process,
`ForkedProcess` is the part of `subprocess.Popen` the supervisor uses, for a process it adopted."""

from __future__ import annotations

import ctypes
import json
import os
import select
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

from agents.defaults import FORKSERVER_EXIT_S

PR_SET_CHILD_SUBREAPER = 36
TITLE_ROOM = 4096  # bytes of command line reserved for the children's (a robot's is ~300, with a secure config ~400)
FORKED_COMMANDS = ("agent", "topology", "reference", "router")  # what the server starts (the viewer's rerun forbids fork)


class ForkServerError(RuntimeError):
    pass


@dataclass(frozen=True)
class ForkPlan:
    """What a fork server runs: `entry` (`module:function`, called with a child's swarm arguments) and `preload`,
    the modules it imports once before the first fork. The launcher names them: this layer knows no process."""

    entry: str
    preload: tuple[str, ...] = ()

    def argv(self) -> list[str]:
        return ["--entry", self.entry, "--preload", ",".join(self.preload)]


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

    def __init__(self, env: dict, plan: ForkPlan, label: str = ""):
        """`label` goes on the server's command line (the launcher names its run's namespace)."""
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "agents.runtime.forkserver", *([label] if label else []), *plan.argv(),
             "x" * TITLE_ROOM],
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
            self.proc.wait(timeout=FORKSERVER_EXIT_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
