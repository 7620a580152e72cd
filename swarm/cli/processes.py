"""Argument parsing of the robot-side processes (`swarm agent`, `swarm reference`, `swarm topology`).

These are parsed with argparse, not typer: typer pulls in pydantic on every invocation (about 15 MB), and a
robot process must stay under 50 MB. `swarm.cli.entry` dispatches to these before anything heavy is imported.
Errors are one line, `error: <option>: <problem>`, with exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys

from agents.defaults import LAUNCHER_GRACE_S, RECEIVE_WINDOW, STEP_TIMEOUT_S

ENDPOINT_PROTOCOLS = ("tcp", "udp", "quic", "tls", "unixsock-stream", "ws")


class OneLineParser(argparse.ArgumentParser):
    def error(self, message: str):  # argparse's own errors: one line, exit 2
        self.exit(2, f"error: {self.prog}: {message}\n")


def endpoint(value: str) -> str:
    proto, _, rest = value.partition("/")
    if proto not in ENDPOINT_PROTOCOLS or not rest:
        raise argparse.ArgumentTypeError(f"{value!r} is not a zenoh endpoint (expected e.g. tcp/127.0.0.1:7447)")
    return value


def endpoints(value: str) -> str:
    """One --connect value: an endpoint, or several separated by commas (routers in order of preference)."""
    parts = [e.strip() for e in value.split(",")]
    if not all(parts):
        raise argparse.ArgumentTypeError(f"{value!r} has an empty endpoint (expected EP or EP1,EP2, e.g. "
                                         f"tcp/10.0.0.1:7447,tcp/10.0.0.2:7447)")
    return ",".join(endpoint(e) for e in parts)


DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


def add_connect(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", type=endpoints, action="append", default=None, metavar="EP[,EP...]",
                   help=f"zenoh router endpoint (default {DEFAULT_CONNECT}); several, in order of preference, "
                        "separated by commas or with --connect again: the process moves to the next when its "
                        "router goes")


def parse(p: argparse.ArgumentParser, argv: list[str]) -> argparse.Namespace:
    """`p`'s arguments, with the --connect values joined in one `EP1,EP2,...` (the default if none was given)."""
    a = p.parse_args(argv)
    if hasattr(a, "connect"):
        a.connect = ",".join(a.connect) if a.connect else DEFAULT_CONNECT
    return a


def namespace(value: str) -> str:
    from swarm.wire.keys import check_namespace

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


def _nonnegative(value: str) -> float:
    return _number(value, float, lambda x: x >= 0, ">= 0")


def fraction(value: str) -> float:
    return _number(value, float, lambda x: 0.0 <= x <= 1.0, "between 0 and 1")


def positive_int(value: str) -> int:
    return _number(value, int, lambda x: x > 0, "a positive integer")


def parser(prog: str, description: str, step_timeout: bool = True) -> OneLineParser:
    p = OneLineParser(prog=f"swarm {prog}", description=description)
    add_connect(p)
    p.add_argument("--namespace", type=namespace, default="default", help="the run's keys: swarm/<namespace>/...")
    p.add_argument("--zenoh-config", metavar="FILE", default=None,
                   help="a zenoh configuration (JSON5, as zenohd reads; e.g. from swarm secure init): its TLS and "
                        "other settings are used, --connect replaces its endpoints")
    p.add_argument("--launcher-grace", type=positive_float, default=LAUNCHER_GRACE_S,
                   help="with no launcher, hold (no new step; realtime: stand still) this many seconds for `swarm "
                        "run --resume`, then end")
    if step_timeout:
        p.add_argument("--step-timeout", type=positive_float, default=STEP_TIMEOUT_S,
                       help="give up on the router after this many seconds, on a neighbour, the reference or a "
                            "plan after twice that (the launcher, which names what is missing, decides first)")
    return p


def _ros(check):
    """An argparse type from a swarm.wire.ros2 check (its message, without a traceback)."""

    def convert(value: str):
        from swarm.wire.ros2 import RosWireError

        try:
            return check(value)
        except RosWireError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return convert


def ros_domain(value: str) -> int:
    from swarm.wire.ros2 import check_domain

    return _ros(check_domain)(_number(value, int, lambda x: True, ""))


def ros_namespace(value: str) -> str:
    from swarm.wire.ros2 import check_namespace

    return _ros(check_namespace)(value)


def ros_topic(value: str) -> str:
    from swarm.wire.ros2 import check_topic

    return _ros(check_topic)(value)


def pose(value: str) -> tuple[float, float, float]:
    parts = value.split(",")
    try:
        x = tuple(float(p) for p in parts)
    except ValueError:
        x = ()
    import math

    if len(x) != 3 or not all(math.isfinite(v) for v in x):
        raise argparse.ArgumentTypeError(f"expected X,Y,THETA (three numbers: metres, metres, radians), got {value!r}")
    return x


