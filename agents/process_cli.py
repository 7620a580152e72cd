"""Argument parsing of the robot-side processes (`swarm agent`, `swarm reference`, `swarm topology`).

These are parsed with argparse, not typer: typer pulls in pydantic on every invocation (about 15 MB), and a
robot process must stay under 50 MB. `swarm.entry` dispatches to these before anything heavy is imported.
Errors are one line, `error: <option>: <problem>`, with exit code 2.
"""

from __future__ import annotations

import argparse
import sys

from agents.defaults import RECEIVE_WINDOW, STEP_TIMEOUT_S

ENDPOINT_PROTOCOLS = ("tcp", "udp", "quic", "tls", "unixsock-stream", "ws")


class OneLineParser(argparse.ArgumentParser):
    def error(self, message: str):  # argparse's own errors: one line, exit 2
        self.exit(2, f"error: {self.prog}: {message}\n")


def endpoint(value: str) -> str:
    proto, _, rest = value.partition("/")
    if proto not in ENDPOINT_PROTOCOLS or not rest:
        raise argparse.ArgumentTypeError(f"{value!r} is not a zenoh endpoint (expected e.g. tcp/127.0.0.1:7447)")
    return value


def namespace(value: str) -> str:
    from swarm.keys import check_namespace

    try:
        return check_namespace(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).split(": ", 1)[1]) from None


SERVE_PORTS = (9090, 9876)  # the web viewer's HTTP port and the gRPC port it reads from: rerun's defaults


def serve_ports(text: str) -> tuple[int, int]:
    """'WEB_PORT:GRPC_PORT' (or '' for rerun's defaults) -> the two ports, both free on this host. Raises
    ValueError with the problem (the caller names the option)."""
    if not text:
        ports = SERVE_PORTS
    else:
        web, sep, grpc = text.partition(":")
        try:
            ports = (int(web), int(grpc))
        except ValueError:
            ports = ()
        if not sep or len(ports) != 2 or ports[0] == ports[1] or not all(0 < p < 65536 for p in ports):
            raise ValueError(f"{text!r} is not WEB_PORT:GRPC_PORT (two different ports in 1-65535, e.g. "
                             f"{SERVE_PORTS[0]}:{SERVE_PORTS[1]})")
    import socket

    for what, port in zip(("web viewer", "gRPC"), ports):
        with socket.socket() as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(("0.0.0.0", port))  # where rerun listens
            except OSError:
                raise ValueError(f"the {what} port {port} is in use (choose free ones: WEB_PORT:GRPC_PORT)") from None
    return ports


