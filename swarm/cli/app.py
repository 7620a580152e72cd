"""The `swarm` command line: thin typer commands that parse, load and call typed functions.

Bad input ends with one line `error: <field>: <problem>` on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import json
import re
import sys
import time
from pathlib import Path
from typing import Annotated, Optional

import typer

from agents.defaults import MAX_RESTARTS, RECEIVE_WINDOW, STEP_TIMEOUT_S
from swarm.scenario import (
    Scenario,
    ScenarioError,
    builtin_names,
    builtin_text,
    load_scenario,
    parse_scenario_data,
    reference_warnings,
    scenario_to_toml,
)

app = typer.Typer(
    help="Distributed formation control of wheeled mobile robots (Dong, Ben Ghalia, Farrell).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
scenario_app = typer.Typer(help="List, show, check and generate scenario files.", no_args_is_help=True)
app.add_typer(scenario_app, name="scenario")
topology_app = typer.Typer(help="The switching-topology manager (and live changes to a running one).")
app.add_typer(topology_app, name="topology")

EXIT_BAD_INPUT = 2
EXIT_FAILED = 1


def fail(message: str, code: int = EXIT_BAD_INPUT) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code)


def note(kind: str, message: str) -> None:
    typer.echo(f"{kind}: {message}", err=True)


def load_checked(spec: str, duration: float | None = None) -> Scenario:
    """Load and validate; print notices and warnings on stderr. Raises typer.Exit(2) on a bad scenario."""
    try:
        scn = load_scenario(spec).with_duration(duration)
        warnings = reference_warnings(scn)
    except ScenarioError as exc:
        raise fail(str(exc)) from None
    for n in scn.notices:
        note("notice", n)
    for w in warnings:
        note("warning", w)
    return scn


class Progress:
    """A progress bar on stderr, shown only on a terminal and only once a run has taken more than a moment."""

    def __init__(self, total: int, label: str, delay_s: float = 0.7):
        self.total, self.label, self.delay_s = total, label, delay_s
        self.started = time.monotonic()
        self.bar = None
        self.done = 0
        self.enabled = sys.stderr.isatty()

    def __call__(self, done: int) -> None:
        if not self.enabled:
            return
        if self.bar is None:
            if time.monotonic() - self.started < self.delay_s or done >= self.total:
                return
            self.bar = typer.progressbar(length=self.total, label=self.label, file=sys.stderr)
            self.bar.__enter__()
        self.bar.update(done - self.done)
        self.done = done

    def close(self) -> None:
        if self.bar is not None:
            self.bar.__exit__(None, None, None)
            self.bar = None


def _fmt_time(t: float | None) -> str:
    return "never" if t is None else f"{t:.2f} s"


def summary_table(metrics: dict) -> str:
    """The short human-readable summary of a run."""
    m = metrics
    head = (
        f"{m['scenario']} [{m['mode']}]: {m['robots']} robots, {m['steps']} steps of {m['dt'] * 1000:g} ms "
        f"({m['duration']:g} s simulated) in {m['wall_seconds']:.2f} s wall"
    )
    if m.get("pace") is not None:  # realtime
        head += f", pace {m['pace']:.3f} of real time (slowest robot), {m['late_fraction']:.0%} of steps late"
    elif m.get("robot_steps_per_second"):
        head += f", {m['steps_per_second']:,.0f} steps/s, {m['robot_steps_per_second']:,.0f} robot-steps/s"
    from swarm.metrics import SETTLING_THRESHOLDS

    rows = [head, f"  {'error':<10}{'final':>12}  {'settles (within)':>24}"]
    units = {"centroid": "m", "heading": "rad", "formation": "m"}
    bands = m.get("residual_band", {})
    for key, unit in units.items():
        final = m["final"][f"{key}_error"]
        settle = f"{_fmt_time(m['settling_time'][key])} ({SETTLING_THRESHOLDS[key]:g} {unit})"
        band = bands.get(key)
        extra = f"; stays within {band['band']:.3g} {unit} from {band['from_s']:.1f} s" if band else ""
        rows.append(f"  {key:<10}{final:>10.4g} {unit:<3}{settle:>22}{extra}")
    if bands:
        rows.append("  (a band above the tolerance is the exact sign's limit cycle, first order in dt: "
                    "docs/equations.md, 'what is left at the end')")
    for r in m.get("restarts", []):
        if r["new_pid"] is None:
            rows.append(f"  failed: {r['process']} (pid {r['pid']}) {r['cause']} at step {r['at_step']}, not restarted")
            continue
        resumed = "not resumed" if r["resumed_after_s"] is None else f"resumed after {r['resumed_after_s']:.2f} s"
        rows.append(f"  restart: {r['process']} (pid {r['pid']} -> {r['new_pid']}) {r['cause']} at step "
                    f"{r['at_step']}, detected after {r['detected_after_s']:.2f} s, {resumed}")
    for c in m.get("membership", []):
        edges = f" (edges {', '.join(f'{a}-{b}' for a, b in c['edges_added'])})" if c["edges_added"] else ""
        rows.append(f"  team: robot {c['robot']} {c['change']} at step {c['step']}{edges}")
    return "\n".join(rows)


def emit(metrics: dict, as_json: bool) -> None:
    if as_json:
        typer.echo(json.dumps(metrics))
    else:
        typer.echo(summary_table(metrics))


def write_out(out: Path, scn: Scenario, traj, metrics: dict) -> None:
    from swarm.artifacts import write_run_folder

    try:
        write_run_folder(out, scn, traj, metrics)
    except OSError as exc:
        raise fail(f"--out: cannot write the run folder {str(out)!r}: {exc.strerror or exc}") from None


ScenarioArg = Annotated[str, typer.Argument(help="A built-in scenario name (see `swarm scenario list`) or a TOML file.")]
DurationOpt = Annotated[
    Optional[float], typer.Option("--duration", help="Override the scenario's duration [s].", show_default=False)
]
OutOpt = Annotated[
    Optional[Path],
    typer.Option("--out", help="Write metrics.json, scenario.toml and trajectory.npz into this folder.", file_okay=False),
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print the metrics as one JSON object on the last line.")]
ViewerOpt = Annotated[Optional[str], typer.Option("--viewer", help="spawn (desktop viewer), connect[=URL] (a running "
                                                  "viewer), serve[=WEB_PORT:GRPC_PORT] (web viewer, default "
                                                  "9090:9876), save (recording.rrd in the run folder), none. "
                                                  "Default: spawn with a display, else save.",
                                                  show_default=False)]
KeepServingOpt = Annotated[bool, typer.Option("--keep-serving", help="With --viewer serve: go on serving the "
                                              "finished run to the web viewer until Ctrl-C.")]


def parse_viewer(value: str | None, run_dir: Path) -> tuple[str, str | None] | None:
    """--viewer MODE -> (sink, target) or None."""
    import os

    if value is None:
        value = "spawn" if (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) else "save"
    mode, _, arg = value.partition("=")
    if mode == "none" and not arg:
        return None
    if mode == "save" and not arg:
        return "save", str(run_dir / "recording.rrd")
    if mode == "spawn" and not arg:
        return mode, None
    if mode == "serve":
        from agents.runtime.process_cli import serve_ports

        try:
            return "serve", "%d:%d" % serve_ports(arg)
        except ValueError as exc:
            raise fail(f"--viewer: serve: {exc}") from None
    if mode == "connect":
        return "connect", arg or None
    raise fail(f"--viewer: {value!r} is not a viewer mode (spawn, connect[=URL], serve[=WEB_PORT:GRPC_PORT], save, "
               "none)")


def check_keep_serving(keep_serving: bool, sink) -> None:
    if keep_serving and (sink is None or sink[0] != "serve"):
        raise fail("--keep-serving: needs --viewer serve (it keeps the web viewer's data after the run)")


def run_folder(out: Path | None, scn: Scenario) -> Path:
    """--out, or runs/<timestamp>-<scenario>/ (git-ignored)."""
    if out is not None:
        return out
    import re
    from datetime import datetime

    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    name = re.sub(r"[^A-Za-z0-9_.-]+", "-", scn.name).strip("-") or "run"
    path = Path("runs") / f"{stamp}-{name}"
    k = 1
    while path.exists():
        k += 1
        path = Path("runs") / f"{stamp}-{name}-{k}"
    return path


@app.command()
def simulate(scenario: ScenarioArg, duration: DurationOpt = None, out: OutOpt = None, as_json: JsonOpt = False,
             viewer: ViewerOpt = "none", keep_serving: KeepServingOpt = False) -> None:
    """Integrate all robots together in this process (the reference for every distributed run)."""
    from swarm.metrics import run_metrics
    from swarm.simulate import simulate as run

    scn = load_checked(scenario, duration)
    folder = run_folder(out, scn)
    sink = parse_viewer(viewer, folder)
    check_keep_serving(keep_serving, sink)
    progress = Progress(scn.steps, "simulating")
    try:
        traj, wall = run(scn, progress=progress)
    finally:
        progress.close()
    metrics = run_metrics(scn, traj, mode="simulate", wall_seconds=wall)
    write_out(folder, scn, traj, metrics)
    rec = log_simulation(scn, traj, sink) if sink is not None else None
    emit(metrics, as_json)
    if rec is not None and keep_serving:
        from agents.runtime.process import install_signal_handlers
        from agents.viewer.recording import serve_line, serve_until_interrupted

        install_signal_handlers()  # SIGTERM ends it like Ctrl-C
        note("viewer", serve_line(sink[1], keep_serving=True))
        serve_until_interrupted(rec)
    elif rec is not None:
        if sink[0] == "serve":
            note("viewer", "the web viewer stops with this command; add --keep-serving to look at the run")
        rec.disconnect()


def log_simulation(scn: Scenario, traj, sink: tuple[str, str | None]):
    """Stream an in-process run to rerun, sample by sample on the simulated-time timeline; returns the stream
    (flushed; the caller disconnects it)."""
    from agents.viewer.recording import SwarmLogger, log_trajectory, open_recording

    rec, where = open_recording(sink[0], sink[1], scn)
    if where:
        note("viewer", where)
    logger = SwarmLogger(rec, scn)
    graphs = {g.name: g for g in scn.topology.graphs}

    def graph_at(step: int) -> tuple[str, tuple]:
        name = scn.schedule.graph_at(step)
        return name, scn.restricted(graphs[name], scn.membership.active_at(step)).edges

    log_trajectory(logger, traj, scn.record_steps(), graph_at)
    rec.flush()
    return rec


@app.command()
def report(run_dir: Annotated[Path, typer.Argument(help="A run folder (of swarm simulate or swarm run).")]) -> None:
    """Write the paper's figures (3-6, or 8-11 for a switching graph) and the formation error as PNG files."""
    from swarm.report import write_report

    if not run_dir.is_dir():
        raise fail(f"RUN_DIR: {str(run_dir)!r} is not a folder")
    try:
        paths = write_report(run_dir)
    except ScenarioError as exc:
        raise fail(str(exc)) from None
    for p in paths:
        typer.echo(str(p))


