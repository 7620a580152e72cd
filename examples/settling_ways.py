"""The two ways `range-limited` converges: its start perturbed by a tiny amount, in simulate, per barrier gain.

    python examples/settling_ways.py [--starts 24] [--gains 2,3,4,5,8] [--seed 1] [--duration 90]

Each start moves every robot's x, y and theta by a normal draw times a scale drawn log-uniform in [1e-9, 1e-2]
(m, rad); the same starts for every gain. A row per gain: the formation's settling times grouped (how many starts
settled in each group), the worst final formation error and the disconnected samples over all starts. On
2026-12-24 (the 2-core VM, 24 starts): gain 2 (the default) settled 17 starts at 41 s and 7 at 76-78 s, every start
within 0.049 m at 90 s and connected at every sample; no gain removes the slow way (gain 3: 9 slow, 4: 2, 5: 4,
8: 21). A realtime run is such a perturbed run (docs/communication.md, 'Realtime').
"""

import argparse
import dataclasses

import numpy as np

import swarm


def perturbed(scn, rng):
    scale = 10 ** rng.uniform(-9, -2)
    robots = tuple(dataclasses.replace(r, initial=tuple(float(v + scale * rng.normal()) for v in r.initial))
                   for r in scn.robots)
    return dataclasses.replace(scn, robots=robots)


def ways_of(times: list[float], gap_s: float = 5.0) -> list[str]:
    """Sorted settling times grouped where they lie within gap_s of the next: 'lo-hi (count)'."""
    groups: list[list[float]] = []
    for t in times:
        if groups and t - groups[-1][-1] <= gap_s:
            groups[-1].append(t)
        else:
            groups.append([t])
    return [f"{g[0]:.0f}{'' if round(g[0]) == round(g[-1]) else f'-{g[-1]:.0f}'} ({len(g)})" for g in groups]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=24, help="perturbed starts per gain")
    parser.add_argument("--gains", default="2,3,4,5,8", help="the connectivity barrier's gains [1/s], comma-separated")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")
    a = parser.parse_args()
    base = swarm.scenario("range-limited")
    if a.duration is not None:
        base = base.with_duration(a.duration)
    print(f"range-limited, {a.starts} starts perturbed by 1e-9 to 1e-2, {base.duration:g} s:")
    for gain in (float(g) for g in a.gains.split(",")):
        scn, rng = base.replace("communication.gain", gain), np.random.default_rng(a.seed)
        settled, worst, split = [], 0.0, 0
        for _ in range(a.starts):
            run = perturbed(scn, rng)
            m = swarm.simulate(run).metrics
            settled.append(m["settling_time"]["formation"])
            worst = max(worst, m["final"]["formation_error"])
            split += m["communication"]["disconnected_steps"]
        done = sorted(t for t in settled if t is not None)
        ways = [f"settled at {' and '.join(ways_of(done))} s"] if done else []
        ways += [f"{settled.count(None)} never"] if None in settled else []
        print(f"  gain {gain:g}: {', '.join(ways)}; worst final formation error {worst:.3f} m; disconnected "
              f"samples {split}")


if __name__ == "__main__":
    main()
