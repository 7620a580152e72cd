"""The `swarm` command line: thin typer commands that parse, load and call typed functions.

Bad input ends with one line `error: <field>: <problem>` on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Annotated, Optional

import typer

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

EXIT_BAD_INPUT = 2
EXIT_FAILED = 1


class UsageError(ValueError):
    """Bad command-line input that is not a scenario field (message names the option)."""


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
    if m.get("robot_steps_per_second"):
        head += f", {m['steps_per_second']:,.0f} steps/s, {m['robot_steps_per_second']:,.0f} robot-steps/s"
    from swarm.metrics import SETTLING_THRESHOLDS

    rows = [head, f"  {'error':<10}{'final':>12}  {'settles (within)':>24}"]
    units = {"centroid": "m", "heading": "rad", "formation": "m"}
    for key, unit in units.items():
        final = m["final"][f"{key}_error"]
        settle = f"{_fmt_time(m['settling_time'][key])} ({SETTLING_THRESHOLDS[key]:g} {unit})"
        rows.append(f"  {key:<10}{final:>10.4g} {unit:<3}{settle:>22}")
    return "\n".join(rows)


def emit(metrics: dict, as_json: bool) -> None:
    if as_json:
        typer.echo(json.dumps(metrics))
    else:
        typer.echo(summary_table(metrics))


def write_out(out: Path | None, scn: Scenario, traj, metrics: dict) -> None:
    if out is None:
        return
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


@app.command()
def simulate(scenario: ScenarioArg, duration: DurationOpt = None, out: OutOpt = None, as_json: JsonOpt = False) -> None:
    """Integrate all robots together in this process (the reference for every distributed run)."""
    from swarm.metrics import run_metrics
    from swarm.simulate import simulate as run

    scn = load_checked(scenario, duration)
    progress = Progress(scn.steps, "simulating")
    try:
        traj, wall = run(scn, progress=progress)
    finally:
        progress.close()
    metrics = run_metrics(scn, traj, mode="simulate", wall_seconds=wall)
    write_out(out, scn, traj, metrics)
    emit(metrics, as_json)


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
    from swarm.reference import reference_bounds

    scn = load_checked(scenario)
    b = reference_bounds(scn.reference, scn.dt, scn.steps, scn.gains.k3)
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
) -> None:
    """Write a valid large scenario (ring lattice, random centred pattern, a few informed robots)."""
    from swarm.generate import generate_scenario_data

    try:
        scn = parse_scenario_data(generate_scenario_data(robots, seed=seed, duration_s=duration))
    except ScenarioError as exc:
        raise fail(str(exc)) from None
    try:
        out.write_text(scenario_to_toml(scn), encoding="utf-8")
    except OSError as exc:
        raise fail(f"--out: cannot write {str(out)!r}: {exc.strerror or exc}") from None
    typer.echo(f"wrote {out} ({robots} robots, {len(scn.topology.graphs[0].edges)} edges)")


def main() -> None:
    app(prog_name="swarm")


if __name__ == "__main__":
    main()
