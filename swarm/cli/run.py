"""`swarm run`: the distributed swarm from the command line (its options checked here, the run itself
`agents.launcher`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from agents.defaults import LAUNCHER_GRACE_S, MAX_RESTARTS, RECEIVE_WINDOW, STEP_TIMEOUT_S
from agents.kinds import JournalSync, Mode, OnFailure, Repair, WhenExhausted
from swarm.cli.common import (
    EXIT_FAILED,
    DurationOpt,
    JsonOpt,
    KeepServingOpt,
    ModeOpt,
    OutOpt,
    Progress,
    StepTimeoutOpt,
    ViewerOpt,
    ZenohConfigOpt,
    check_keep_serving,
    emit,
    endpoints_option,
    fail,
    load_checked,
    namespace_option,
    note,
    parse_viewer,
    run_folder,
    serve_bind_of,
)
from swarm.scenarios import Scenario


def run(
    ctx: typer.Context,
    scenario: Annotated[Optional[str], typer.Argument(help="A built-in scenario name (see `swarm scenario list`) "
                                                      "or a TOML file (none with --resume).",
                                                      show_default=False)] = None,
    mode: ModeOpt = Mode.LOCKSTEP,
    duration: DurationOpt = None,
    out: OutOpt = None,
    as_json: JsonOpt = False,
    connect: Annotated[Optional[list[str]], typer.Option("--connect", help="Join this zenoh router instead of "
                                                         "starting one on loopback; several, in order of "
                                                         "preference, separated by commas or repeated (every "
                                                         "process of the run moves to the next when its router "
                                                         "goes).", show_default=False)] = None,
    external_agents: Annotated[bool, typer.Option("--external-agents", help="Do not start the robots: wait for "
                                                  "`swarm agent` processes started elsewhere (needs --connect).")] = False,
    namespace: Annotated[Optional[str], typer.Option("--namespace", help="Key namespace (default: a fresh "
                                                     "random one).")] = None,
    step_timeout: StepTimeoutOpt = STEP_TIMEOUT_S,
    receive_window: Annotated[Optional[float], typer.Option(
        "--receive-window", min=0.0, max=1.0, show_default=False,
        help=f"realtime: how long after its tick (in steps) a step waits for its neighbours' messages before using "
             f"the latest it has [default: {RECEIVE_WINDOW}; 0 with [network]'s trigger, whose robots send only "
             f"when their values move]")] = None,
    viewer: ViewerOpt = None,
    keep_serving: KeepServingOpt = False,
    serve_bind: Annotated[Optional[str], typer.Option(
        "--serve-bind", metavar="ADDR", show_default=False,
        help="With --viewer serve: the one address the web viewer listens on [default: every interface; "
             "127.0.0.1 with --secure]")] = None,
    on_failure: Annotated[OnFailure, typer.Option("--on-failure", help="restart: a robot, the reference or the "
                                                  "topology manager that dies or hangs is started again and "
                                                  "resumes where the run stands; drop: a robot that fails leaves "
                                                  "the team for good (the others are restarted); fail: the run "
                                                  "ends with an error naming it.", case_sensitive=False)] = OnFailure.RESTART,
    when_exhausted: Annotated[WhenExhausted, typer.Option("--when-exhausted", help="A robot whose restarts ran out: "
                                                          "fail (end the run) or drop (it leaves the team).",
                                                          case_sensitive=False)] = WhenExhausted.FAIL,
    journal_sync: Annotated[JournalSync, typer.Option("--journal-sync", help="end: the run folder's journal is "
                                                      "fsynced when the run ends (it survives the death of "
                                                      "processes, not a power cut); checkpoint: at every "
                                                      "checkpoint the whole team has (docs/benchmarks.md: its cost).",
                                                      case_sensitive=False)] = JournalSync.END,
    repair: Annotated[Repair, typer.Option("--repair", help="A graph that a lost robot would cut: chain (join its "
                                           "former neighbours in id order) or none (the loss ends the run).",
                                           case_sensitive=False)] = Repair.CHAIN,
    max_restarts: Annotated[int, typer.Option("--max-restarts", min=0, help="Restarts allowed per process; one "
                                              "more failure ends the run.")] = MAX_RESTARTS,
    secure: Annotated[Optional[Path], typer.Option("--secure", help="A folder from `swarm secure init`: the "
                                                   "router (embedded, or the one --connect names) holds its access "
                                                   "control, and every process joins with its own certificate.",
                                                   file_okay=False, show_default=False)] = None,
    zenoh_config: ZenohConfigOpt = None,
    fault: Annotated[Optional[list[str]], typer.Option("--fault", help="Inject a fault, ACTION:PROCESS@T "
                                                       "(repeatable): kill, stop or term robot-N, reference or "
                                                       "topology when the swarm reaches T simulated seconds.",
                                                       show_default=False)] = None,
    plant: Annotated[str, typer.Option("--plant", help="sim: every robot process integrates its own unicycle; "
                                       "ros2: each drives a ROS 2 robot over rmw_zenoh (odometry in, cmd_vel "
                                       "out; --mode realtime only); ros2:IDS (e.g. ros2:1,3): those robots only, "
                                       "the others simulated.")] = "sim",
    ros_namespace_template: Annotated[str, typer.Option("--ros-namespace-template", help="The ROS 2 namespace of "
                                                        "robot {id}.")] = "/robot{id}",
    ros_domain: Annotated[int, typer.Option("--ros-domain", help="The ROS 2 domain id (ROS_DOMAIN_ID) of the "
                                            "robots.")] = 0,
    pose_topic_template: Annotated[Optional[str], typer.Option("--pose-topic-template", help="Take each ROS 2 "
                                                               "robot's pose from this world-frame "
                                                               "geometry_msgs/msg/PoseStamped topic (e.g. "
                                                               "/mocap/robot{id}/pose) instead of its odometry.",
                                                               show_default=False)] = None,
    launcher_grace: Annotated[float, typer.Option("--launcher-grace", min=0.1, help="If this launcher dies, the "
                                                  "run's processes hold (no new step; realtime: they stand still) "
                                                  "this long [s] for `swarm run --resume RUN_DIR`, then end.")]
    = LAUNCHER_GRACE_S,
    resume: Annotated[Optional[Path], typer.Option("--resume", help="Resume the run of this run folder, whose "
                                                   "launcher died: its processes that go on are led again, the "
                                                   "others started again from its last consistent checkpoint "
                                                   "(its options come from the folder; --connect may name other "
                                                   "addresses of its routers).", show_default=False)] = None,
) -> None:
    """Run the swarm distributed: one OS process per robot, plus the reference and the topology manager."""
    if resume is not None:
        return _resume(ctx, scenario, resume, connect, as_json)
    if scenario is None:
        raise fail("SCENARIO: missing (a built-in name or a TOML file; or --resume RUN_DIR)")
    from agents.launcher.config import RunConfig
    from agents.runtime.process import install_signal_handlers
    from agents.supervision.faults import parse_fault

    connect = endpoints_option(connect, "--connect")
    scn = load_checked(scenario, duration)
    faults = []
    for text in fault or []:
        try:
            faults.append(parse_fault(text, scn.robot_ids, scn.duration))
        except ValueError as exc:
            raise fail(str(exc)) from None
    plants = parse_plants(plant, scn, ros_namespace_template, ros_domain, pose_topic_template)
    _check_options(scn, faults=faults, plants=plants, mode=mode, secure=secure, namespace=namespace,
                   zenoh_config=zenoh_config, connect=connect, external_agents=external_agents, plant=plant)
    install_signal_handlers()  # SIGTERM unwinds like Ctrl-C, so the children are stopped too
    work_dir = run_folder(out, scn)
    sink = parse_viewer(viewer, work_dir.resolve())
    check_keep_serving(keep_serving, sink)
    bind, why = serve_bind_of(serve_bind, sink, secure)
    _viewer_status(sink, bind, why)
    config = RunConfig(scn, work_dir, mode=mode, connect=connect, external_agents=external_agents,
                       step_timeout_s=step_timeout, namespace=namespace, receive_window=receive_window, viewer=sink,
                       on_failure=on_failure, max_restarts=max_restarts, faults=tuple(faults),
                       when_exhausted=when_exhausted, repair=repair, secure=secure, zenoh_config=zenoh_config,
                       keep_serving=keep_serving, serve_bind=bind, plants=plants or {}, launcher_grace_s=launcher_grace,
                       journal_sync=journal_sync)
    _launch(config, as_json)


def _resume(ctx: typer.Context, scenario: str | None, run_dir: Path, connect: list[str] | None,
            as_json: bool) -> None:
    """swarm run --resume RUN_DIR: the run's configuration from its journal, checked, then the launcher."""

    from typer._click.core import ParameterSource

    from agents.launcher.durable import resumed_run
    from agents.launcher.journal import JournalError
    from agents.runtime.process import install_signal_handlers

    given = [p.opts[0] for p in ctx.command.params if p.name not in ("resume", "connect", "as_json")
             and ctx.get_parameter_source(p.name) is ParameterSource.COMMANDLINE]
    if scenario is not None or given:
        raise fail(f"--resume: {'SCENARIO' if scenario is not None else given[0]} cannot be given with it (a "
                   f"resumed run keeps the scenario and options of its folder; only --connect and --json may be)")
    try:
        config, restored = resumed_run(run_dir, endpoints_option(connect, "--connect"))
    except JournalError as exc:
        raise fail(f"--resume: {exc}") from None
    install_signal_handlers()
    _launch(config, as_json, resumed=restored)


