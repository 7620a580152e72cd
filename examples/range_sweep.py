"""Range-limited communication: where the formation stops working as the radios' range shrinks, with and without
the filter that keeps the graph connected.

    python examples/range_sweep.py [--ranges 0.66:1.3:9] [--seeds 4] [--duration 90] [--out range-sweep.png]

The built-in `range-limited` (six robots unfolding from a cluster into a line 0.45 m apart, hysteresis 0.2 m),
over the range, each range from `--seeds` starts perturbed by 1 cm and 0.05 rad, with `maintain` on and off. The
least range the pattern allows is 0.45 + 0.2 = 0.65 m (range - hysteresis must reach a neighbour in the line).
"""

import argparse
from pathlib import Path

import numpy as np

import swarm


def ranges_of(text: str) -> list[float]:
    start, stop, count = text.split(":")
    return [round(float(v), 4) for v in np.linspace(float(start), float(stop), int(count))]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ranges", default="0.66:1.3:9", help="START:STOP:COUNT [m]")
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")
    parser.add_argument("--out", type=Path, default=Path("range-sweep.png"), help="the figure (PNG)")
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args()

    ranges = ranges_of(args.ranges)
    base = swarm.scenario("range-limited")
    results = {}
    print(f"{'maintain':>8} {'range [m]':>9} {'formation [m]':>22} {'split':>12}")
    for maintain in (True, False):
        rows = swarm.sweep(base.replace("communication.maintain", maintain), duration=args.duration,
                           vary={"communication.range": ranges}, seeds=args.seeds, perturb_initial=(0.01, 0.05),
                           workers=args.workers)
        for r in ranges:
            mine = [row for row in rows if row["communication.range"] == r]
            form = [row["final_formation_error"] for row in mine]
            split = [row["disconnected_fraction"] for row in mine]
            results[maintain, r] = (form, split)
            print(f"{str(maintain):>8} {r:9.3g} {min(form):10.3g} - {max(form):<9.3g} {np.mean(split):12.0%}")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(6.4, 6.0), sharex=True)
    for maintain, colour in ((True, "tab:blue"), (False, "tab:red")):
        label = "maintain = true" if maintain else "maintain = false"
        form = [results[maintain, r][0] for r in ranges]
        top.semilogy(ranges, [np.median(f) for f in form], "o-", color=colour, label=label)
        top.fill_between(ranges, [min(f) for f in form], [max(f) for f in form], color=colour, alpha=0.2)
        bottom.plot(ranges, [np.mean(results[maintain, r][1]) for r in ranges], "o-", color=colour, label=label)
    top.axhline(0.05, color="grey", lw=0.8, ls="--")
    top.set_ylabel("final formation error [m]\n(median, min-max of the seeds)")
    top.legend(fontsize="small")
    top.grid(alpha=0.3, which="both")
    bottom.set_ylabel("samples with the graph split")
    bottom.set_xlabel("communication.range [m] (hysteresis 0.2 m)")
    bottom.yaxis.set_major_formatter(plt.matplotlib.ticker.PercentFormatter(1.0))
    bottom.grid(alpha=0.3)
    top.set_title(f"range-limited, {args.seeds} perturbed starts per range", fontsize=9)
    fig.tight_layout()
    fig.savefig(args.out, dpi=100)
    print(args.out)


if __name__ == "__main__":  # the sweep's worker processes import this file: run only as a script
    main()
