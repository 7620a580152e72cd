"""The `swarm` command line: thin typer commands that parse, load and call typed functions.

Bad input ends with one line `error: <field>: <problem>` on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Optional

import typer
from typer.core import TyperGroup

from agents.defaults import WATCH_WAIT_S
from swarm.cli.common import (
    EXIT_FAILED,
    ConnectOpt,
    DurationOpt,
    JsonOpt,
    KeepServingOpt,
    NamespaceOpt,
    OutOpt,
    Progress,
    ScenarioArg,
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
    write_out,
)
from swarm.cli.run import run
from swarm.cli.standby import standby
from swarm.cli.sweep import sweep_command, sweep_show
from swarm.scenarios import (
    ScenarioError,
    builtin_names,
    builtin_text,
    parse_scenario_data,
    scenario_to_toml,
)

# `swarm --help` lists the commands in the order a user meets them: the quick start's run, the in-process
# simulation and its figures, sweeps, watching, scenario files, then what a deployment runs, then the processes
# the launcher starts (a person starts them by hand only on other hosts).
HELP_ORDER = ("run", "simulate", "report", "sweep", "viewer", "scenario", "topology", "secure", "router", "standby",
              "agent", "reference", "ros2-sim")


class _InOrder(TyperGroup):
    def list_commands(self, ctx) -> list[str]:
        names = super().list_commands(ctx)
        return sorted(names, key=lambda n: HELP_ORDER.index(n) if n in HELP_ORDER else len(HELP_ORDER))


app = typer.Typer(
    cls=_InOrder,
    help="Distributed formation control of wheeled mobile robots (Dong, Ben Ghalia, Farrell).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.command("sweep")(sweep_command)
app.command("sweep-show", hidden=True)(sweep_show)  # `swarm sweep show DIR ROW` (swarm.cli.entry)
scenario_app = typer.Typer(help="List, show, check and generate scenario files.", no_args_is_help=True)
app.add_typer(scenario_app, name="scenario")
topology_app = typer.Typer(help="The switching-topology manager (and live changes to a running one).")
app.add_typer(topology_app, name="topology")



@app.command()
def simulate(scenario: ScenarioArg, duration: DurationOpt = None, out: OutOpt = None, as_json: JsonOpt = False,
             viewer: ViewerOpt = "none", keep_serving: KeepServingOpt = False) -> None:
    """Integrate all robots together in this process (the reference for every distributed run)."""
    from swarm.api import simulate as integrate

    scn = load_checked(scenario, duration)
    folder = run_folder(out, scn)
    sink = parse_viewer(viewer, folder)
    check_keep_serving(keep_serving, sink)
    progress = Progress(scn.steps, "simulating")
    try:
        result = integrate(scn, progress=progress)
    finally:
        progress.close()
    traj, metrics = result.trajectory, result.metrics
    write_out(folder, scn, traj, metrics)
    rec = None
    if sink is not None:
        from agents.viewer.recording import log_simulation

        rec, where = log_simulation(scn, traj, sink)
        if where:
            note("viewer", where)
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
    adapts = (f"; they adapt from there: rate {g.rho_rate:g}, dead zone {g.rho_dead_zone:g}, leak {g.rho_leak:g}"
              if g.adaptive else "")
    typer.echo(
        f"Remark 2: max|theta0''| = {b.max_theta0_ddot:.4g} (rho1 = {g.rho1:g}), "
        f"max|z20'| = {b.max_z20_dot:.4g} (rho2 = {g.rho2:g}){adapts}"
    )
    typer.echo(
        f"Assumption 1: min over t of the integral of omega0^2 over {b.excitation_window_s:.3g} s = "
        f"{b.min_excitation:.4g}"
    )
    s = scn.safety
    if s is not None:
        from swarm.safety import discretisation_bound

        bound = discretisation_bound(s, scn.limits.v_max, scn.limits.omega_max, scn.dt)
        typer.echo(f"safety: radius {s.radius:g} m, sensing range {s.sensing_range:g} m, gain {s.gain:g} /s, "
                   f"lookahead {s.lookahead:g} m{'' if s.arena is None else ', arena ' + str(list(s.arena))}; "
                   f"least distance at least radius - {bound:.3g} m (the discretisation bound, docs/safety.md)")
    net = scn.network
    if net is not None:
        parts = [f"delay {net.delay_steps} steps ({net.delay_steps * scn.dt:g} s)"
                 + (f", {len(net.edge_delays)} edge(s) their own" if net.edge_delays else ""), f"loss {net.loss:g}"]
        if net.bursts is not None:
            b = net.bursts
            parts.append(f"bursts (bad {b.enter / (b.enter + b.leave):.1%} of the time, {1 / b.leave:.3g} steps "
                         f"each, loss {b.loss:g} in them)")
        if net.trigger is not None:
            parts.append(f"trigger {net.trigger.threshold:g} (silent at most {net.trigger.max_silence_steps} steps)")
        typer.echo(f"network (model: simulate, sweep and lockstep; realtime runs the trigger only): "
                   f"{', '.join(parts)}; seed {net.seed}, unheard after {net.max_age_steps} steps (docs/network.md)")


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
    safety: Annotated[bool, typer.Option(
        "--safety", help="A dense crowd that needs the safety filter: a grid 1 m apart, starts shuffled within "
        "4 x 4 blocks, [safety] for Burger-sized robots, limits and a slow reference.")] = False,
) -> None:
    """Write a valid large scenario (ring lattice, random centred pattern, a few informed robots)."""
    from swarm.generate import dense_scenario_data, generate_scenario_data

    make = dense_scenario_data if safety else generate_scenario_data
    try:
        scn = parse_scenario_data(make(robots, seed=seed, duration_s=duration, dt_s=dt,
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
    namespace_option(namespace)
    try:
        ids = init(scn, namespace, out, router_hosts=router_host or [], days=days)
    except SecureError as exc:
        raise fail(str(exc), EXIT_FAILED) from None
    except OSError as exc:
        raise fail(f"--out: cannot write {str(out)!r}: {exc.strerror or exc}") from None
    typer.echo(f"wrote {out}: ca.pem, router.json5 (access control for namespace {namespace}) and a certificate, "
               f"key and configuration for each of {', '.join(ids[1:6])}{', ...' if len(ids) > 6 else ''} "
               f"({len(ids)} identities)")



app.command()(run)
app.command()(standby)


_FORWARD = {"ignore_unknown_options": True, "allow_extra_args": True, "help_option_names": []}


@app.command(context_settings=_FORWARD)
def agent(ctx: typer.Context) -> None:
    """One robot process: publishes its state, follows its current neighbours, runs the law (--help for options)."""
    from swarm.cli.processes import agent_main

    raise typer.Exit(agent_main(ctx.args))


@app.command(name="ros2-sim", context_settings=_FORWARD)
def ros2_sim(ctx: typer.Context) -> None:
    """A simulated ROS 2 robot on rmw_zenoh: cmd_vel in, odom out (--help for options)."""
    from swarm.cli.processes import ros2_sim_main

    raise typer.Exit(ros2_sim_main(ctx.args))


@app.command(context_settings=_FORWARD)
def reference(ctx: typer.Context) -> None:
    """System 0: publishes q0(t), v0, omega0 for the informed robots (--help for options)."""
    from swarm.cli.processes import reference_main

    raise typer.Exit(reference_main(ctx.args))


@app.command(context_settings=_FORWARD)
def viewer(ctx: typer.Context) -> None:
    """Stream a running swarm to the rerun viewer (--help for options)."""
    from swarm.cli.processes import viewer_main

    raise typer.Exit(viewer_main(ctx.args))


@topology_app.callback(invoke_without_command=True, context_settings=_FORWARD)
def topology(ctx: typer.Context) -> None:
    """The switching-topology manager (--help for options); `swarm topology set` changes a running one's graph,
    `swarm topology watch` follows a range-limited one's."""
    if ctx.invoked_subcommand is not None:
        return
    from swarm.cli.processes import topology_main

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
    connect: ConnectOpt = None,
    namespace: NamespaceOpt = "default",
    zenoh_config: ZenohConfigOpt = None,
    graph: Annotated[Optional[str], typer.Option("--graph", help="Switch to this graph of the scenario.")] = None,
    edges: Annotated[Optional[str], typer.Option("--edges", help="Switch to these edges: I-J or I-J:WEIGHT, "
                                                 "comma-separated.")] = None,
) -> None:
    """Change the communication graph of a running swarm (refused if it would be disconnected)."""
    from agents.runtime.process import RunAborted
    from agents.topology_manager import set_topology
    from swarm.cli.processes import DEFAULT_CONNECT

    if (graph is None) == (edges is None):
        raise fail("--graph/--edges: give exactly one of them")
    edge_list = _parse_edge_list(edges) if edges is not None else None
    try:
        ack = set_topology(endpoint=endpoints_option(connect, "--connect", DEFAULT_CONNECT), namespace=namespace_option(namespace), graph=graph,
                           edges=edge_list, zenoh_config=zenoh_config)
    except ValueError as exc:
        raise fail(f"refused: {exc}") from None
    except RunAborted as exc:
        raise fail(str(exc), EXIT_FAILED) from None
    typer.echo(f"ok: graph {ack.graph!r} from step {ack.from_step} (t = {ack.from_time:g} s)")


