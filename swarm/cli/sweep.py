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
from swarm.simulator import usable_cores
from swarm.sweeps.results import (
    CSV_NAME,
    JSON_NAME,
    CsvOut,
    columns,
    csv_line,
    finished_rows,
    plots,
    rewrite_sorted,
    table,
)
from swarm.sweeps.run import FIGURES, run_rows
from swarm.sweeps.spec import Sweep, SweepError, define

VaryOpt = Annotated[Optional[list[str]], typer.Option(
    "--vary", help="FIELD=V1,V2,... or FIELD=START:STOP:COUNT, by the field's dotted path: gains.k1, "
    "reference.v0, robots.3.initial=[1,2,0],[2,2,0], topology.weight, limits.v_max, ... (repeatable).")]


def _open_folder(out: Path, sweep: Sweep, resume: bool) -> None:
    """The sweep's folder: new, or (with --resume) one that holds this same sweep."""
    spec = out / JSON_NAME
    if spec.exists():
        if not resume:
            raise fail(f"--out: {str(out)!r} already holds a sweep (--resume to finish it, or another folder)")
        held = json.loads(spec.read_text(encoding="utf-8"))
        if held != sweep.to_json():
            raise fail(f"--resume: {str(out)!r} holds another sweep (its sweep.json differs from these options)")
        return
    if resume:
        raise fail(f"--resume: {str(out)!r} holds no {JSON_NAME} to resume")
    try:
        out.mkdir(parents=True, exist_ok=True)
        spec.write_text(json.dumps(sweep.to_json(), indent=1) + "\n", encoding="utf-8")
    except OSError as exc:
        raise fail(f"--out: cannot write {str(out)!r}: {exc.strerror or exc}") from None


def _submitter(cluster: Optional[str]):
    if cluster is None:
        return None, None
    try:
        from dask.distributed import Client
    except ImportError:
        raise fail("--cluster: needs Dask (pip install -e '.[cluster]')") from None
    try:
        client = Client(cluster, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise fail(f"--cluster: no Dask scheduler at {cluster!r}: {exc}") from None
    return client, client.submit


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
    valid = [*FIGURES, *(["min_distance"] if scn.safety is not None else [])]
    if figure not in valid:
        raise fail(f"--figure: {figure!r} is not a figure of a sweep (figures: {', '.join(valid)})")
    if cluster is not None and workers is not None:
        raise fail("--workers: with --cluster the cluster's workers run the batches (give one of the two)")
    try:
        sweep = define(scn, vary or [], zipped=zipped, seeds=seeds, perturb_text=perturb_initial)
    except SweepError as exc:
        raise fail(str(exc)) from None
    folder = run_folder(out, scn, "sweep-")
    _open_folder(folder, sweep, resume)
    cols = columns(sweep, scn.safety is not None)
    finished = finished_rows(folder / CSV_NAME, cols) if resume else {}
    if finished:  # a torn last line goes before new rows are appended
        rewrite_sorted(folder / CSV_NAME, cols)
    todo = [r.index for r in sweep.rows if r.index not in finished]
    client, submit = _submitter(cluster)
    typer.echo(f"sweep: {len(sweep.rows)} rows of {scn.name} ({len(todo)} to run"
               f"{', ' + str(len(finished)) + ' already done' if finished else ''}) in {folder}", err=True)
    sink = CsvOut(folder / CSV_NAME, cols)
    progress = Progress(max(1, len(todo)), "sweeping", delay_s=0.3)
    count = 0

    def done(results: list[dict]) -> None:
        nonlocal count
        sink.write([csv_line(sweep, r, cols) for r in results])
        count += len(results)
        progress(count)

    try:
        run_rows(sweep, todo, workers=workers or usable_cores(), submit=submit, done=done)
    finally:
        progress.close()
        sink.close()
        if client is not None:
            client.close()
    lines = rewrite_sorted(folder / CSV_NAME, cols)
    typer.echo(table(cols, lines, figure, [v.path for v in sweep.vary]))
    for path in plots(folder, sweep, cols, lines, figure):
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