@scenario_app.command("list")
def scenario_list() -> None:
    """List the built-in scenarios."""
    for name in builtin_names():
        first = builtin_text(name).splitlines()[0].lstrip("# ").strip()
        typer.echo(f"{name:<18} {first}")


@scenario_app.command("show")
def scenario_show(name: Annotated[str, typer.Argument(help="A built-in scenario name.")]) -> None:
    """Print a built-in scenario's TOML, to copy and edit."""
    try:
        typer.echo(builtin_text(name), nl=False)
    except ScenarioError as exc:
        raise fail(str(exc)) from None


@scenario_app.command("check")
def scenario_check(scenario: ScenarioArg) -> None:
    """Validate a scenario; print what it holds and the reference bounds of Remark 2 and Assumption 1."""
    scn = load_checked(scenario)
    b = scn.reference_bounds
    informed = sum(1 for r in scn.robots if r.informed > 0)
    sched = scn.topology.schedule
    period = f", repeating every {scn.topology.period:g} s" if scn.topology.period else ""
    typer.echo(
        f"ok: {scn.name}: {len(scn.robots)} robots ({informed} informed), {len(scn.topology.graphs)} graph(s), "
        f"schedule of {len(sched)} entr{'y' if len(sched) == 1 else 'ies'}{period}; {scn.steps} steps of "
        f"{scn.dt:g} s, sampled every {scn.record_interval:g} s"
    )
    g = scn.gains
    typer.echo(
        f"Remark 2: max|theta0''| = {b.max_theta0_ddot:.4g} (rho1 = {g.rho1:g}), "
        f"max|z20'| = {b.max_z20_dot:.4g} (rho2 = {g.rho2:g})"
    )
    typer.echo(
        f"Assumption 1: min over t of the integral of omega0^2 over {b.excitation_window_s:.3g} s = "
        f"{b.min_excitation:.4g}"
    )


