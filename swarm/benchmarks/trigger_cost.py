"""Benchmark: what [network]'s trigger saves in realtime, CPU per robot-step with it against without, measured here.

    python -m swarm.benchmarks.trigger_cost [--seconds 8] [--pairs 2] [--rates 1000 100]

For each rate, paper-fixed with a boundary layer of 0.1 (the suite's realtime scenario, at dt = 1 / rate) runs in
realtime without a trigger and with one, alternately (`--pairs` of each, so that a drift of the machine falls on
both), each measured over the middle of its run from /proc (the process tree: launcher with its router, topology
manager, reference, robots; `realtime_speed.measured_run`). Beside them, the floor: the bare zenoh exchange paced at
the same rate (what any realtime robot of this design pays for its messages), measured in the same run. Prints,
per run, the CPU per robot-step, the share of messages sent, the pace and the final errors; then the ratio of the
medians.
"""

from __future__ import annotations

import argparse
import statistics

from swarm.benchmarks.exchange import exchange_run
from swarm.benchmarks.realtime_speed import measured_run
from swarm.scenarios import load_scenario

THRESHOLDS = {1000: 0.01, 100: 0.1}  # per rate: 5x fewer messages or more in simulate, errors within 2x (docs)
SILENCE_STEPS = 200  # max_silence_steps (the docs' tables' silence)


def scenario(rate: float, seconds: float, threshold: float | None):
    scn = load_scenario("paper-fixed").replace({"dt": 1.0 / rate, "gains.boundary_layer": 0.1}).with_duration(
        seconds)
    if threshold is None:
        return scn
    return scn.replace("network", {"trigger": {"threshold": threshold,
                                               "max_silence_steps": SILENCE_STEPS}})


def one_run(rate: float, seconds: float, threshold: float | None) -> float:
    scn = scenario(rate, seconds, threshold)
    m, cpu = measured_run(scn, "realtime", warm_s=0.25 * seconds)
    net = m.get("network")
    share = 1.0 if net is None else sum(r["sent"] for r in net.values()) / max(
        1, sum(r["sent"] + r["suppressed"] for r in net.values()))
    f = m["final"]
    label = "no trigger" if threshold is None else f"trigger {threshold:g}"
    print(f"  {rate:5g} Hz, {label:14s}: {cpu * 1e6:5.0f} us CPU per robot-step, {m['cores']:.2f} cores, "
          f"sent {share:6.1%}, pace {m['pace']:.3f}, late {m['late_fraction']:.0%}, final centroid "
          f"{f['centroid_error']:.4f} m, formation {f['formation_error']:.4f} m", flush=True)
    return cpu


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=8.0, help="simulated (and wall) seconds of each run")
    p.add_argument("--pairs", type=int, default=2, help="alternating runs without and with the trigger")
    p.add_argument("--rates", type=float, nargs="+", default=[1000.0, 100.0])
    a = p.parse_args(argv)
    for rate in a.rates:
        threshold = THRESHOLDS.get(int(rate), 0.01)
        floor = exchange_run(5, max(2, round(a.seconds * rate / 2)), "thread", rate=rate)
        print(f"{rate:g} Hz: floor, the bare exchange paced at {rate:g} Hz: {floor['cpu_per_step'] * 1e6:.0f} us CPU "
              f"per process-step, pace {floor['pace']:.3f}", flush=True)
        plain, trig = [], []
        for _ in range(a.pairs):
            plain.append(one_run(rate, a.seconds, None))
            trig.append(one_run(rate, a.seconds, threshold))
        mp, mt = statistics.median(plain), statistics.median(trig)
        print(f"{rate:g} Hz: median {mp * 1e6:.0f} us without, {mt * 1e6:.0f} us with the trigger {threshold:g}: "
              f"{mp / mt:.2f} x less CPU per robot-step; the floor {floor['cpu_per_step'] * 1e6:.0f} us "
              f"(without: {mp / floor['cpu_per_step']:.2f} x the floor, with: {mt / floor['cpu_per_step']:.2f} x)",
              flush=True)


if __name__ == "__main__":
    main()
