"""Hosts for the multi-host tests: Linux network namespaces on one bridge, made by the test and removed after it
(also when it fails). Each host has one interface `eth0` with an address 10.77.<net>.<n>/24 that exists only inside
the namespaces made here; a process runs on a host with `ip netns exec`. A link can be cut and restored, and a
random loss put on it with nftables (this kernel has no netem).

Needs root and the `ip` command (Debian's iproute2); for loss, `nft` (Debian's nftables, installed here when
missing and possible). `skip_reason()` says in one line why a machine cannot run them.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

from procs import ENV, Proc, swarm_cmd

from swarm.benchmarks.netns import NetnsHosts


def skip_reason() -> str | None:
    if os.geteuid() != 0:
        return "network-namespace hosts need root (ip netns add)"
    if shutil.which("ip") is None:
        return "network-namespace hosts need the ip command (Debian: apt-get install iproute2)"
    probe = f"swprobe{os.getpid()}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f"this machine cannot make network namespaces: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def ensure_nft() -> str | None:
    """The nft command, installed from Debian's packages when missing (as root); None if it cannot be had."""
    if shutil.which("nft") is None and shutil.which("apt-get") is not None and os.geteuid() == 0:
        subprocess.run(["apt-get", "install", "-y", "-q", "nftables"], capture_output=True, timeout=300)
        if shutil.which("nft") is None:
            subprocess.run(["apt-get", "update", "-q"], capture_output=True, timeout=300)
            subprocess.run(["apt-get", "install", "-y", "-q", "nftables"], capture_output=True, timeout=300)
    return shutil.which("nft")


class Hosts(NetnsHosts):
    """`names` as hosts (swarm.benchmarks.netns), and the `swarm` processes run on them, stopped at the end."""

    def __init__(self, names: list[str]):
        self.procs: list[Proc] = []
        super().__init__(names)

    def run(self, host: str, *args, cwd=None) -> Proc:
        """`swarm ARGS` on `host`."""
        p = Proc(*args, cwd=cwd, prefix=self.prefix(host))
        self.procs.append(p)
        return p

    def stop_processes(self) -> None:
        for p in self.procs:
            p.kill_group()
            try:
                p.finish(timeout_s=10)
            except Exception:
                pass
        self.procs.clear()

    def close(self) -> None:
        self.stop_processes()
        super().close()


def swarm_line(command: str) -> list[str]:
    """`swarm a b c` (a command line of the deploy recipe) -> the argument list after `swarm`."""
    words = command.split()
    assert words[0] == "swarm", command
    return words[1:]


__all__ = ["ENV", "Hosts", "ensure_nft", "skip_reason", "swarm_cmd", "swarm_line"]


WATCH = """
import sys, threading
sys.path.insert(0, {root!r})
from swarm.wire import messages as msg
from swarm.wire.keys import Keys
from swarm.wire.transport import open_client
endpoint, ns, step, config = sys.argv[1], sys.argv[2], int(sys.argv[3]), (sys.argv[4] or None)
done = threading.Event()
def on(sample):
    if msg.Sample.decode(sample.payload.to_bytes()).step >= step:
        done.set()
with open_client(endpoint, config_file=config) as s:
    sub = s.declare_subscriber(Keys(ns).all_samples, on)
    if done.wait(120):
        print("reached", step, flush=True)
"""


def watch_step(hosts: Hosts, host: str, endpoint: str, namespace: str, step: int, config: str = "") -> subprocess.Popen:
    """A process on `host` that prints `reached STEP` once the swarm's samples get there (the signal a test waits
    for before it cuts a link)."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    return subprocess.Popen(["ip", "netns", "exec", hosts.ns[host], sys.executable, "-c", WATCH.format(root=root),
                             endpoint, namespace, str(step), config], stdout=subprocess.PIPE, text=True, env=ENV)