@scenario_app.command("generate")
def scenario_generate(
    robots: Annotated[int, typer.Option("--robots", min=1, help="Number of robots.")],
    out: Annotated[Path, typer.Option("--out", help="TOML file to write.", dir_okay=False)],
    seed: Annotated[int, typer.Option("--seed", help="Random seed.")] = 0,
    duration: Annotated[float, typer.Option("--duration", help="Duration [s].")] = 2.0,
    dt: Annotated[float, typer.Option("--dt", help="Control period [s].")] = 0.001,
    record_interval: Annotated[Optional[float], typer.Option(
        "--record-interval", help="Sampling period of the trajectory [s], a whole number of steps (default: "
        "10 ms, or dt if longer).")] = None,
) -> None:
    """Write a valid large scenario (ring lattice, random centred pattern, a few informed robots)."""
    from swarm.generate import generate_scenario_data

    try:
        scn = parse_scenario_data(generate_scenario_data(robots, seed=seed, duration_s=duration, dt_s=dt,
                                                         record_interval_s=record_interval))
    except ScenarioError as exc:  # the scenario's field names, as the options that set them
        text = re.sub(r"^(duration|dt|record_interval):", lambda m: "--" + m[1].replace("_", "-") + ":", str(exc))
        raise fail(text) from None
    try:
        out.write_text(scenario_to_toml(scn), encoding="utf-8")
    except OSError as exc:
        raise fail(f"--out: cannot write {str(out)!r}: {exc.strerror or exc}") from None
    typer.echo(f"wrote {out} ({robots} robots, {len(scn.topology.graphs[0].edges)} edges)")


