"""`swarm sweep SCENARIO`: vary fields of a scenario over a grid (or zipped) and over seeds of random starting
poses, run every variant (batched, vectorised, on every core or a Dask cluster), and write sweep.csv, sweep.json,
a table and plots. `swarm sweep show DIR ROW` prints a row's scenario as TOML (`swarm simulate` of it gives the
row's figures, bit for bit)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Optional

import typer

from swarm.cli.common import DurationOpt, Progress, ScenarioArg, fail, load_checked, run_folder
from swarm.sweeps.execute import execute
from swarm.sweeps.results import JSON_NAME, table
from swarm.sweeps.run import FIGURES, extra_figures
from swarm.sweeps.spec import Sweep, SweepError, define

VaryOpt = Annotated[Optional[list[str]], typer.Option(
    "--vary", help="FIELD=V1,V2,... or FIELD=START:STOP:COUNT, by the field's dotted path: gains.k1, "
    "reference.v0, robots.3.initial=[1,2,0],[2,2,0], topology.weight, limits.v_max, ... (repeatable); "
    "LABEL=FIELD=... names it on the plots (e.g. amplitude=reference.v0.terms.0.0=0:6:7).")]


def sweep_command(
    scenario: ScenarioArg,
    vary: VaryOpt = None,
    zipped: Annotated[bool, typer.Option("--zip", help="Vary the fields together (their i-th values in row i) "
                                                       "instead of over the grid of all combinations.")] = False,
    seeds: Annotated[int, typer.Option("--seeds", help="Runs per variant, each from its seed's starting poses "
                                                       "(needs --perturb-initial).")] = 1,
    perturb_initial: Annotated[Optional[str], typer.Option(
        "--perturb-initial", help="SIGMA_XY,SIGMA_THETA: every robot's start moved by normal noise [m, rad], "
        "drawn from the row's seed (the same for every variant).")] = None,
    duration: DurationOpt = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="The sweep's folder (default runs/<time>-sweep-"
                                                              "<scenario>).", file_okay=False)] = None,
    workers: Annotated[Optional[int], typer.Option("--workers", min=1, help="Local worker processes (default: "
                                                                           "the usable cores).")] = None,
    cluster: Annotated[Optional[str], typer.Option("--cluster", help="A Dask scheduler's address "
                                                                     "(tcp://HOST:PORT) to run the batches on.")] = None,
    resume: Annotated[bool, typer.Option("--resume", help="Finish the sweep in --out: skip its finished rows.")]
    = False,
    figure: Annotated[str, typer.Option("--figure", help="The figure the table ranks and the heatmap shows.")]
    = "final_formation_error",
) -> None:
    """Run a scenario over a grid of varied fields and seeds: sweep.csv, sweep.json, a table and plots."""
    scn = load_checked(scenario, duration)
    valid = [*FIGURES, *extra_figures(scn)]
    if figure not in valid:
        raise fail(f"--figure: {figure!r} is not a figure of a sweep (figures: {', '.join(valid)})")
    try:
        sweep = define(scn, vary or [], zipped=zipped, seeds=seeds, perturb_text=perturb_initial)
        folder = run_folder(out, scn, "sweep-")
        def announce(todo: int, finished: int) -> None:
            typer.echo(f"sweep: {len(sweep.rows)} rows of {scn.name} ({todo} to run"
                       f"{f', {finished} already done' if finished else ''}) in {folder}", err=True)

        bar: list[Progress] = []

        def progress(done: int, total: int) -> None:
            if not bar:
                bar.append(Progress(max(1, total), "sweeping", delay_s=0.3))
            bar[0](done)

        try:
            rows = execute(sweep, scn, workers=workers, cluster=cluster, out=folder, resume=resume, figure=figure,
                           progress=progress, announce=announce)
        finally:
            if bar:
                bar[0].close()
    except SweepError as exc:
        raise fail(str(exc)) from None
    typer.echo(table(rows.columns, rows.lines, figure, [v.path for v in sweep.vary]))
    for path in rows.plots:
        typer.echo(str(path))


def sweep_show(
    folder: Annotated[Path, typer.Argument(help="A sweep's folder.", file_okay=False)],
    row: Annotated[int, typer.Argument(help="The row's index (sweep.csv's first column).")],
) -> None:
    """Print a row's scenario as TOML: `swarm simulate` of it gives the row's figures."""
    spec = folder / JSON_NAME
    if not spec.is_file():
        raise fail(f"DIR: {str(folder)!r} has no {JSON_NAME} (expected the folder of `swarm sweep`)")
    try:
        sweep = Sweep.from_json(json.loads(spec.read_text(encoding="utf-8")))
    except (SweepError, ValueError, KeyError, TypeError) as exc:
        raise fail(f"DIR: {str(folder)!r}: {JSON_NAME} is not a sweep definition ({exc})") from None
    if not 0 <= row < len(sweep.rows):
        raise fail(f"ROW: {row} is not a row of this sweep (rows 0 to {len(sweep.rows) - 1})")
    from swarm.scenarios import ScenarioError

    try:
        typer.echo(sweep.toml_of(sweep.rows[row]), nl=False)
    except ScenarioError as exc:
        raise fail(f"ROW: {row} is not a valid scenario: {exc}", code=1) from None
