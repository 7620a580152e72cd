"""Zenoh sessions for swarm processes: explicit endpoints, multicast scouting off, short leases."""

from __future__ import annotations

import json
import socket

import zenoh

DEFAULT_ROUTER_PORT = 7447
LEASE_MS = 1000  # a hung process is noticed within about a lease (default 10 s)
# a client whose router went away tries again every 0.1 s, backing off to 0.5 s (zenoh's default backs off from
# 1 s to 4 s: a router restarted within 2 s would cost up to 4 s more)
CONNECT_RETRY = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}


def make_config(mode: str, *, listen: list[str] = (), connect: list[str] = (), connect_timeout_ms: int | None = None):
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("transport/link/tx/lease", str(LEASE_MS))
    # zenoh's shared-memory optimisation maps a 16 MB pool the first time a message over 3 kB passes (here: the
    # scenario sent to the agents), which would push a robot process from 47 to 65 MB; swarm messages are ~100 B
    c.insert_json5("transport/shared_memory/enabled", "false")
    if connect:
        c.insert_json5("connect/retry", json.dumps(CONNECT_RETRY))
    if connect_timeout_ms is not None and connect:
        c.insert_json5("connect/timeout_ms", str(connect_timeout_ms))
        c.insert_json5("connect/exit_on_failure", "true")
    return c


def open_client(endpoint: str, connect_timeout_ms: int = 5000) -> zenoh.Session:
    """A client session of the router at `endpoint`; raises zenoh.ZError if it cannot connect in time."""
    return zenoh.open(make_config("client", connect=[endpoint], connect_timeout_ms=connect_timeout_ms))


def open_router(listen: list[str]) -> zenoh.Session:
    return zenoh.open(make_config("router", listen=listen))


def free_loopback_endpoint() -> str:
    """A tcp endpoint on 127.0.0.1 with a port the kernel just handed out (free a moment ago)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"tcp/127.0.0.1:{port}"
