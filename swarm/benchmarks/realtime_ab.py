"""Benchmark: the realtime cost of a change, judged against another commit in alternating runs.

    python -m swarm.benchmarks.realtime_ab BASE [THIS] [--pairs 6] [--seconds 8] [--scenario paper-fixed]
                                           [--measure run|window] [--mode realtime|lockstep]

BASE (and THIS, by default this working tree) is a git revision (a commit, a tag, `HEAD~3`); it is exported with
`git archive` into a temporary folder, and each round runs `swarm run SCENARIO --mode realtime --viewer none` once
from each, in alternating order (A B, B A, ...), so that the machine's drift from minute to minute falls on both. Each
run is measured from /proc over a window in the middle of its stepping (from --warm seconds after the launcher
says everything joined, for --window seconds): the CPU time of the launcher's whole process tree (its router,
the topology manager, the reference, the robots) per robot-step, the robots stepping at 1/dt. Prints each run,
then per side the mean and the spread, and the ratio of the means with the ratio of each pair; the window's CPU
per process (robots, router, launcher, topology manager, reference) shows where a difference lies. `--mode
lockstep` compares the whole run's CPU per robot-step and its steps per second instead.

Judge a change by several pairs, never one: on a 2-core machine one run can be 20 % off its neighbours.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
from pathlib import Path

from swarm.benchmarks.realtime_speed import cpu_seconds

JOINED_LINE = "processes joined"  # the launcher's status line just before its start signal (every version)


def export(rev: str, into: Path) -> Path:
    """The tree of `rev` (git archive) in a folder of its own under `into`."""
    root = Path(__file__).resolve().parents[2]
    tree = into
    tree.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(root), "archive", "--format=tar", rev], check=True,
                             capture_output=True).stdout
    tar_path = into.with_suffix(".tar")
    tar_path.write_bytes(archive)
    with tarfile.open(tar_path) as tar:
        tar.extractall(tree, filter="data")
    tar_path.unlink()
    return tree


def descendants(pid: int) -> list[int]:
    """`pid` and every process below it (by parent pid)."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d.name))
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(children.get(p, ()))
    return out


ROLES = (("agent", "robots"), ("router", "router"), ("topology", "topology"), ("reference", "reference"),
         ("forkserver", "forkserver"))


def role_of(pid: int) -> str:
    """Which process of a run `pid` is, from its command line (the launcher: none of the others)."""
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return "gone"
    return next((name for word, name in ROLES if f" {word} " in f" {cmd} " or f".{word} " in cmd), "launcher")


def cpu_by_role(pids: list[int]) -> dict[str, float]:
    out: dict[str, float] = {}
    for pid in pids:
        role = role_of(pid)
        out[role] = out.get(role, 0.0) + cpu_seconds([pid])
    return out


