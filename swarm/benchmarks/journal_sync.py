"""Benchmark: what `--journal-sync checkpoint` costs a lockstep run, against the default (fsync at the end only).

    python -m swarm.benchmarks.journal_sync [--steps 6000] [--pairs 3] [--dir DIR]

paper-fixed (5 robots) in lockstep, alternating runs with `--journal-sync end` and `checkpoint` (`--pairs` of
each, so that a drift of the machine falls on both), each in a fresh run folder under `--dir` (default: a
temporary folder; give one on the disk whose cost matters); steps/s of each, the fsyncs made, and the median
ratio. Beside them, in the same run, the disk's own fsync of a small append in that folder (its latency sets the
cost: one fsync per checkpoint the whole team has, every record step).
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from agents.launcher.config import RunConfig
from agents.launcher.launcher import Launcher
from swarm.metrics import run_metrics
from swarm.scenarios import load_scenario


def fsync_latency_s(folder: Path, n: int = 50) -> float:
    """The median time of an append of 200 bytes and its fsync, in `folder`."""
    path = folder / "fsync-probe"
    times = []
    with open(path, "ab") as f:
        for _ in range(n):
            f.write(b"x" * 200)
            t = time.perf_counter()
            f.flush()
            os.fsync(f.fileno())
            times.append(time.perf_counter() - t)
    path.unlink()
    return statistics.median(times)


def one_run(steps: int, sync: str, folder: Path) -> tuple[float, int]:
    scn = load_scenario("paper-fixed").with_duration(steps * 0.001)
    out = Path(tempfile.mkdtemp(dir=folder))
    traj, wall, extras = Launcher(RunConfig(scn, out, journal_sync=sync)).run()
    m = run_metrics(scn, traj, mode="lockstep", wall_seconds=wall, **extras)
    return m["steps_per_second"], m["journal_syncs"]


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--pairs", type=int, default=3)
    p.add_argument("--dir", type=Path, default=None, help="where the run folders go (default: a temporary folder)")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory(dir=a.dir) as d:
        folder = Path(d)
        print(f"fsync of a 200-byte append in {a.dir or tempfile.gettempdir()}: {fsync_latency_s(folder) * 1e3:.2f} ms "
              f"(median of 50)", flush=True)
        rates: dict[str, list[float]] = {"end": [], "checkpoint": []}
        for _ in range(a.pairs):
            for sync in rates:
                rate, syncs = one_run(a.steps, sync, folder)
                rates[sync].append(rate)
                print(f"  --journal-sync {sync:10s}: {rate:7,.0f} steps/s, {syncs} fsyncs during the run", flush=True)
        end, ckpt = statistics.median(rates["end"]), statistics.median(rates["checkpoint"])
        print(f"median: {end:,.0f} steps/s at the end only, {ckpt:,.0f} at every checkpoint: {ckpt / end:.2f} x",
              flush=True)


if __name__ == "__main__":
    main()
