"""A sweep's results: sweep.csv (a row per run, written as chunks finish, sorted at the end), the printed table
of the best and worst rows, and the plots (matplotlib, imported only to draw them)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from swarm.sweeps.run import FIGURES
from swarm.sweeps.spec import Sweep

CSV_NAME, JSON_NAME = "sweep.csv", "sweep.json"
TABLE_ROWS = 5  # best and worst rows printed
HIGHER_IS_BETTER = ("min_distance",)  # the others are errors, times and commands: lower is better


def columns(sweep: Sweep, extra: list[str]) -> list[str]:
    """sweep.csv's columns; `extra`: the figures beyond FIGURES its scenario has (swarm.sweeps.run.extra_figures)."""
    return ["row", *(v.path for v in sweep.vary), "seed", "status", *FIGURES, *extra]


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)  # every bit: a row equals `swarm simulate` of its scenario
    if isinstance(v, tuple):
        return "[" + ", ".join(_cell(x) for x in v) + "]"
    return str(v)


def csv_line(sweep: Sweep, result: dict, cols: list[str]) -> list[str]:
    row = sweep.rows[result["row"]]
    values = {"row": row.index, "seed": row.seed, **{v.path: x for v, x in zip(sweep.vary, row.values)}, **result}
    return [_cell(values.get(c)) for c in cols]


class CsvOut:
    """sweep.csv, appended to as results come in (a sweep stopped midway keeps its rows)."""

    def __init__(self, path: Path, cols: list[str]):
        self.path, self.cols = path, cols
        fresh = not path.exists()
        self.f = path.open("a", newline="", encoding="utf-8")
        self.w = csv.writer(self.f)
        if fresh:
            self.w.writerow(cols)
            self.f.flush()

    def write(self, lines: list[list[str]]) -> None:
        self.w.writerows(lines)
        self.f.flush()

    def close(self) -> None:
        self.f.close()


def finished_rows(path: Path, cols: list[str]) -> dict[int, list[str]]:
    """The rows already in a sweep.csv (a torn last line, from a sweep stopped while writing, is left out)."""
    if not path.exists():
        return {}
    with path.open(newline="", encoding="utf-8") as f:
        lines = list(csv.reader(f))
    if not lines or lines[0] != cols:
        return {}
    out = {}
    for line in lines[1:]:
        if len(line) == len(cols) and line[0].isdigit() and line[cols.index("status")]:
            out[int(line[0])] = line
    return out


def rewrite_sorted(path: Path, cols: list[str]) -> list[list[str]]:
    rows = finished_rows(path, cols)
    lines = [rows[k] for k in sorted(rows)]
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(cols)
        w.writerows(lines)
    return lines


def _value(cell: str) -> float:
    return math.nan if cell == "" else float(cell)


def table(cols: list[str], lines: list[list[str]], figure: str, varied: list[str]) -> str:
    """The best and worst rows by `figure` (ok rows only), and the invalid ones counted."""
    k = cols.index(figure)
    ok = [ln for ln in lines if ln[cols.index("status")] == "ok"]
    invalid = len(lines) - len(ok)
    sign = -1.0 if figure in HIGHER_IS_BETTER else 1.0
    ranked = sorted(ok, key=lambda ln: (math.isnan(_value(ln[k])), sign * _value(ln[k])))
    head = ["row", *varied, "seed", figure]
    idx = [cols.index(c) for c in head]
    widths = [max(len(h), 12) for h in head]

    shown = {cols.index(c) for c in varied}

    def cell(ln, i: int) -> str:
        if i == k:
            return f"{_value(ln[i]):.6g}" if ln[i] else "never"
        if i in shown and ln[i] and not ln[i].startswith("["):
            return f"{_value(ln[i]):.6g}"  # 0.6000000000000001 (a range's value) reads 0.6; the csv keeps every bit
        return ln[i]

    def fmt(ln):
        return "  ".join(cell(ln, i)[:max(w, 24)].rjust(w) for i, w in zip(idx, widths))

    out = ["  ".join(h.rjust(w) for h, w in zip(head, widths))]
    if len(ranked) <= 2 * TABLE_ROWS:
        out += ["every row, best first:"] + [fmt(ln) for ln in ranked]
    else:
        out += ["best:"] + [fmt(ln) for ln in ranked[:TABLE_ROWS]]
        out += ["worst:"] + [fmt(ln) for ln in ranked[-TABLE_ROWS:]]
    out.append(f"{len(ok)} rows ran, {invalid} invalid as scenarios")
    return "\n".join(out)