def _check_options(scn: Scenario, *, faults, plants, mode: Mode, secure, namespace, zenoh_config, connect,
                   external_agents: bool, plant: str) -> None:
    """The options that depend on one another or on the scenario, each refused in one line."""
    if scn.network is not None and mode is Mode.REALTIME and scn.network.refused_in_realtime():
        raise fail(scn.network.refused_in_realtime())
    if plants and mode is not Mode.REALTIME:
        raise fail(f"--plant {plant}: a ROS 2 robot runs in real time and cannot wait for lockstep between steps "
                   f"(add --mode realtime)")
    if plants and secure is not None:
        raise fail("--plant ros2 with --secure: the access control of `swarm secure init` grants the swarm's own "
                   "keys only, not the robots' ROS 2 topics (not supported yet)")
    if external_agents and any(f.process.is_robot for f in faults):
        raise fail("--fault: robots started elsewhere (--external-agents) cannot be faulted from here")
    if secure is not None:
        needed = ["router.json5", "launcher.json5", "topology.json5", "reference.json5", "observer.json5",
                  *(f"robot-{r}.json5" for r in scn.robot_ids)]
        missing = [n for n in needed if not (secure / n).is_file()]
        if missing:
            raise fail(f"--secure: {str(secure)!r} has no {missing[0]} (make the folder with: swarm secure init "
                       f"--scenario ... --namespace ... --out {secure})")
        if namespace is None:
            raise fail("--secure: needs --namespace, the one the folder's access control was made for")
    if zenoh_config is not None:
        from swarm.wire.transport import ConfigError, load_config

        try:
            load_config(zenoh_config)
        except ConfigError as exc:
            raise fail(str(exc)) from None
    if external_agents and connect is None:
        raise fail("--external-agents: needs --connect (the router the remote agents join)")
    if namespace is not None:
        namespace_option(namespace)