def add_ros_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ros-domain", type=ros_domain, default=0, help="the ROS 2 domain id (ROS_DOMAIN_ID)")
    p.add_argument("--pose-topic", type=ros_topic, default=None,
                   help="take the pose from this geometry_msgs/msg/PoseStamped topic in the world frame (e.g. a "
                        "motion-capture system's) instead of nav_msgs/msg/Odometry on odom")


def agent_main(argv: list[str]) -> int:
    p = parser("agent", "One robot process: publishes its state, follows its current neighbours, runs the law. "
                        "The launcher (`swarm run`) chooses lockstep or realtime.")
    p.add_argument("--robot-id", type=positive_int, required=True, help="this robot's id in the scenario")
    p.add_argument("--receive-window", type=fraction, default=None,
                   help=f"realtime: how long after its tick, in steps, a step waits for its neighbours' messages "
                        f"before using the latest it has (0 = pure zero-order hold; default {RECEIVE_WINDOW}, or 0 "
                        f"with [network]'s trigger)")
    p.add_argument("--plant", choices=("sim", "ros2"), default="sim",
                   help="sim: integrate its own unicycle; ros2: drive a ROS 2 robot over rmw_zenoh (odometry in, "
                        "cmd_vel out; realtime runs only)")
    p.add_argument("--ros-namespace", type=ros_namespace, default=None,
                   help="with --plant ros2: the robot's ROS 2 namespace (default /robot<id>)")
    add_ros_options(p)
    a = parse(p, argv)
    if a.plant == "sim":
        given = [o for o, v in (("--ros-namespace", a.ros_namespace), ("--pose-topic", a.pose_topic)) if v]
        if given:
            p.error(f"{given[0]}: only with --plant ros2 (a simulated robot has no ROS 2 topics)")
    from agents.robot.agent import run_agent
    from agents.robot.plant import PlantSpec
    from agents.runtime.process import install_signal_handlers, run_process

    plant = PlantSpec(kind=a.plant, namespace=a.ros_namespace or f"/robot{a.robot_id}", domain=a.ros_domain,
                      pose_topic=a.pose_topic)
    install_signal_handlers()
    return run_process(f"robot {a.robot_id}", run_agent, endpoint=a.connect, namespace=a.namespace,
                       robot_id=a.robot_id, step_timeout_s=a.step_timeout, receive_window=a.receive_window,
                       zenoh_config=a.zenoh_config, plant=plant, launcher_grace_s=a.launcher_grace)


def ros2_sim_main(argv: list[str]) -> int:
    p = OneLineParser(prog="swarm ros2-sim", description="A simulated ROS 2 robot on rmw_zenoh: integrates the "
                      "Twist it receives on cmd_vel (saturated) and publishes nav_msgs/msg/Odometry on odom.")
    add_connect(p)
    p.add_argument("--zenoh-config", metavar="FILE", default=None, help="a zenoh configuration (JSON5)")
    p.add_argument("--ros-namespace", type=ros_namespace, required=True, help="the robot's namespace, e.g. /robot1")
    p.add_argument("--ros-domain", type=ros_domain, default=0, help="the ROS 2 domain id (ROS_DOMAIN_ID)")
    p.add_argument("--initial", type=pose, required=True, metavar="X,Y,THETA",
                   help="where the robot stands in the world when it starts (odometry starts at 0 there)")
    p.add_argument("--rate", type=positive_float, default=50.0, help="integration and odometry rate [Hz]")
    p.add_argument("--v-max", type=positive_float, default=0.22, help="speed limit [m/s] (TurtleBot 3 Burger)")
    p.add_argument("--omega-max", type=positive_float, default=2.84, help="turn rate limit [rad/s]")
    p.add_argument("--command-timeout", type=_nonnegative, default=0.5,
                   help="stop when no Twist came for this long [s] (0: keep the last one)")
    p.add_argument("--pose-topic", type=ros_topic, default=None,
                   help="also publish the true world pose as geometry_msgs/msg/PoseStamped here (a simulated "
                        "motion-capture system)")
    p.add_argument("--duration", type=positive_float, default=None, help="stop after this many seconds")
    a = parse(p, argv)
    from agents.ros2_sim import run_ros2_sim
    from agents.runtime.process import install_signal_handlers, run_process

    install_signal_handlers()
    return run_process(f"ros2-sim {a.ros_namespace}", run_ros2_sim, endpoint=a.connect, zenoh_config=a.zenoh_config,
                       namespace=a.ros_namespace, domain=a.ros_domain, initial=a.initial, rate_hz=a.rate,
                       v_max=a.v_max, omega_max=a.omega_max, command_timeout_s=a.command_timeout,
                       pose_topic=a.pose_topic, duration_s=a.duration)