secure_app = typer.Typer(help="Certificates and access control for a secure deployment.", no_args_is_help=True)
app.add_typer(secure_app, name="secure")


@secure_app.command("init")
def secure_init(
    scenario: Annotated[str, typer.Option("--scenario", help="The scenario (its robots get identities).")],
    namespace: Annotated[str, typer.Option("--namespace", help="The run's key namespace; every rule names it.")],
    out: Annotated[Path, typer.Option("--out", help="The folder to write.", file_okay=False)],
    router_host: Annotated[Optional[list[str]], typer.Option("--router-host", help="An address the others reach "
                                                             "the router by (repeatable; localhost and 127.0.0.1 "
                                                             "always).", show_default=False)] = None,
    days: Annotated[int, typer.Option("--days", min=1, help="How long the certificates are valid.")] = 365,
) -> None:
    """Write a CA, a certificate per process identity and the zenoh configurations (router.json5 holds the access
    control) of a secure deployment of SCENARIO."""
    from swarm.wire.secure import SecureError, init

    scn = load_checked(scenario)
    _namespace(namespace)
    try:
        ids = init(scn, namespace, out, router_hosts=router_host or [], days=days)
    except SecureError as exc:
        raise fail(str(exc), EXIT_FAILED) from None
    except OSError as exc:
        raise fail(f"--out: cannot write {str(out)!r}: {exc.strerror or exc}") from None
    typer.echo(f"wrote {out}: ca.pem, router.json5 (access control for namespace {namespace}) and a certificate, "
               f"key and configuration for each of {', '.join(ids[1:6])}{', ...' if len(ids) > 6 else ''} "
               f"({len(ids)} identities)")