@topology_app.command("watch", context_settings={"help_option_names": ["--help"]})
def topology_watch(
    connect: ConnectOpt = None,
    namespace: NamespaceOpt = "default",
    zenoh_config: ZenohConfigOpt = None,
    every: Annotated[bool, typer.Option("--every", help="A line for every record step, not only those whose edges "
                                                        "changed.")] = False,
    wait: Annotated[float, typer.Option("--wait", min=0.0, help="Wait this long for the run's topology manager "
                                                                "(seconds): the watch may start before the run.")]
    = WATCH_WAIT_S,
) -> None:
    """Follow a running range-limited swarm's graph (a scenario with communication): edges as they come and go,
    lambda2, splits."""
    from agents.runtime.process import RunAborted
    from agents.topology_manager import watch_topology
    from swarm.cli.processes import DEFAULT_CONNECT

    try:
        seen = watch_topology(endpoint=endpoints_option(connect, "--connect", DEFAULT_CONNECT),
                              namespace=namespace_option(namespace), echo=typer.echo, every=every,
                              timeout_s=wait, zenoh_config=zenoh_config)
    except ValueError as exc:
        raise fail(str(exc)) from None
    except RunAborted as exc:
        raise fail(str(exc), EXIT_FAILED) from None
    except KeyboardInterrupt:
        raise typer.Exit(130) from None
    typer.echo(f"ok: the run is over ({seen} record steps seen)")


@app.command(context_settings=_FORWARD)
def router(ctx: typer.Context) -> None:
    """A zenoh router for multi-host swarms; with --peer, one router of a mesh (--help for options)."""
    from swarm.cli.processes import router_main

    raise typer.Exit(router_main(ctx.args))


if __name__ == "__main__":
    app(prog_name="swarm")
