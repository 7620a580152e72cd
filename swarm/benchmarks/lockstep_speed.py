"""Benchmark: lockstep `swarm run` against a bare zenoh lockstep exchange, both measured here, now.

    python -m swarm.benchmarks.lockstep_speed [--steps 6000] [--sizes 5 20 50] [--rounds 3]

For each size N: the bare exchange (N processes on a chain, ~100-byte msgpack per step, no control work, all
clients of one router on loopback) and a lockstep `swarm run` of N robots on a chain (for N = 5, `paper-fixed`
itself), supervised as by default (`--on-failure restart`: the launcher keeps the robots' checkpoints) and not
(`fail`). The bare exchange runs twice: with its callbacks on zenoh's network thread (`direct`, the baseline the
target was set against) and on callback threads (`thread`, how the swarm's processes subscribe; see
`swarm.benchmarks.exchange`). Prints steps/s of each, the ratio of the supervised run to the direct bare exchange
(target: at least 0.85) and to the thread one, the cost of supervision (target: at most 10 %), the robot
processes' peak memory (target: under 50 MB) and how long the swarm took from launch to its first step (target:
under 3 s for 50); and the cost of the run folder's journal, written as the run goes, against the same run whose
journal writes nothing (target: at most 5 %)."""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from agents.launcher import launcher as launcher_module
from agents.launcher.config import RunConfig
from agents.launcher.journal import Journal
from agents.launcher.launcher import Launcher
from swarm.benchmarks.exchange import bare_exchange
from swarm.generate import generate_scenario_data
from swarm.metrics import run_metrics
from swarm.scenarios import load_scenario, parse_scenario_data


def chain_scenario(n: int, steps: int):
    if n == 5:
        return load_scenario("paper-fixed").with_duration(steps * 0.001)
    doc = generate_scenario_data(n, duration_s=steps * 0.001)
    doc["topology"]["graphs"] = {"chain": [[i, i + 1] for i in range(1, n)]}
    doc["name"] = f"chain-{n}"
    return parse_scenario_data(doc)


class _Unwritten(Journal):
    """The baseline of the run folder's cost: a journal that takes every record and writes none."""

    def append(self, kind, payload) -> None:
        pass


def swarm_lockstep(scn, on_failure: str = "restart", journal: bool = True) -> dict:
    with tempfile.TemporaryDirectory() as d:
        launcher = Launcher(RunConfig(scn, Path(d), on_failure=on_failure))
        saved = launcher_module.Journal
        launcher_module.Journal = saved if journal else _Unwritten
        try:
            traj, wall, extras = launcher.run()
        finally:
            launcher_module.Journal = saved
    return run_metrics(scn, traj, mode="lockstep", wall_seconds=wall, **extras)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--sizes", type=int, nargs="+", default=[5, 20, 50])
    p.add_argument("--rounds", type=int, default=3, help="alternating rounds per size; the best of each is shown")
    a = p.parse_args(argv)
    print(f"{'robots':>6} {'bare steps/s':>13} {'swarm steps/s':>14} {'ratio':>6} {'bare thread':>12} {'ratio':>6} "
          f"{'unsupervised':>13} {'cost':>6} {'unjournaled':>12} {'cost':>6} {'robot MB':>9} {'to first step':>14}")
    for n in a.sizes:
        steps = a.steps if n <= 5 else max(300, a.steps * 5 // n)
        bare, bare_thread, runs, plain, unjournaled = [], [], [], [], []
        for _ in range(a.rounds):  # alternate, so that a noisy moment hits all five
            bare.append(bare_exchange(n, steps))
            bare_thread.append(bare_exchange(n, steps, "thread"))
            runs.append(swarm_lockstep(chain_scenario(n, steps)))
            plain.append(swarm_lockstep(chain_scenario(n, steps), on_failure="fail"))
            unjournaled.append(swarm_lockstep(chain_scenario(n, steps), journal=False))
        best = max(m["steps_per_second"] for m in runs)
        best_plain = max(m["steps_per_second"] for m in plain)
        best_unjournaled = max(m["steps_per_second"] for m in unjournaled)
        print(f"{n:>6} {max(bare):>13,.0f} {best:>14,.0f} {best / max(bare):>6.2f} {max(bare_thread):>12,.0f} "
              f"{best / max(bare_thread):>6.2f} {best_plain:>13,.0f} "
              f"{1 - best / best_plain:>6.1%} {best_unjournaled:>12,.0f} {1 - best / best_unjournaled:>6.1%} "
              f"{max(m['max_robot_rss_mb'] for m in runs):>9.1f} "
              f"{max(m['startup_seconds'] for m in runs):>12.2f} s", flush=True)

if __name__ == "__main__":
    main()