from agents.kinds import Mode, OnFailure, Repair, WhenExhausted  # noqa: E402 - the options' choices

ModeOpt = Annotated[Mode, typer.Option("--mode", help="lockstep: deterministic, equal to `swarm simulate`; "
                                       "realtime: each robot at the wall-clock rate 1/dt.", case_sensitive=False)]
ConnectOpt = Annotated[str, typer.Option("--connect", help="Zenoh router endpoint, e.g. tcp/192.168.1.10:7447.")]
NamespaceOpt = Annotated[str, typer.Option("--namespace", help="The run's key namespace: swarm/<namespace>/...")]
ZenohConfigOpt = Annotated[Optional[str], typer.Option("--zenoh-config", help="A zenoh configuration file "
                                                       "(JSON5, as zenohd reads); --connect/--listen replace its "
                                                       "endpoints.", show_default=False)]
StepTimeoutOpt = Annotated[float, typer.Option("--step-timeout", min=0.1, help="End the run, naming what is "
                                               "missing, when a robot or the router has been missing this long [s] "
                                               "(a process waiting for another gives up after twice that).")]


def _endpoint(value: str, option: str) -> str:
    from argparse import ArgumentTypeError

    from agents.runtime.process_cli import endpoint

    try:
        return endpoint(value)
    except ArgumentTypeError as exc:
        raise fail(f"{option}: {exc}") from None


def _namespace(value: str) -> str:
    from swarm.wire.keys import check_namespace

    try:
        return check_namespace(value)
    except ValueError as exc:
        raise fail(str(exc)) from None