def plots(out: Path, sweep: Sweep, cols: list[str], lines: list[list[str]], figure: str) -> list[Path]:
    """A heatmap of `figure` over the first two varied fields (mean over seeds) and the same as lines, box plots of it over the seeds
    for each value of the first, and the settled fraction (formation) per value of each varied field. Four small
    figures written one after another (matplotlib's calls, no logic between them): over 60 lines, not worth a
    function each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [ln for ln in lines if ln[cols.index("status")] == "ok"]
    scalar = [v.path for v in sweep.vary if all(not isinstance(x, tuple) for x in v.values)]
    name = {v.path: v.name for v in sweep.vary}  # the axis labels: the user's, or made from the path
    k = cols.index(figure)
    written = []

    def save(fig, name):
        path = out / name
        fig.tight_layout()
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)

    if len(scalar) >= 2 and ok:
        a, b = scalar[:2]
        xs = sorted({float(ln[cols.index(a)]) for ln in ok})
        ys = sorted({float(ln[cols.index(b)]) for ln in ok})
        grid = np.full((len(ys), len(xs)), np.nan)
        for iy, y in enumerate(ys):
            for ix, x in enumerate(xs):
                vals = [_value(ln[k]) for ln in ok if float(ln[cols.index(a)]) == x and float(ln[cols.index(b)]) == y]
                if vals:
                    grid[iy, ix] = np.nanmean(vals) if not all(math.isnan(v) for v in vals) else np.nan
        fig, ax = plt.subplots(figsize=(6.4, 4.8))
        im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
        ax.set_xticks(range(len(xs)), [f"{x:g}" for x in xs], rotation=45)
        ax.set_yticks(range(len(ys)), [f"{y:g}" for y in ys])
        ax.set_xlabel(name[a])
        ax.set_ylabel(name[b])
        annotate_cells(ax, im, grid, blank="never" if figure.startswith("settling") else "diverged")
        fig.colorbar(im, ax=ax, label=figure + " (mean over seeds)")
        save(fig, "heatmap.png")
        fig, ax = plt.subplots(figsize=(6.4, 4.8))  # the same, as one line per value of the second field
        for iy, y in enumerate(ys):
            ax.plot(xs, grid[iy], "o-", label=f"{name[b]} = {y:g}")
        finite = grid[np.isfinite(grid) & (grid > 0)]
        if finite.size and finite.max() > 100 * finite.min():
            ax.set_yscale("log")
        ax.set_xlabel(name[a])
        ax.set_ylabel(figure + " (mean over seeds)")
        ax.grid(alpha=0.3, which="both")
        ax.legend()
        save(fig, "lines.png")
    if sweep.perturb is not None and scalar and ok:
        a = scalar[0]
        xs = sorted({float(ln[cols.index(a)]) for ln in ok})
        data = [[_value(ln[k]) for ln in ok if float(ln[cols.index(a)]) == x and ln[k]] for x in xs]
        fig, ax = plt.subplots(figsize=(6.4, 4.8))
        ax.boxplot(data, tick_labels=[f"{x:g}" for x in xs])
        ax.set_xlabel(name[a])
        ax.set_ylabel(f"{figure} over {sweep.seeds} seeds")
        ax.grid(alpha=0.3)
        save(fig, "seeds_boxplot.png")
    if scalar and ok:
        fig, axes = plt.subplots(1, len(scalar), figsize=(4.0 * len(scalar), 3.6), squeeze=False)
        s = cols.index("settling_formation")
        for ax, a in zip(axes[0], scalar):
            xs = sorted({float(ln[cols.index(a)]) for ln in ok})
            frac = [np.mean([ln[s] != "" for ln in ok if float(ln[cols.index(a)]) == x]) for x in xs]
            ax.bar(range(len(xs)), frac)
            ax.set_xticks(range(len(xs)), [f"{x:g}" for x in xs], rotation=45)
            ax.set_ylim(0, 1)
            ax.set_xlabel(name[a])
            ax.set_ylabel("settled fraction (formation, 0.05 m)")
        save(fig, "settled_fraction.png")
    return written


HEATMAP_ANNOTATE_MAX = 400  # cells: more than this and their numbers would not be legible


def annotate_cells(ax, im, grid: np.ndarray, blank: str) -> None:
    """Each heatmap cell's value written in it (3 significant digits; `blank` for a cell with no value: a settling
    time that never came, a run that diverged), dark on a light cell and light on a dark one."""
    if grid.size > HEATMAP_ANNOTATE_MAX:
        return
    small = min(9.0, max(5.0, 60.0 / max(grid.shape)))
    for (iy, ix), v in np.ndenumerate(grid):
        if np.isfinite(v):
            r, g, b, _ = im.cmap(im.norm(v))
            light = 0.299 * r + 0.587 * g + 0.114 * b > 0.5
            ax.text(ix, iy, f"{v:.3g}", ha="center", va="center", fontsize=small, color="black" if light else "white")
        else:
            ax.text(ix, iy, blank, ha="center", va="center", fontsize=small, color="0.4")