def _launch(config, as_json: bool, resumed=None) -> None:
    """The run itself, its folder and its summary (and, with --keep-serving, the web viewer until Ctrl-C)."""
    from swarm.api import RunError, launch

    mode, sink = config.mode, config.viewer
    progress = Progress(config.scn.steps, f"running ({mode.value})")
    served = []
    try:
        result = launch(config, resumed=resumed, progress=progress, keep=served.append,
                        status=lambda line: typer.echo(f"swarm run: {line}", err=True))
    except RunError as exc:
        raise fail(str(exc), EXIT_FAILED) from None
    except OSError as exc:
        raise fail(f"--out: cannot write the run folder {str(config.work_dir)!r}: {exc.strerror or exc}") from None
    except KeyboardInterrupt:
        raise fail("interrupted; every process of the run was stopped", 130) from None
    finally:
        progress.close()
    if sink is not None and sink[0] == "save":
        note("viewer", f"recording: {sink[1]} (open it with: rerun {sink[1]})")
    emit(result.metrics, as_json)
    launcher = served[0]
    if launcher.keep_serving:
        from agents.viewer.recording import serve_line

        note("viewer", serve_line(sink[1], keep_serving=True, bind=config.serve_bind))
        launcher.serve_finished_run()


def parse_plants(text: str, scn: Scenario, namespace_template: str, domain: int, pose_template: str | None) -> dict:
    """--plant sim | ros2 | ros2:IDS and the ROS options -> {robot id: PlantSpec} of the robots on ROS 2 (empty:
    every robot simulated). Raises a one-line error naming the option."""
    from agents.robot.plant import PlantSpec
    from swarm.wire.ros2 import RosWireError, check_domain, check_namespace, check_topic

    kind, _, ids_text = text.partition(":")
    if kind not in ("sim", "ros2") or (kind == "sim" and ids_text):
        raise fail(f"--plant: {text!r} is not sim, ros2 or ros2:IDS (e.g. ros2:1,3)")
    if kind == "sim":
        return {}
    ids = list(scn.robot_ids)
    if ids_text:
        try:
            ids = [int(i) for i in ids_text.split(",")]
        except ValueError:
            raise fail(f"--plant: {text!r}: expected ros2:IDS with robot ids separated by commas, e.g. ros2:1,3") from None
        unknown = [i for i in ids if i not in scn.index_of]
        if unknown:
            raise fail(f"--plant: robot {unknown[0]} is not a robot of scenario {scn.name!r} (ids: "
                       f"{', '.join(map(str, scn.robot_ids[:20]))})")
    for name, template in (("--ros-namespace-template", namespace_template),
                           ("--pose-topic-template", pose_template)):
        if template is not None and len(ids) > 1 and "{id}" not in template:
            raise fail(f"{name}: {template!r} has no {{id}}: every robot would share the same topics")
    try:
        check_domain(domain)
        out = {}
        for rid in ids:
            ns = check_namespace(namespace_template.replace("{id}", str(rid)))
            topic = None if pose_template is None else check_topic(pose_template.replace("{id}", str(rid)))
            out[rid] = PlantSpec(kind="ros2", namespace=ns, domain=domain, pose_topic=topic)
    except RosWireError as exc:
        raise fail(f"--plant ros2: {exc}") from None
    return out


def _viewer_status(sink, bind: str | None = None, why: str = "") -> None:
    if sink is not None and sink[0] == "serve":
        from agents.viewer.recording import serve_line

        note("viewer", serve_line(sink[1], bind=bind, why=why))