def measured(tree: Path, scenario: str, seconds: float, warm_s: float, window_s: float, mode: str = "realtime") -> dict:
    """One run of `scenario` from `tree`: CPU per robot-step over the window (realtime) and over the whole run,
    its cores, its pace (realtime) or its steps per second (lockstep)."""
    from swarm.scenarios import load_scenario

    scn = load_scenario(scenario).with_duration(seconds)
    env = {**os.environ, "PYTHONPATH": str(tree)}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    with tempfile.TemporaryDirectory() as out:
        p = subprocess.Popen([sys.executable, "-m", "swarm", "run", scenario, "--mode", mode, "--duration",
                              str(seconds), "--viewer", "none", "--json", "--out", out], cwd=tree, env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        joined = threading.Event()
        err: list[str] = []

        def read_err() -> None:
            for line in p.stderr:
                err.append(line)
                if JOINED_LINE in line:
                    joined.set()

        reader = threading.Thread(target=read_err, daemon=True)
        reader.start()
        readings = []
        if joined.wait(120) and mode == "realtime":
            time.sleep(warm_s)  # ok-sleep: a benchmark's measuring window, not a wait for readiness
            for _ in range(2):
                pids = descendants(p.pid)
                readings.append((time.monotonic(), cpu_seconds(pids), cpu_by_role(pids)))
                if not readings[1:]:
                    time.sleep(window_s)  # ok-sleep: the window itself
        stdout, _ = p.communicate(timeout=300)
        reader.join(timeout=10)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    total_cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if p.returncode != 0 or (mode == "realtime" and len(readings) < 2):
        raise SystemExit(f"error: the run from {tree} failed ({p.returncode}): {''.join(err[-5:])}")
    metrics = json.loads(stdout.strip().splitlines()[-1])
    total = total_cpu / (scn.steps * len(scn.robots)) * 1e6
    if mode == "lockstep":
        return {"total_per_robot_step_us": total, "steps_per_second": metrics["steps_per_second"]}
    (t0, c0, r0), (t1, c1, r1) = readings
    robot_steps = (t1 - t0) / scn.dt * len(scn.robots)
    return {"cpu_per_robot_step_us": (c1 - c0) / robot_steps * 1e6, "cores": (c1 - c0) / (t1 - t0),
            "by_role_us": {k: (r1.get(k, 0.0) - r0.get(k, 0.0)) / robot_steps * 1e6 for k in r1 if k != "gone"},
            "total_per_robot_step_us": total,
            "pace": metrics.get("pace"), "late_fraction": metrics.get("late_fraction")}


MEASURES = {"run": ("total_per_robot_step_us", "the whole run's"), "window": ("cpu_per_robot_step_us", "the window's")}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("base", help="the git revision to compare with")
    p.add_argument("this", nargs="?", default=None, help="the revision compared (default: this working tree)")
    p.add_argument("--pairs", type=int, default=6)
    p.add_argument("--seconds", type=float, default=8.0, help="simulated (and wall) seconds of each run")
    p.add_argument("--warm", type=float, default=1.5, help="seconds after the join before the window opens")
    p.add_argument("--window", type=float, default=5.0, help="seconds measured")
    p.add_argument("--scenario", default="paper-fixed")
    p.add_argument("--mode", choices=("realtime", "lockstep"), default="realtime",
                   help="lockstep: the whole run's CPU per robot-step and its steps per second")
    p.add_argument("--measure", choices=MEASURES, default="run",
                   help="what the summary compares: the whole run's CPU (start-up and end included: right when "
                        "a machine cannot hold the pace) or the window's (the robots stepping at 1/dt)")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        sides = {"base": export(a.base, Path(d) / "base"),
                 "this": Path(__file__).resolve().parents[2] if a.this is None else export(a.this, Path(d) / "this")}
        names = {"base": a.base, "this": a.this or "working tree"}
        runs: dict[str, list[dict]] = {"base": [], "this": []}
        for i in range(a.pairs):
            order = ("base", "this") if i % 2 == 0 else ("this", "base")
            for side in order:
                r = measured(sides[side], a.scenario, a.seconds, a.warm, a.window, a.mode)
                runs[side].append(r)
                if a.mode == "lockstep":
                    print(f"pair {i + 1} {side:4s} ({names[side]}): whole run {r['total_per_robot_step_us']:6.1f} us "
                          f"CPU per robot-step; {r['steps_per_second']:.0f} steps/s", flush=True)
                    continue
                print(f"pair {i + 1} {side:4s} ({names[side]}): whole run {r['total_per_robot_step_us']:6.1f} us "
                      f"CPU per robot-step; window {r['cpu_per_robot_step_us']:6.1f} us, {r['cores']:.2f} cores; "
                      f"pace {r['pace']:.3f}, late {r['late_fraction']:.0%}; window by process: "
                      + ", ".join(f"{k} {v:.0f}" for k, v in sorted(r["by_role_us"].items())), flush=True)
    key, what = MEASURES["run" if a.mode == "lockstep" else a.measure]
    cost = {s: [r[key] for r in rs] for s, rs in runs.items()}
    print(f"{what} CPU of the process tree per robot-step, {a.scenario} {a.mode}, {a.seconds:g} s:")
    for side, xs in cost.items():
        print(f"{side:4s} ({names[side]}): mean {statistics.mean(xs):.1f} us, min {min(xs):.1f}, max {max(xs):.1f}"
              + (f", stdev {statistics.stdev(xs):.1f}" if len(xs) > 1 else ""))
    for side, rs in runs.items() if a.mode == "realtime" else ():
        roles = sorted({k for r in rs for k in r["by_role_us"]})
        print(f"{side:4s} window by process, mean us per robot-step: "
              + ", ".join(f"{k} {statistics.mean(r['by_role_us'].get(k, 0.0) for r in rs):.1f}" for k in roles))
    ratios = [t / b for t, b in zip(cost["this"], cost["base"])]
    print(f"this / base: {statistics.mean(cost['this']) / statistics.mean(cost['base']):.3f} of the means; pairs "
          f"{', '.join(f'{r:.3f}' for r in ratios)}; this cheaper in {sum(r < 1 for r in ratios)} of {len(ratios)}")


if __name__ == "__main__":
    main()
