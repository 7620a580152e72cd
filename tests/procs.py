"""Helpers for the multiprocess tests: start `swarm` commands, wait on what they print, find their processes."""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

ENV = {**os.environ, "COLUMNS": "250", "PYTHONUNBUFFERED": "1"}


def swarm_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "swarm", *map(str, args)]


class Proc:
    """A `swarm` command in its own process group, its stderr read line by line in the background."""

    def __init__(self, *args: str, cwd=None, prefix=()):
        self.p = subprocess.Popen([*prefix, *swarm_cmd(*args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True, env=ENV, start_new_session=True, cwd=cwd)
        session_niceness(self.p.pid)
        self.lines: queue.Queue[str] = queue.Queue()
        self.err: list[str] = []
        self.out: list[str] = []
        self._threads = [threading.Thread(target=self._read_err, daemon=True),
                         threading.Thread(target=self._read_out, daemon=True)]
        for t in self._threads:
            t.start()

    def _read_err(self) -> None:
        for line in self.p.stderr:
            self.err.append(line)
            self.lines.put(line)

    def _read_out(self) -> None:
        self.out.append(self.p.stdout.read())

    def wait_for_line(self, needle: str, timeout_s: float = 60.0) -> str:
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"no line with {needle!r} within {timeout_s} s; stderr: {''.join(self.err)}")
            try:
                line = self.lines.get(timeout=left)
            except queue.Empty:
                continue
            if needle in line:
                return line

    def finish(self, timeout_s: float = 120.0) -> tuple[int, str, str]:
        try:
            self.p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(self.p.pid, 9)
            raise
        for t in self._threads:
            t.join(timeout=10)
        return self.p.returncode, "".join(self.out), "".join(self.err)

    def kill_group(self) -> None:
        try:
            os.killpg(self.p.pid, 9)
        except ProcessLookupError:
            pass


def session_niceness(pid: int) -> None:
    """The session `pid` leads (a command started in a session of its own) at the niceness of the test that
    started it (conftest.py: NICE_BESIDE_REALTIME while a test not paced by the wall clock runs). With the
    kernel's autogroups (sched_autogroup_enabled) a session is scheduled as one group against the others, whatever
    the niceness of its processes: the group's own is set here."""
    nice = os.getpriority(os.PRIO_PROCESS, 0)
    if nice > 0:
        try:
            Path(f"/proc/{pid}/autogroup").write_text(str(nice))
        except OSError:
            pass  # no autogroups on this kernel: the processes' own niceness, inherited, is what counts


def kernel_has_pidfds() -> bool:
    """Whether this kernel lets a launcher wait for processes it adopted (Linux >= 5.3): what the fork server needs
    (agents.runtime.forkserver); without it the launcher starts every process by exec."""
    try:
        os.close(os.pidfd_open(os.getpid()))
        return True
    except (AttributeError, OSError):
        return False


def pids_with(text: str) -> list[int]:
    """Live processes whose command line contains `text` (zombies excluded)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (d / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if text in cmd and state != "Z" and int(d.name) != os.getpid():
            out.append(int(d.name))
    return out


def wait_until(predicate, timeout_s: float, what: str, interval_s: float = 0.05):
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(interval_s)  # ok-sleep: polling interval of a bounded wait on a condition


def start_router(endpoint: str, *extra) -> Proc:
    """`swarm router` on `endpoint`, once it says it listens."""
    r = Proc("router", "--listen", endpoint, *extra)
    r.endpoint = endpoint
    r.wait_for_line("zenoh router listening on")
    return r


def journal_step(run_dir) -> int:
    """The step of the newest sample in a run folder's journal (which the launcher flushes as the run goes), or -1
    before there is one: how far a run has got, read from outside it."""
    from agents.launcher.journal import JOURNAL_NAME, JournalError, Kind, read
    from swarm.wire import messages as msg

    try:
        samples = read(Path(run_dir) / JOURNAL_NAME).of(Kind.SAMPLE)
    except JournalError:
        return -1
    return msg.Sample.decode(samples[-1]).step if samples else -1
