"""The paper's figures, from Python: its fixed-graph (Figs. 3-6) and switching-graph (Figs. 8-11) simulations.

    python examples/paper_figures.py [--out figures] [--duration 60]

Each scenario is simulated in this process (a few seconds), its figures written as PNG files, and the errors of the
paper's claims (4)-(7) printed; `swarm report` draws the same figures from a run folder.
"""

import argparse
from pathlib import Path

import swarm


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("figures"), help="folder of the PNG files")
    parser.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's, 60)")
    args = parser.parse_args()

    for name in ("paper-fixed", "paper-switching"):
        result = swarm.simulate(swarm.scenario(name), duration=args.duration)
        print(f"{name}: final errors: centroid {result.final_centroid_error:.4f} m, heading "
              f"{result.final_heading_error:.4f} rad, formation {result.final_formation_error:.4f} m "
              f"({result.steps_per_second:,.0f} steps/s)")
        folder = args.out / name
        folder.mkdir(parents=True, exist_ok=True)
        for key, fig in result.figures().items():
            fig.savefig(folder / f"{key}.png", dpi=100)
            print(f"  {folder / key}.png")


if __name__ == "__main__":  # the sweep's worker processes import this file: run only as a script
    main()
