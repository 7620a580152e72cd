"""The fork server that starts the launcher's robots, topology manager and reference (agents.runtime.forkserver): what it
starts is a process like any other to the launcher (its child, its command line, its exit code, its signals).

The checks run in a helper interpreter of their own: becoming a child subreaper changes who adopts orphans, which
the other tests of this session must not see."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest
from procs import kernel_has_pidfds

HELPER = textwrap.dedent('''
    import json, os, subprocess, sys
    from pathlib import Path
    from agents.launcher.children import FORK_PLAN
    from agents.supervision.forking import ForkServer, become_subreaper
    from swarm.wire.transport import free_loopback_endpoint

    out = {"subreaper": become_subreaper()}
    logs = Path(sys.argv[1])
    server = ForkServer(dict(os.environ), FORK_PLAN, "t-label")
    swarm = [sys.executable, "-m", "swarm"]
    out["server_cmdline"] = Path(f"/proc/{server.proc.pid}/cmdline").read_bytes().split(b"\\0")[2:4]
    out["server_cmdline"] = [a.decode()[:40] for a in out["server_cmdline"]]
    # a robot whose router is not there: it tries for a while, long enough to be looked at
    cmd = swarm + ["agent", "--connect", free_loopback_endpoint(), "--namespace", "t-fork", "--robot-id", "1"]
    p = server.spawn(cmd, logs / "robot.log")
    out["cmdline"] = Path(f"/proc/{p.pid}/cmdline").read_bytes().rstrip(b"\\0").decode().split("\\0")
    out["ppid_is_us"] = int(Path(f"/proc/{p.pid}/stat").read_text().rsplit(")", 1)[1].split()[1]) == os.getpid()
    try:
        p.wait(timeout=0.2)
        out["timeout"] = False
    except subprocess.TimeoutExpired:
        out["timeout"] = True
    out["alive_poll"] = p.poll()
    p.kill()
    out["killed"] = p.wait(timeout=10)
    # bad input: the usual one-line error in its log and exit code 2
    bad = server.spawn(swarm + ["agent", "--robot-id", "x"], logs / "bad.log")
    out["bad"] = bad.wait(timeout=30)
    out["bad_log"] = (logs / "bad.log").read_text()
    server.close()
    out["server_exit"] = server.proc.returncode
    print(json.dumps(out))
''')


@pytest.mark.skipif(not kernel_has_pidfds(), reason="this kernel has no pidfds: the launcher starts its processes "
                    "by exec (Linux >= 5.3 needed for the fork server)")
def test_forked_processes_are_the_launchers_children_with_their_own_command_line(tmp_path):
    r = subprocess.run([sys.executable, "-c", HELPER, str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["subreaper"] is True
    assert out["server_cmdline"][:2] == ["agents.runtime.forkserver", "t-label"]
    assert out["cmdline"][:4] == [sys.executable, "-m", "swarm", "agent"]
    assert out["cmdline"][-4:] == ["--namespace", "t-fork", "--robot-id", "1"]
    assert out["ppid_is_us"], "the forked robot was not adopted by the process that asked for it"
    assert out["timeout"] is True and out["alive_poll"] is None
    assert out["killed"] == -9
    assert out["bad"] == 2
    assert out["bad_log"] == "error: swarm agent: argument --robot-id: expected an integer, got 'x'\n"
    assert out["server_exit"] == 0
