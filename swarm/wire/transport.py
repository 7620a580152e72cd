"""Zenoh sessions for swarm processes: explicit endpoints, multicast scouting off, short leases.

A process may start from a zenoh configuration file (`--zenoh-config`, the JSON5 format zenohd reads): its TLS
certificates, access control (a router's) and anything else in it are kept; the endpoints given on the command line
replace the file's; and what the swarm relies on (client or router mode, no multicast scouting, a 1 s lease, fast
reconnection, no shared memory) is set on top. Certificate paths that are relative are taken relative to the
file's folder, so a folder of configurations (`swarm secure init`) can be copied from host to host as it is.
"""

from __future__ import annotations

import json
import os
import socket

import zenoh

DEFAULT_ROUTER_PORT = 7447
LEASE_MS = 1000  # a hung process is noticed within about a lease (default 10 s)
BLOCK_WAIT_BEFORE_CLOSE_MS = LEASE_MS // 2  # a router closes a link it could not send into this long (default 5 s)
# zenoh 1.10 closes a TCP link whose peer is gone with a 10 s SO_LINGER, blocking the runtime worker that closes it
# (eclipse-zenoh/zenoh#1101): with the default 2 receive workers, a router that lost a host of 4 processes took
# their sessions down one 10 s close after another (the launcher's token went 21.7 s after the cut), and read
# nothing from the others meanwhile. More workers, so that closes go side by side and the rest is still read
ROUTER_RUNTIME = "(rx: (worker_threads: 16), net: (worker_threads: 4))"
# a client whose router went away tries again every 0.1 s, backing off to 0.5 s (zenoh's default backs off from
# 1 s to 4 s: a router restarted within 2 s would cost up to 4 s more)
CONNECT_RETRY = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}
TLS_FILES = ("root_ca_certificate", "connect_certificate", "connect_private_key", "listen_certificate",
             "listen_private_key")


class ConfigError(ValueError):
    """A zenoh configuration file that cannot be used; the message names the file and the problem."""


class JoinError(RuntimeError):
    """A process could not join its router; the message names the endpoint."""


def load_config(path: str) -> zenoh.Config:
    """A zenoh configuration file, with relative certificate paths made relative to its folder."""
    if not os.path.isfile(path):
        raise ConfigError(f"--zenoh-config: {path!r} is not a file")
    try:
        c = zenoh.Config.from_file(path)
    except zenoh.ZError as exc:
        raise ConfigError(f"--zenoh-config: {path!r} is not a zenoh configuration: {str(exc).splitlines()[0]}") from None
    folder = os.path.dirname(os.path.abspath(path))
    for key in TLS_FILES:
        value = json.loads(c.get_json(f"transport/link/tls/{key}"))
        if isinstance(value, str) and value and not os.path.isabs(value):
            value = os.path.join(folder, value)
            if not os.path.isfile(value):
                raise ConfigError(f"--zenoh-config: {path!r}: transport.link.tls.{key} names {value!r}, which is not "
                                  f"a file")
            c.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
    return c


def make_config(mode: str, *, listen: list[str] | None = None, connect: list[str] | None = None,
                connect_timeout_ms: int | None = None, config_file: str | None = None):
    c = load_config(config_file) if config_file else zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    if listen is not None or not config_file:
        c.insert_json5("listen/endpoints", json.dumps(list(listen or [])))
    if connect is not None or not config_file:
        c.insert_json5("connect/endpoints", json.dumps(list(connect or [])))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("transport/link/tx/lease", str(LEASE_MS))
    if mode == "router":
        # a router forwarding a BLOCK message into a link that died (its host cut off) waits for room in that
        # link's queue, and meanwhile reads nothing more from the link the message came in on: past the lease,
        # it drops that sender's session too (the robots' tokens went with the launcher's host). It closes the dead
        # link before: as a lease already would for a peer that stopped reading
        c.insert_json5("transport/link/tx/queue/congestion_control/block/wait_before_close",
                       str(BLOCK_WAIT_BEFORE_CLOSE_MS * 1000))
    # zenoh's shared-memory optimisation maps a 16 MB pool the first time a message over 3 kB passes (here: the
    # scenario sent to the agents), which would push a robot process from 47 to 65 MB; swarm messages are ~100 B
    c.insert_json5("transport/shared_memory/enabled", "false")
    if connect:
        c.insert_json5("connect/retry", json.dumps(CONNECT_RETRY))
    if connect_timeout_ms is not None and connect:
        c.insert_json5("connect/timeout_ms", str(connect_timeout_ms))
        c.insert_json5("connect/exit_on_failure", "true")
    return c


def endpoints_of(text: str) -> list[str]:
    """`EP1,EP2,...` (routers in order of preference, as --connect gives them) -> [EP1, EP2, ...]."""
    return [e.strip() for e in text.split(",") if e.strip()]


def open_client(endpoint: str, connect_timeout_ms: int = 5000, config_file: str | None = None) -> zenoh.Session:
    """A client session of the router at `endpoint`, or of the first that answers of several (`EP1,EP2`, in order
    of preference): zenoh holds one router link at a time and, when it is lost, moves to the next endpoint that
    answers, declaring again everything the session had declared. Raises JoinError naming the endpoints if none
    can be joined in time: zenoh reports a router that refused this process (a missing or wrong certificate, tcp/
    against a TLS router) and one that cannot be reached the same way."""
    config = make_config("client", connect=endpoints_of(endpoint), connect_timeout_ms=connect_timeout_ms,
                         config_file=config_file)
    try:
        return zenoh.open(config)
    except zenoh.ZError:
        several = "any of the zenoh routers" if "," in endpoint else "the zenoh router"
        raise JoinError(f"cannot join {several} at {endpoint}: it refused this process or could not be "
                        f"reached (zenoh reports both the same way: check the address, tcp/ or tls/ as the router "
                        f"listens, and this process's certificate)") from None


def open_router(listen: list[str] | None, config_file: str | None = None, peers: list[str] | None = None) -> zenoh.Session:
    """A router listening on `listen`; with `peers`, linked to the routers listening there (a mesh: zenoh routes
    between routers by link state, and a router connects only to the routers named here)."""
    os.environ.setdefault("ZENOH_RUNTIME", ROUTER_RUNTIME)  # read once, when zenoh's runtimes start (see above)
    return zenoh.open(make_config("router", listen=listen, connect=peers, config_file=config_file))


def free_loopback_endpoint(protocol: str = "tcp") -> str:
    """An endpoint on 127.0.0.1 with a port the kernel just handed out (free a moment ago)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"{protocol}/127.0.0.1:{port}"
