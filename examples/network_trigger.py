"""Event-triggered sending: how many messages the robots can save, and what it costs in error.

    python examples/network_trigger.py [--duration 60] [--out network-trigger.png]

paper-fixed with a boundary layer of 0.1, its network modelled (`[network]`): each robot sends its exchanged
values only when one moved more than the threshold from what it last sent (or after 200 silent steps). A sweep
over the threshold, batched in one vectorised run, gives the messages sent against the final errors.
"""

import argparse
from pathlib import Path

import swarm

THRESHOLDS = [0.0, 0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")
    parser.add_argument("--out", type=Path, default=Path("network-trigger.png"), help="the figure (PNG)")
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args()

    scn = swarm.scenario("paper-fixed").replace({
        "gains.boundary_layer": 0.1,
        "network": {"trigger": {"threshold": 0.0, "max_silence_steps": 200}}})
    rows = swarm.sweep(scn, duration=args.duration, vary={"network.trigger.threshold": THRESHOLDS},
                       workers=args.workers)
    print(f"{'threshold':>10} {'sent':>8} {'formation [m]':>14} {'centroid [m]':>13}")
    for r in rows:
        print(f"{r['network.trigger.threshold']:10g} {r['sent_fraction']:8.2%} {r['final_formation_error']:14.3g} "
              f"{r['final_centroid_error']:13.3g}")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    sent = [r["sent_fraction"] for r in rows]
    for key, label in (("final_formation_error", "formation error (4)"), ("final_centroid_error",
                                                                         "centroid error (6)-(7)")):
        ax.loglog(sent, [max(r[key], 1e-6) for r in rows], "o-", label=f"final {label} [m]")
    for r, x in zip(rows, sent):
        ax.annotate(f"{r['network.trigger.threshold']:g}", (x, max(r["final_formation_error"], 1e-6)),
                    textcoords="offset points", xytext=(4, 4), fontsize=7)
    ax.set_xlabel("messages sent, of one per robot and step")
    ax.set_ylabel("[m] at the end of the run")
    ax.set_title("paper-fixed, boundary layer 0.1: the trigger's threshold (labels)", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(args.out, dpi=100)
    print(args.out)


if __name__ == "__main__":  # the sweep's worker processes import this file: run only as a script
    main()