@app.command()
def run(
    scenario: ScenarioArg,
    mode: ModeOpt = Mode.LOCKSTEP,
    duration: DurationOpt = None,
    out: OutOpt = None,
    as_json: JsonOpt = False,
    connect: Annotated[Optional[str], typer.Option("--connect", help="Join this zenoh router instead of starting "
                                                   "one on loopback.")] = None,
    external_agents: Annotated[bool, typer.Option("--external-agents", help="Do not start the robots: wait for "
                                                  "`swarm agent` processes started elsewhere (needs --connect).")] = False,
    namespace: Annotated[Optional[str], typer.Option("--namespace", help="Key namespace (default: a fresh "
                                                     "random one).")] = None,
    step_timeout: StepTimeoutOpt = STEP_TIMEOUT_S,
    receive_window: Annotated[float, typer.Option("--receive-window", min=0.0, max=1.0, help="realtime: how long "
                                                  "after its tick (in steps) a step waits for its neighbours' "
                                                  "messages before using the latest it has.")] = RECEIVE_WINDOW,
    viewer: ViewerOpt = None,
    keep_serving: KeepServingOpt = False,
    on_failure: Annotated[OnFailure, typer.Option("--on-failure", help="restart: a robot, the reference or the "
                                                  "topology manager that dies or hangs is started again and "
                                                  "resumes where the run stands; drop: a robot that fails leaves "
                                                  "the team for good (the others are restarted); fail: the run "
                                                  "ends with an error naming it.", case_sensitive=False)] = OnFailure.RESTART,
    when_exhausted: Annotated[WhenExhausted, typer.Option("--when-exhausted", help="A robot whose restarts ran out: "
                                                          "fail (end the run) or drop (it leaves the team).",
                                                          case_sensitive=False)] = WhenExhausted.FAIL,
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
) -> None:
    """Run the swarm distributed: one OS process per robot, plus the reference and the topology manager."""
    from agents.launcher.config import RunConfig
    from agents.launcher.launcher import Launcher, LaunchError
    from agents.runtime.process import install_signal_handlers
    from agents.supervision.faults import parse_fault
    from swarm.metrics import run_metrics

    scn = load_checked(scenario, duration)
    faults = []
    for text in fault or []:
        try:
            faults.append(parse_fault(text, scn.robot_ids, scn.duration))
        except ValueError as exc:
            raise fail(str(exc)) from None
    plants = parse_plants(plant, scn, ros_namespace_template, ros_domain, pose_topic_template)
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
    if connect is not None:
        _endpoint(connect, "--connect")
    if external_agents and connect is None:
        raise fail("--external-agents: needs --connect (the router the remote agents join)")
    if namespace is not None:
        _namespace(namespace)
    install_signal_handlers()  # SIGTERM unwinds like Ctrl-C, so the children are stopped too
    work_dir = run_folder(out, scn)
    sink = parse_viewer(viewer, work_dir.resolve())
    check_keep_serving(keep_serving, sink)
    _viewer_status(sink)
    progress = Progress(scn.steps, f"running ({mode.value})")
    config = RunConfig(scn, work_dir, mode=mode, connect=connect, external_agents=external_agents,
                       step_timeout_s=step_timeout, namespace=namespace, receive_window=receive_window, viewer=sink,
                       on_failure=on_failure, max_restarts=max_restarts, faults=tuple(faults),
                       when_exhausted=when_exhausted, repair=repair, secure=secure, zenoh_config=zenoh_config,
                       keep_serving=keep_serving, plants=plants or {})
    launcher = Launcher(config, progress=progress,
                        status=lambda line: typer.echo(f"swarm run: {line}", err=True))
    try:
        traj, wall, extras = launcher.run()
    except LaunchError as exc:
        raise fail(str(exc), EXIT_FAILED) from None
    except KeyboardInterrupt:
        raise fail("interrupted; every process of the run was stopped", 130) from None
    finally:
        progress.close()
    scn = launcher.final_scenario  # as it happened: the team's changes and live graph changes included
    metrics = run_metrics(scn, traj, mode=mode.value, wall_seconds=wall, **extras)
    write_out(work_dir, scn, traj, metrics)
    (work_dir / "reports.json").write_text(json.dumps(launcher.reports, indent=1) + "\n", encoding="utf-8")
    if sink is not None and sink[0] == "save":
        note("viewer", f"recording: {sink[1]} (open it with: rerun {sink[1]})")
    emit(metrics, as_json)
    if launcher.keep_serving:
        from agents.viewer.recording import serve_line

        note("viewer", serve_line(sink[1], keep_serving=True))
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


def _viewer_status(sink) -> None:
    if sink is not None and sink[0] == "serve":
        from agents.viewer.recording import serve_line

        note("viewer", serve_line(sink[1]))


_FORWARD = {"ignore_unknown_options": True, "allow_extra_args": True, "help_option_names": []}


@app.command(context_settings=_FORWARD)
def agent(ctx: typer.Context) -> None:
    """One robot process: publishes its state, follows its current neighbours, runs the law (--help for options)."""
    from agents.runtime.process_cli import agent_main

    raise typer.Exit(agent_main(ctx.args))


@app.command(name="ros2-sim", context_settings=_FORWARD)
def ros2_sim(ctx: typer.Context) -> None:
    """A simulated ROS 2 robot on rmw_zenoh: cmd_vel in, odom out (--help for options)."""
    from agents.runtime.process_cli import ros2_sim_main

    raise typer.Exit(ros2_sim_main(ctx.args))


@app.command(context_settings=_FORWARD)
def reference(ctx: typer.Context) -> None:
    """System 0: publishes q0(t), v0, omega0 for the informed robots (--help for options)."""
    from agents.runtime.process_cli import reference_main

    raise typer.Exit(reference_main(ctx.args))


@app.command(context_settings=_FORWARD)
def viewer(ctx: typer.Context) -> None:
    """Stream a running swarm to the rerun viewer (--help for options)."""
    from agents.runtime.process_cli import viewer_main

    raise typer.Exit(viewer_main(ctx.args))


@topology_app.callback(invoke_without_command=True, context_settings=_FORWARD)
def topology(ctx: typer.Context) -> None:
    """The switching-topology manager (--help for options); `swarm topology set` changes a running one's graph."""
    if ctx.invoked_subcommand is not None:
        return
    from agents.runtime.process_cli import topology_main

    raise typer.Exit(topology_main(ctx.args))