def reference_main(argv: list[str]) -> int:
    p = parser("reference", "System 0: publishes q0(t), v0, omega0 for the informed robots.")
    a = parse(p, argv)
    from agents.reference_publisher import run_reference
    from agents.runtime.process import install_signal_handlers, run_process

    install_signal_handlers()
    return run_process("reference", run_reference, endpoint=a.connect, namespace=a.namespace,
                       step_timeout_s=a.step_timeout, zenoh_config=a.zenoh_config,
                       launcher_grace_s=a.launcher_grace)


def topology_main(argv: list[str]) -> int:
    from swarm.planner import PLAN_HORIZON_STEPS

    p = parser("topology", "The switching-topology manager (`swarm topology set --help` for live changes).")
    p.add_argument("--scenario", required=True, help="the scenario (built-in name or TOML file) whose schedule "
                                                      "this manager owns")
    p.add_argument("--horizon-steps", type=positive_int, default=PLAN_HORIZON_STEPS,
                   help="steps of plan handed out per request; a live change takes effect after them")
    a = parse(p, argv)
    from swarm.scenarios import ScenarioError, load_scenario, scenario_to_toml

    try:
        text = scenario_to_toml(load_scenario(a.scenario))
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    from agents.runtime.process import install_signal_handlers, run_process
    from agents.topology_manager import run_topology

    install_signal_handlers()
    return run_process("topology", run_topology, endpoint=a.connect, namespace=a.namespace, scenario_text=text,
                       horizon_steps=a.horizon_steps, step_timeout_s=a.step_timeout, zenoh_config=a.zenoh_config,
                       launcher_grace_s=a.launcher_grace)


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
    p.add_argument("--serve-bind", metavar="ADDR", default=None,
                   help="with --serve: listen on this address only (default: every interface)")
    a = parse(p, argv)
    if a.keep_serving and a.serve is None:
        p.error("--keep-serving: needs --serve (it keeps the web viewer's data after the run)")
    if a.serve_bind is not None and a.serve is None:
        p.error("--serve-bind: needs --serve (it is the address the web viewer listens on)")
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
    from agents.runtime.process import install_signal_handlers, run_process
    from agents.viewer.observer import run_viewer

    install_signal_handlers()
    return run_process("viewer", run_viewer, endpoint=a.connect, namespace=a.namespace, sink=sink_name, target=target,
                       zenoh_config=a.zenoh_config, keep_serving=a.keep_serving, launcher_grace_s=a.launcher_grace,
                       bind=a.serve_bind)


def router_main(argv: list[str]) -> int:
    p = OneLineParser(prog="swarm router", description="A zenoh router for multi-host swarms (every other process "
                      "joins it with --connect); with --peer, one router of a mesh.")
    p.add_argument("--listen", type=endpoint, action="append", default=None, metavar="EP",
                   help="endpoint to listen on (repeatable; default tcp/0.0.0.0:7447, or the configuration's)")
    p.add_argument("--peer", type=endpoints, action="append", default=None, metavar="EP[,EP...]",
                   help="another router to link to (repeatable, or comma-separated): routers form a mesh only along "
                        "the links named here; a peer not up yet is tried again until it is")
    p.add_argument("--zenoh-config", metavar="FILE", default=None,
                   help="a zenoh configuration (JSON5, as zenohd reads; e.g. secure/router.json5 of swarm secure "
                        "init): --listen and --peer replace its endpoints")
    p.add_argument("--for-run", type=namespace, default=None, metavar="NAMESPACE",
                   help="the router of one run (swarm run starts it so): it ends once every process of that run "
                        "has ended")
    a = p.parse_args(argv)
    from swarm.wire.transport import DEFAULT_ROUTER_PORT, ConfigError, load_config

    listen = a.listen if a.listen or a.zenoh_config else [f"tcp/0.0.0.0:{DEFAULT_ROUTER_PORT}"]
    peers = ",".join(a.peer).split(",") if a.peer else None
    try:
        shown = listen or json.loads(load_config(a.zenoh_config).get_json("listen/endpoints"))
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    linked = f"; linked to {', '.join(peers)}" if peers else ""

    def announce() -> None:
        print(f"zenoh router listening on {', '.join(shown)}{linked}", file=sys.stderr, flush=True)

    from agents.router import run_router
    from agents.runtime.process import install_signal_handlers, run_process

    install_signal_handlers()
    return run_process("router", run_router, listen=listen or None, peers=peers, zenoh_config=a.zenoh_config,
                       for_run=a.for_run, announce=announce)


LIGHT_COMMANDS = {"agent": agent_main, "reference": reference_main, "topology": topology_main,
                  "viewer": viewer_main, "ros2-sim": ros2_sim_main, "router": router_main}
