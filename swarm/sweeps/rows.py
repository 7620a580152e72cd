"""What `swarm.sweep` returns: one dict per variant, in row order, as sweep.csv holds them (numbers as numbers)."""

from __future__ import annotations

from pathlib import Path


class SweepRows(list):
    """A list of dicts, one per row: `row`, each varied field by its dotted path, `seed`, `status` ("ok" or
    "invalid: why") and the figures (final errors [m, rad], settling times [s] or None, the largest commands,
    with [safety] the least distance). `folder` is where it was written (None: nowhere), `plots` what was drawn."""

    def __init__(self, rows, *, columns: list[str], lines: list[list[str]], folder: Path | None = None,
                 plots: list[Path] | None = None):
        super().__init__(rows)
        self.columns, self.lines, self.folder, self.plots = columns, lines, folder, plots or []

    def dataframe(self):
        """The rows as a pandas DataFrame, columns as in sweep.csv (pandas is not a requirement of swarm: this is
        the one place that imports it)."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("SweepRows.dataframe: needs pandas (pip install pandas); the rows are a list of "
                              "dicts without it") from None
        return pd.DataFrame(list(self), columns=self.columns)


def row_dict(columns: list[str], line: list[str]) -> dict:
    """A sweep.csv line -> its dict: numbers parsed (vectors as tuples), empty cells None."""
    out = {}
    for c, cell in zip(columns, line):
        out[c] = _parse(cell) if c not in ("status",) else cell
    return out


def _parse(cell: str):
    if cell == "":
        return None
    if cell.startswith("["):
        return tuple(float(x) for x in cell[1:-1].split(","))
    try:
        return int(cell)
    except ValueError:
        pass
    try:
        return float(cell)
    except ValueError:
        return cell