def _parse_edge_list(text: str) -> list:
    """'1-2,2-3:1.5' -> [[1, 2], [2, 3, 1.5]]"""
    edges = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        pair, _, weight = part.partition(":")
        a, sep, b = pair.partition("-")
        try:
            edge = [int(a), int(b)] + ([float(weight)] if weight else [])
        except ValueError:
            raise fail(f"--edges: {part!r} is not an edge (expected I-J or I-J:WEIGHT, e.g. 1-2,2-3:1.5)") from None
        if not sep:
            raise fail(f"--edges: {part!r} is not an edge (expected I-J or I-J:WEIGHT, e.g. 1-2,2-3:1.5)")
        edges.append(edge)
    if not edges:
        raise fail(f"--edges: {text!r} holds no edge (expected I-J or I-J:WEIGHT, e.g. 1-2,2-3:1.5)")
    return edges


@topology_app.command("set", context_settings={"help_option_names": ["--help"]})
def topology_set(
    connect: ConnectOpt = "tcp/127.0.0.1:7447",
    namespace: NamespaceOpt = "default",
    zenoh_config: ZenohConfigOpt = None,
    graph: Annotated[Optional[str], typer.Option("--graph", help="Switch to this graph of the scenario.")] = None,
    edges: Annotated[Optional[str], typer.Option("--edges", help="Switch to these edges: I-J or I-J:WEIGHT, "
                                                 "comma-separated.")] = None,
) -> None:
    """Change the communication graph of a running swarm (refused if it would be disconnected)."""
    from agents.runtime.process import RunAborted
    from agents.topology_manager import set_topology

    if (graph is None) == (edges is None):
        raise fail("--graph/--edges: give exactly one of them")
    edge_list = _parse_edge_list(edges) if edges is not None else None
    try:
        ack = set_topology(endpoint=_endpoint(connect, "--connect"), namespace=_namespace(namespace), graph=graph,
                           edges=edge_list, zenoh_config=zenoh_config)
    except ValueError as exc:
        raise fail(f"refused: {exc}") from None
    except RunAborted as exc:
        raise fail(str(exc), EXIT_FAILED) from None
    typer.echo(f"ok: graph {ack['graph']!r} from step {ack['from_step']} (t = {ack['from_time']:g} s)")


@app.command()
def router(
    listen: Annotated[Optional[list[str]], typer.Option("--listen", help="Endpoint to listen on (repeatable; "
                                                        "default tcp/0.0.0.0:7447, or the configuration's).",
                                                        show_default=False)] = None,
    zenoh_config: ZenohConfigOpt = None,
) -> None:
    """A zenoh router for multi-host swarms (robots and launcher connect to it with --connect)."""
    import threading

    import zenoh

    from agents.runtime.process import install_signal_handlers, zenoh_error_line
    from swarm.wire.transport import DEFAULT_ROUTER_PORT, ConfigError, open_router

    if listen is None and zenoh_config is None:
        listen = [f"tcp/0.0.0.0:{DEFAULT_ROUTER_PORT}"]
    endpoints = None if listen is None else [_endpoint(e, "--listen") for e in listen]
    install_signal_handlers()
    try:
        with open_router(endpoints, config_file=zenoh_config):
            typer.echo(f"zenoh router listening on {', '.join(endpoints or _listen_of(zenoh_config))}", err=True)
            threading.Event().wait()
    except ConfigError as exc:
        raise fail(str(exc)) from None
    except zenoh.ZError as exc:
        raise fail(f"--listen: {zenoh_error_line(exc)}", EXIT_FAILED) from None
    except KeyboardInterrupt:
        pass


def _listen_of(config_file: str | None) -> list[str]:
    """The listen endpoints a configuration file gives (for the router's first line)."""
    import json

    from swarm.wire.transport import load_config

    return json.loads(load_config(config_file).get_json("listen/endpoints")) if config_file else []


if __name__ == "__main__":
    app(prog_name="swarm")