def _number(value: str, cast, ok, valid: str):
    try:
        x = cast(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {'an integer' if cast is int else 'a number'}, got {value!r}") from None
    if not ok(x):
        raise argparse.ArgumentTypeError(f"must be {valid}, got {value!r}")
    return x


def positive_float(value: str) -> float:
    return _number(value, float, lambda x: x > 0, "> 0")


def fraction(value: str) -> float:
    return _number(value, float, lambda x: 0.0 <= x <= 1.0, "between 0 and 1")


def positive_int(value: str) -> int:
    return _number(value, int, lambda x: x > 0, "a positive integer")


def parser(prog: str, description: str, step_timeout: bool = True) -> OneLineParser:
    p = OneLineParser(prog=f"swarm {prog}", description=description)
    p.add_argument("--connect", type=endpoint, default="tcp/127.0.0.1:7447", help="zenoh router endpoint")
    p.add_argument("--namespace", type=namespace, default="default", help="the run's keys: swarm/<namespace>/...")
    p.add_argument("--zenoh-config", metavar="FILE", default=None,
                   help="a zenoh configuration (JSON5, as zenohd reads; e.g. from swarm secure init): its TLS and "
                        "other settings are used, --connect replaces its endpoints")
    if step_timeout:
        p.add_argument("--step-timeout", type=positive_float, default=STEP_TIMEOUT_S,
                       help="give up on the router after this many seconds, on a neighbour, the reference or a "
                            "plan after twice that (the launcher, which names what is missing, decides first)")
    return p


def agent_main(argv: list[str]) -> int:
    p = parser("agent", "One robot process: publishes its state, follows its current neighbours, runs the law. "
                        "The launcher (`swarm run`) chooses lockstep or realtime.")
    p.add_argument("--robot-id", type=positive_int, required=True, help="this robot's id in the scenario")
    p.add_argument("--receive-window", type=fraction, default=RECEIVE_WINDOW,
                   help="realtime: how long after its tick, in steps, a step waits for its neighbours' messages "
                        "before using the latest it has (0 = pure zero-order hold)")
    a = p.parse_args(argv)
    from agents.process import install_signal_handlers, run_process
    from agents.robot import run_agent

    install_signal_handlers()
    return run_process(f"robot {a.robot_id}", run_agent, endpoint=a.connect, namespace=a.namespace,
                       robot_id=a.robot_id, step_timeout_s=a.step_timeout, receive_window=a.receive_window,
                       zenoh_config=a.zenoh_config)


def reference_main(argv: list[str]) -> int:
    p = parser("reference", "System 0: publishes q0(t), v0, omega0 for the informed robots.")
    a = p.parse_args(argv)
    from agents.process import install_signal_handlers, run_process
    from agents.reference import run_reference

    install_signal_handlers()
    return run_process("reference", run_reference, endpoint=a.connect, namespace=a.namespace,
                       step_timeout_s=a.step_timeout, zenoh_config=a.zenoh_config)


def topology_main(argv: list[str]) -> int:
    p = parser("topology", "The switching-topology manager (`swarm topology set --help` for live changes).")
    p.add_argument("--scenario", required=True, help="the scenario (built-in name or TOML file) whose schedule "
                                                      "this manager owns")
    p.add_argument("--horizon-steps", type=positive_int, default=1000,
                   help="steps of plan handed out per request; a live change takes effect after them")
    a = p.parse_args(argv)
    from swarm.scenario import ScenarioError, load_scenario, scenario_to_toml

    try:
        text = scenario_to_toml(load_scenario(a.scenario))
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    from agents.process import install_signal_handlers, run_process
    from agents.topology import run_topology

    install_signal_handlers()
    return run_process("topology", run_topology, endpoint=a.connect, namespace=a.namespace, scenario_text=text,
                       horizon_steps=a.horizon_steps, step_timeout_s=a.step_timeout, zenoh_config=a.zenoh_config)


def viewer_main(argv: list[str]) -> int:
    p = parser("viewer", "Stream a running swarm to the rerun viewer (an observer: nothing waits for it).",
               step_timeout=False)
    sink = p.add_mutually_exclusive_group()
    sink.add_argument("--save", metavar="FILE.rrd", help="write a recording (the default: recording.rrd)")
    sink.add_argument("--spawn", action="store_true", help="start the desktop viewer (needs a display)")
    sink.add_argument("--connect-viewer", metavar="URL", nargs="?", const="", default=None,
                      help="a viewer already running (default rerun+http://127.0.0.1:9876/proxy)")
    sink.add_argument("--serve", metavar="WEB_PORT:GRPC_PORT", nargs="?", const="", default=None,
                      help=f"serve a web viewer and print its URL (default ports {SERVE_PORTS[0]}:{SERVE_PORTS[1]})")
    p.add_argument("--keep-serving", action="store_true",
                   help="with --serve: go on serving the finished run until Ctrl-C")
    a = p.parse_args(argv)
    if a.keep_serving and a.serve is None:
        p.error("--keep-serving: needs --serve (it keeps the web viewer's data after the run)")
    if a.spawn:
        sink_name, target = "spawn", None
    elif a.connect_viewer is not None:
        sink_name, target = "connect", a.connect_viewer or None
    elif a.serve is not None:
        try:
            sink_name, target = "serve", "%d:%d" % serve_ports(a.serve)
        except ValueError as exc:
            p.error(f"--serve: {exc}")
    else:
        sink_name, target = "save", a.save or "recording.rrd"
    from agents.process import install_signal_handlers, run_process
    from agents.viewer import run_viewer

    install_signal_handlers()
    return run_process("viewer", run_viewer, endpoint=a.connect, namespace=a.namespace, sink=sink_name, target=target,
                       zenoh_config=a.zenoh_config, keep_serving=a.keep_serving)


LIGHT_COMMANDS = {"agent": agent_main, "reference": reference_main, "topology": topology_main,
                  "viewer": viewer_main}
