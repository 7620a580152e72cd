"""Hosts made of Linux network namespaces on one bridge, for the multi-host tests and the mesh benchmark: each host
has one interface `eth0` with an address 10.77.<net>.<n>/24 that exists only inside the namespaces made here; a
command runs on a host with `ip netns exec` (`prefix(host)`). A link can be cut and restored, a random loss put
on it with nftables (this kernel has no netem), and its traffic counted. Needs root and the `ip` command (Debian's
iproute2); for loss and counts, `nft` (Debian's nftables). `close()` removes everything it made.
"""

from __future__ import annotations

import os
import random
import subprocess


def _ip(*args: str) -> None:
    r = subprocess.run(["ip", *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")


class NetnsHosts:
    """`names` as hosts: host k has address 10.77.<net>.<k + 1>."""

    def __init__(self, names: list[str]):
        self.tag = f"sw{os.getpid() % 10000}{random.randrange(100):02d}"
        self.net = random.randrange(1, 250)
        self.bridge = f"{self.tag}br"
        self.ns = {name: f"{self.tag}{name}" for name in names}
        self.addr = {name: f"10.77.{self.net}.{k + 1}" for k, name in enumerate(names)}
        self.made: list[str] = []
        try:
            self._make(names)
        except Exception:
            self.close()
            raise

    def _make(self, names: list[str]) -> None:
        _ip("netns", "add", self.bridge)
        self.made.append(self.bridge)
        _ip("-n", self.bridge, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.bridge, "link", "set", "br0", "up")
        for k, name in enumerate(names):
            ns, peer = self.ns[name], f"{self.tag}p{k}"
            _ip("netns", "add", ns)
            self.made.append(ns)
            _ip("link", "add", "eth0", "netns", ns, "type", "veth", "peer", "name", peer, "netns", self.bridge)
            _ip("-n", self.bridge, "link", "set", peer, "master", "br0")
            _ip("-n", self.bridge, "link", "set", peer, "up")
            _ip("-n", ns, "addr", "add", f"{self.addr[name]}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
            _ip("-n", ns, "link", "set", "lo", "up")

    def prefix(self, host: str) -> list[str]:
        """What runs a command on `host`."""
        return ["ip", "netns", "exec", self.ns[host]]

    def cut(self, host: str) -> None:
        _ip("-n", self.ns[host], "link", "set", "eth0", "down")

    def restore(self, host: str) -> None:
        _ip("-n", self.ns[host], "link", "set", "eth0", "up")

    def loss(self, host: str, percent: int) -> None:
        """`percent` % of the packets in and out of the host's link dropped at random (nftables numgen)."""
        ns = self.ns[host]
        for cmd in (["add", "table", "inet", "chaos"],
                    ["add", "chain", "inet", "chaos", "out", "{ type filter hook output priority 0; }"],
                    ["add", "chain", "inet", "chaos", "in", "{ type filter hook input priority 0; }"],
                    ["add", "rule", "inet", "chaos", "out", "oifname", "eth0", "numgen", "random", "mod", "100",
                     "<", str(percent), "counter", "drop"],
                    ["add", "rule", "inet", "chaos", "in", "iifname", "eth0", "numgen", "random", "mod", "100",
                     "<", str(percent), "counter", "drop"]):
            r = subprocess.run(["ip", "netns", "exec", ns, "nft", *cmd], capture_output=True, text=True)
            if r.returncode != 0:
                raise RuntimeError(f"nft {' '.join(cmd)}: {r.stderr.strip()}")

    def count(self, host: str) -> None:
        """Count the packets and bytes in and out of the host's link from now on (`counted`)."""
        ns = self.ns[host]
        for cmd in (["add", "table", "inet", "tally"],
                    ["add", "chain", "inet", "tally", "out", "{ type filter hook output priority 0; }"],
                    ["add", "chain", "inet", "tally", "in", "{ type filter hook input priority 0; }"],
                    ["add", "rule", "inet", "tally", "out", "oifname", "eth0", "counter"],
                    ["add", "rule", "inet", "tally", "in", "iifname", "eth0", "counter"]):
            r = subprocess.run(["ip", "netns", "exec", ns, "nft", *cmd], capture_output=True, text=True)
            if r.returncode != 0:
                raise RuntimeError(f"nft {' '.join(cmd)}: {r.stderr.strip()}")

    def counted(self, host: str) -> dict[str, tuple[int, int]]:
        """{"out": (packets, bytes), "in": (packets, bytes)} on the host's link since `count`."""
        r = subprocess.run(["ip", "netns", "exec", self.ns[host], "nft", "list", "table", "inet", "tally"],
                           capture_output=True, text=True)
        out = {}
        for chain in ("out", "in"):
            part = r.stdout.split(f"chain {chain} ", 1)[1]
            words = part.split("counter packets ", 1)[1].split()
            out[chain] = (int(words[0]), int(words[2]))
        return out

    def dropped(self, host: str) -> int:
        """Packets the loss rules of `host` dropped so far."""
        r = subprocess.run(["ip", "netns", "exec", self.ns[host], "nft", "list", "table", "inet", "chaos"],
                           capture_output=True, text=True)
        return sum(int(w.split()[0]) for w in r.stdout.split("packets")[1:] if w.split()[0].isdigit())

    def close(self) -> None:
        for ns in reversed(self.made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        self.made.clear()


