"""A fork server for the processes the launcher starts on its own host (robots, topology manager, reference).

Started as its own interpreter, a Python process imports what those processes need once, then forks one process per
request. Fifty robots then pay one interpreter start and one import instead of fifty (about 0.2 s of CPU each:
fifty at once took 7.5 s of wall time on the 2-core VM before a robot could even join its router).

- The server never opens a zenoh session: a fork after one leaves the child hung (zenoh's runtime threads do
  not survive a fork). Each child opens its own, as a process started from scratch does.
- It forks twice, so that every process it starts is adopted by the launcher, a child subreaper (Linux prctl):
  the launcher waits for it, signals it and reads its exit code as for any child (`ForkedProcess` is the part of
  `subprocess.Popen` the supervisor uses, in agents.supervision.supervisor).
- A child writes its own command line over the server's, which was started with room for it, so `ps` and
  /proc/<pid>/cmdline show `python -m swarm agent ... --robot-id 3 ...` as if it had been started so.

The launcher's side (`ForkServer`, `ForkedProcess`) is in agents.supervision.forking, and it names what the server
imports: `python -m agents.runtime.forkserver [LABEL] --entry MODULE:FUNCTION --preload MODULE,... ROOM`, the
function each child runs with its arguments, the modules imported once before the first fork (this module knows
no process of the run). Protocol on the server's stdin and stdout: one JSON line per request, {"argv": [swarm
arguments], "log": path}, one JSON line per answer, {"pid": N} or {"error": text}. End of stdin: the server exits
(its children go on).
"""

from __future__ import annotations

import ctypes
import importlib
import json
import os
import signal
import sys


def _set_cmdline(args: list[str]) -> None:
    """Write `args` over this process's command line (the memory /proc/<pid>/cmdline reads), NUL-padded."""
    with open("/proc/self/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    start, end = int(fields[45]), int(fields[46])  # arg_start, arg_end: fields 48 and 49 of proc(5)
    room = end - start
    data = b"\0".join(a.encode() for a in args)[:room - 1] + b"\0"
    ctypes.memmove(start, data + b"\0" * (room - len(data)), room)


_ANSWERS: list = []  # the server's answer stream, which a child closes


def entry_point(spec: str):
    """`module:function` -> the function (imported)."""
    module, _, name = spec.partition(":")
    return getattr(importlib.import_module(module), name)


def _child(argv: list[str], log: str, ready: int, entry: str) -> None:
    """In the forked process: its command line, its pid to the server (on `ready`: it is now what it says it is),
    its log as stdout and stderr, then the swarm command (`entry` with its arguments). Never returns."""
    code = 1
    try:
        for f in _ANSWERS:
            f.close()
        _set_cmdline([sys.executable, "-m", "swarm", *argv])
        os.write(ready, str(os.getpid()).encode())
        os.close(ready)
        fd = os.open(log, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.close(null)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        sys.argv = [sys.argv[0], *argv]
        try:
            entry_point(entry)(argv)
            code = 0
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except BaseException:  # noqa: BLE001 - whatever it is goes to the log, and the process ends
        import traceback

        traceback.print_exc()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(code)


def _spawn(argv: list[str], log: str, entry: str) -> int:
    r, w = os.pipe()
    first = os.fork()
    if first == 0:  # the intermediate: forks the process and exits, so that the launcher adopts it
        try:
            os.close(r)
            if os.fork() == 0:
                _child(argv, log, w, entry)
        finally:
            os._exit(0)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        text = f.read()
    os.waitpid(first, 0)
    if not text:
        raise OSError("the forked process did not start")
    return int(text)


def options(argv: list[str]) -> tuple[str, list[str]]:
    """(entry, preload) from the server's arguments; the label and the room for the children's command lines are
    only there to be seen and written over."""
    entry, preload = "", []
    for flag, value in zip(argv, argv[1:]):
        if flag == "--entry":
            entry = value
        elif flag == "--preload":
            preload = [m for m in value.split(",") if m]
    if ":" not in entry:
        raise SystemExit("error: forkserver: --entry MODULE:FUNCTION is required")
    return entry, preload


def serve(argv: list[str]) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is for the launcher, which closes the server's stdin
    entry, preload = options(argv)
    for module in preload:  # what the forked processes import, imported once (they must stay light)
        importlib.import_module(module)
    entry_point(entry)

    out = os.fdopen(os.dup(1), "wb")
    _ANSWERS.append(out)
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 1)  # nothing the server or a child prints can reach the answers by accident
    os.close(null)
    out.write(b"ready\n")
    out.flush()
    for line in sys.stdin.buffer:
        try:
            req = json.loads(line)
            answer = {"pid": _spawn([str(a) for a in req["argv"]], str(req["log"]), entry)}
        except (ValueError, KeyError, TypeError, OSError) as exc:
            answer = {"error": f"{type(exc).__name__}: {exc}"}
        out.write(json.dumps(answer).encode() + b"\n")
        out.flush()


if __name__ == "__main__":
    serve(sys.argv[1:])
