"""Running a sweep: rows grouped into batches that step alike (swarm.batch), cut into chunks of bounded memory,
spread over worker processes (or a Dask cluster), each chunk's rows written as soon as it is done.

A chunk is a list of row indices; a worker rebuilds their scenarios from the sweep's definition, runs them in one
vectorised call per batch, and returns one result per row: its figures, or why its variant is not a scenario.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

import numpy as np

from swarm.batch import batch_key, batchable, simulate_batch
from swarm.metrics import run_metrics
from swarm.scenarios import parse_scenario_text
from swarm.simulator import simulate
from swarm.sweeps.spec import Row, Sweep, SweepError, check_variant

# what a pool of spawned workers breaks on most: each imports the calling script again, and runs it if its work is
# not under `if __name__ == "__main__":` (which starts another sweep from inside a worker)
WORKERS_BROKE = ("workers: a worker process died before its rows were done (a script that sweeps on several "
                 "processes keeps its work under `if __name__ == \"__main__\":`: each worker imports it again; "
                 "or give workers=1)")
CHUNK_SAMPLE_BYTES = 48 * 2**20  # a chunk's trajectories (all its rows' samples) stay under this
CHUNK_MAX_COLUMNS = 20_000  # and it steps at most this many robots at once
FIGURES = ("final_centroid_error", "final_heading_error", "final_formation_error", "settling_centroid",
           "settling_heading", "settling_formation", "max_abs_v", "max_abs_omega")


NETWORK_FIGURES = ("sent_fraction", "lost_fraction")
COMMUNICATION_FIGURES = ("disconnected_fraction", "min_lambda2")


def network_fractions(net: dict) -> dict:
    """metrics.json's `network` -> (sent of what the robots would send, lost of what was delivered)."""
    total = {k: sum(v[k] for v in net.values()) for k in ("sent", "suppressed", "received", "missed")}
    offered, arrived = total["sent"] + total["suppressed"], total["received"] + total["missed"]
    return {"sent_fraction": total["sent"] / offered if offered else None,
            "lost_fraction": total["missed"] / arrived if arrived else None}


def extra_figures(scn) -> list[str]:
    """The figures a sweep of `scn` has beyond FIGURES: the least distance with [safety], the messages with
    [network], the graph's splits with [communication]."""
    return [*(["min_distance"] if scn.safety is not None else []),
            *(NETWORK_FIGURES if scn.network is not None else []),
            *(COMMUNICATION_FIGURES if scn.communication is not None else [])]


def figures_of(scn, traj) -> dict:
    """A row's figures: those of `swarm simulate`'s metrics, the largest commands, and with [safety] the least
    distance."""
    m = run_metrics(scn, traj, mode="simulate", wall_seconds=0.0)
    out = {f"final_{k}": v for k, v in m["final"].items()}
    out.update({f"settling_{k}": v for k, v in m["settling_time"].items()})
    out["max_abs_v"], out["max_abs_omega"] = traj.max_command
    if "safety" in m:
        out["min_distance"] = m["safety"]["min_distance"]
    if "network" in m:  # what the robots sent of what they would have, and what of it was lost
        out.update(network_fractions(m["network"]))
    if "communication" in m:  # how much of the run the range-limited graph was split, its least lambda2
        c = m["communication"]
        out["disconnected_fraction"] = c["disconnected_steps"] / c["recorded_steps"]
        out["min_lambda2"] = c["min_lambda2"]
    return out


def run_chunk(definition: dict, indices: list[int]) -> list[dict]:
    """Rows `indices` of the sweep `definition` (sweep.json's object): one result per row, in that order. A variant
    whose run diverges (its state overflows) is a row like the others, its final errors NaN: numpy's warnings
    about it are not printed."""
    with np.errstate(over="ignore", invalid="ignore"):
        return _run_chunk(definition, indices)


def _run_chunk(definition: dict, indices: list[int]) -> list[dict]:
    sweep = Sweep.from_json(definition)
    results: dict[int, dict] = {}
    groups: dict[tuple, list[tuple[Row, object]]] = {}
    for i in indices:
        row = sweep.rows[i]
        scn, error = check_variant(sweep, row)
        if scn is None:
            results[i] = {"row": i, "status": f"invalid: {error}"}
        elif batchable(scn):
            groups.setdefault(batch_key(scn), []).append((row, scn))
        else:
            traj, _ = simulate(scn, track_commands=True)
            results[i] = {"row": i, "status": "ok", **figures_of(scn, traj)}
    for members in groups.values():
        trajs = simulate_batch([scn for _, scn in members])
        for (row, scn), traj in zip(members, trajs):
            results[row.index] = {"row": row.index, "status": "ok", **figures_of(scn, traj)}
    return [results[i] for i in indices]


def chunks(sweep: Sweep, todo: Iterable[int]) -> list[list[int]]:
    """The rows to run, cut so that a chunk's samples fit CHUNK_SAMPLE_BYTES and its robots CHUNK_MAX_COLUMNS
    (sized on the base scenario; rows that vary the duration or the sampling are sized on the base too)."""
    base = parse_scenario_text(sweep.base_toml)
    todo = list(todo)
    m = len(base.robots)
    sample_bytes = len(base.record_steps()) * m * 3 * 8
    per = max(1, min(CHUNK_SAMPLE_BYTES // sample_bytes, CHUNK_MAX_COLUMNS // m))
    return [todo[i:i + per] for i in range(0, len(todo), per)]


def run_rows(sweep: Sweep, todo: list[int], *, workers: int, submit: Callable | None = None,
             done: Callable[[list[dict]], None]) -> None:
    """Run rows `todo`, `done(results)` called with each chunk's as it finishes. Local processes by default
    (`workers`; 1: in this process), or `submit(fn, *args) -> future` (a Dask client's)."""
    definition = sweep.to_json()
    parts = chunks(sweep, todo)
    if workers > 1 and submit is None and len(parts) < workers:  # enough chunks to keep every worker busy
        per = max(1, math.ceil(len(todo) / workers))
        parts = [todo[i:i + per] for i in range(0, len(todo), per)]
    if submit is None and workers <= 1:
        for part in parts:
            done(run_chunk(definition, part))
        return
    if submit is None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from concurrent.futures.process import BrokenProcessPool

        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = [pool.submit(run_chunk, definition, part) for part in parts]
            try:
                for f in as_completed(futures):
                    done(f.result())
            except BrokenProcessPool:
                raise SweepError(WORKERS_BROKE) from None
        return
    from dask.distributed import as_completed as dask_completed

    futures = [submit(run_chunk, definition, part) for part in parts]
    for f in dask_completed(futures):
        done(f.result())
