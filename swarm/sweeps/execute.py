"""A sweep run to its end, for `swarm sweep` and `swarm.sweep` alike: its rows run (on local processes or a Dask
cluster), and with a folder, sweep.json, sweep.csv (appended as chunks finish, sorted at the end; `resume` skips
its finished rows) and the plots written."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from swarm.scenarios import Scenario
from swarm.sweeps.results import (
    CSV_NAME,
    JSON_NAME,
    CsvOut,
    columns,
    csv_line,
    finished_rows,
    plots,
    rewrite_sorted,
)
from swarm.sweeps.rows import SweepRows, row_dict
from swarm.sweeps.run import extra_figures, run_rows
from swarm.sweeps.spec import Sweep, SweepError


def execute(sweep: Sweep, scn: Scenario, *, workers: int | None = None, cluster: str | None = None,
            out: Path | None = None, resume: bool = False, figure: str = "final_formation_error",
            progress: Callable[[int, int], None] | None = None,
            announce: Callable[[int, int], None] | None = None) -> SweepRows:
    """Run `sweep` (whose base is `scn`): its rows, in order; `announce(to_run, already_done)` before they run,
    `progress(done, total)` as chunks finish."""
    from swarm.simulator import usable_cores

    if cluster is not None and workers is not None:
        raise SweepError("--workers: with --cluster the cluster's workers run the batches (give one of the two)")
    cols = columns(sweep, extra_figures(scn))
    finished = {}
    if out is not None:
        open_folder(out, sweep, resume)
        finished = finished_rows(out / CSV_NAME, cols) if resume else {}
        if finished:  # a torn last line goes before new rows are appended
            rewrite_sorted(out / CSV_NAME, cols)
    todo = [r.index for r in sweep.rows if r.index not in finished]
    if announce is not None:
        announce(len(todo), len(finished))
    client, submit = dask_submitter(cluster)
    sink = CsvOut(out / CSV_NAME, cols) if out is not None else None
    lines = dict(finished)
    try:
        def done(results: list[dict]) -> None:
            new = [csv_line(sweep, r, cols) for r in results]
            if sink is not None:
                sink.write(new)
            lines.update((int(ln[0]), ln) for ln in new)
            if progress is not None:
                progress(len(lines) - len(finished), len(todo))

        run_rows(sweep, todo, workers=workers or usable_cores(), submit=submit, done=done)
    finally:
        if sink is not None:
            sink.close()
        if client is not None:
            client.close()
    ordered = rewrite_sorted(out / CSV_NAME, cols) if out is not None else [lines[k] for k in sorted(lines)]
    drawn = plots(out, sweep, cols, ordered, figure) if out is not None else []
    return SweepRows([row_dict(cols, ln) for ln in ordered], columns=cols, lines=ordered, folder=out, plots=drawn)


def open_folder(out: Path, sweep: Sweep, resume: bool) -> None:
    """The sweep's folder: new, or (with resume) one that holds this same sweep."""
    spec = out / JSON_NAME
    if spec.exists():
        if not resume:
            raise SweepError(f"--out: {str(out)!r} already holds a sweep (--resume to finish it, or another folder)")
        held = json.loads(spec.read_text(encoding="utf-8"))
        if held != sweep.to_json():
            raise SweepError(f"--resume: {str(out)!r} holds another sweep (its sweep.json differs from these options)")
        return
    if resume:
        raise SweepError(f"--resume: {str(out)!r} holds no {JSON_NAME} to resume")
    try:
        out.mkdir(parents=True, exist_ok=True)
        spec.write_text(json.dumps(sweep.to_json(), indent=1) + "\n", encoding="utf-8")
    except OSError as exc:
        raise SweepError(f"--out: cannot write {str(out)!r}: {exc.strerror or exc}") from None


def dask_submitter(cluster: str | None):
    """(client, client.submit) of the Dask scheduler at `cluster`, or (None, None)."""
    if cluster is None:
        return None, None
    try:
        from dask.distributed import Client
    except ImportError:
        raise SweepError("--cluster: needs Dask (pip install -e '.[cluster]')") from None
    try:
        client = Client(cluster, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise SweepError(f"--cluster: no Dask scheduler at {cluster!r}: {exc}") from None
    return client, client.submit
