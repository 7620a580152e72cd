"""What a sweep runs: the fields it varies (by their dotted path in the scenario file), on a grid or zipped, the
seeds of random starting poses, and each row's scenario, built from the base scenario's resolved TOML document.

Everything is checked before anything runs, each problem a one-line `SweepError` naming the option and the value;
a variant that is not a valid scenario (a disconnected graph, a negative gain) is not an error of the sweep: its
row says why, and the others run.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from dataclasses import dataclass, field

import numpy as np

from swarm.scenarios import Scenario, ScenarioError, parse_scenario_data, scenario_to_toml
from swarm.scenarios.paths import FieldPathError, walk
from swarm.scenarios.paths import is_number as _is_number


class SweepError(ValueError):
    """A sweep that cannot run; the message names the option, the value and what would be valid."""


@dataclass(frozen=True)
class Vary:
    """One `--vary`: a field's dotted path, the values it takes (numbers, or lists of numbers) and the label the
    plots give it (None: one made from the path, `readable`)."""

    path: str
    values: tuple
    label: str | None = None

    @property
    def name(self) -> str:
        return self.label or readable(self.path)


@dataclass(frozen=True)
class Row:
    """One run of the sweep: its index, the value of each varied field (in `Sweep.vary` order), its seed (None:
    the scenario's own starting poses)."""

    index: int
    values: tuple
    seed: int | None


@dataclass
class Sweep:
    """The definition of a sweep, as sweep.json keeps it."""

    base_toml: str  # the resolved base scenario (duration applied)
    vary: list[Vary]
    zipped: bool = False
    seeds: int = 1
    perturb: tuple[float, float] | None = None  # (sigma_xy [m], sigma_theta [rad])
    rows: list[Row] = field(default_factory=list)

    def to_json(self) -> dict:
        return {"version": 1, "base": self.base_toml, "zip": self.zipped, "seeds": self.seeds,
                "perturb_initial": None if self.perturb is None else list(self.perturb),
                "vary": [{"field": v.path, "values": list(v.values), **({"label": v.label} if v.label else {})}
                         for v in self.vary]}

    @classmethod
    def from_json(cls, o: dict) -> Sweep:
        if not isinstance(o, dict) or o.get("version") != 1:
            raise SweepError("sweep.json: not a sweep definition of this version (expected \"version\": 1)")
        vary = [Vary(v["field"], tuple(tuple(x) if isinstance(x, list) else x for x in v["values"]), v.get("label"))
                for v in o["vary"]]
        out = cls(o["base"], vary, o["zip"], o["seeds"], None if o["perturb_initial"] is None
                  else tuple(o["perturb_initial"]))
        out.rows = make_rows(out)
        return out

    def scenario_of(self, row: Row) -> Scenario:
        """Row's scenario (ScenarioError if the variant is not a valid one)."""
        doc = tomllib.loads(self.base_toml)
        for v, value in zip(self.vary, row.values):
            apply(doc, v.path, value)
        if row.seed is not None and self.perturb is not None:
            perturb(doc, row.seed, *self.perturb)
        return parse_scenario_data(doc)

    def toml_of(self, row: Row) -> str:
        return scenario_to_toml(self.scenario_of(row))


def make_rows(sweep: Sweep) -> list[Row]:
    combos = (list(zip(*(v.values for v in sweep.vary))) if sweep.zipped
              else list(itertools.product(*(v.values for v in sweep.vary))))
    seeds = [None] if sweep.perturb is None else list(range(sweep.seeds))
    return [Row(i, combo, seed) for i, (combo, seed) in enumerate(itertools.product(combos, seeds))]


# ---- parsing the options ----------------------------------------------------------------------------------------

def _split_values(text: str) -> list[str]:
    """`1,2,[3,4,5]` -> ['1', '2', '[3,4,5]']: commas inside brackets belong to a vector."""
    out, depth, cur = [], 0, ""
    for ch in text:
        if ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    return [s.strip() for s in out]


def _number(text: str, where: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise SweepError(f"{where}: {text!r} is not a number") from None
    if not math.isfinite(x):
        raise SweepError(f"{where}: {text!r} is not a finite number")
    return x


def _range(text: str, where: str) -> list[float]:
    parts = text.split(":")
    if len(parts) != 3:
        raise SweepError(f"{where}: {text!r}: a range is START:STOP:COUNT")
    lo, hi = _number(parts[0], where), _number(parts[1], where)
    try:
        n = int(parts[2])
    except ValueError:
        n = 0
    if n < 1:
        raise SweepError(f"{where}: {text!r}: COUNT must be a whole number >= 1, got {parts[2]!r}")
    return [float(x) for x in np.linspace(lo, hi, n)]


def field_kind(path: str, base: dict) -> int:
    """0 for a number, or the length of the vector of numbers the field holds; SweepError for a path that names
    no such field of the (resolved) base scenario."""
    node, key = _walk(base, path)
    value = node[key]
    if _is_number(value):
        return 0
    if isinstance(value, list) and value and all(_is_number(x) for x in value):
        return len(value)
    raise SweepError(f"--vary {path}: holds {value!r}, not a number or a vector of numbers")


def parse_vary(text: str, base: dict) -> Vary:
    """`FIELD=V1,V2,...` or `FIELD=START:STOP:COUNT`, optionally after `LABEL=` -> Vary."""
    if "=" not in text:
        raise SweepError(f"--vary: {text!r}: expected [LABEL=]FIELD=V1,V2,... or [LABEL=]FIELD=START:STOP:COUNT")
    label, path, raw = (None, *text.split("=", 1)) if text.count("=") == 1 else text.split("=", 2)
    path = path.strip()
    if label is not None and not label.strip():
        raise SweepError(f"--vary: {text!r}: an empty LABEL (give LABEL=FIELD=VALUES, or FIELD=VALUES)")
    kind = field_kind(path, base)
    where = f"--vary {path}"
    if not raw.strip():
        raise SweepError(f"{where}: no values")
    label = None if label is None else label.strip()
    if kind == 0:
        items = _split_values(raw)
        if len(items) == 1 and ":" in items[0]:
            return Vary(path, tuple(_range(items[0], where)), label)
        return Vary(path, tuple(_number(x, where) for x in items), label)
    values = []
    for item in _split_values(raw):
        if not (item.startswith("[") and item.endswith("]")):
            raise SweepError(f"{where}: {item!r}: expected a vector of {kind} numbers, e.g. "
                             f"[{', '.join(['0'] * kind)}]")
        values.append(_vector([x.strip() for x in item[1:-1].split(",")], kind, where, item))
    return Vary(path, tuple(values), label)


def _vector(items: list, kind: int, where: str, shown) -> tuple:
    if len(items) != kind:
        raise SweepError(f"{where}: {shown!r}: expected {kind} numbers, got {len(items)}")
    return tuple(_number(x, where) for x in items)


def vary_values(path: str, values, base: dict, label: str | None = None) -> Vary:
    """A varied field given from Python (`swarm.sweep(vary={path: values})`): checked as `--vary` checks its text."""
    where = f"vary[{path!r}]"
    try:
        kind = field_kind(path, base)
    except SweepError as exc:
        raise SweepError(f"vary: {str(exc).removeprefix('--vary ')}") from None
    if isinstance(values, (str, bytes)) or not hasattr(values, "__iter__"):
        raise SweepError(f"{where}: expected a sequence of values, got {values!r}")
    values = list(values)
    if not values:
        raise SweepError(f"{where}: no values")
    if kind == 0:
        return Vary(path, tuple(_number(str(x), where) if not _is_number(x) else float(x) for x in values), label)
    out = []
    for item in values:
        if isinstance(item, (str, bytes)) or not hasattr(item, "__iter__"):
            raise SweepError(f"{where}: {item!r}: expected a vector of {kind} numbers")
        out.append(_vector([str(x) for x in item], kind, where, item))
    return Vary(path, tuple(out), label)


# Readable names of the fields a sweep most often varies (units in brackets); others are made from their path.
FIELD_NAMES = {"gains.rho1": "rho1", "gains.rho2": "rho2", "gains.boundary_layer": "boundary layer",
               "gains.rho_adaptive.rate": "rho adaptation rate", "gains.rho_adaptive.dead_zone": "rho dead zone",
               "gains.rho_adaptive.leak": "rho leak", "topology.weight": "edge weight", "dt": "dt [s]",
               "duration": "duration [s]", "limits.v_max": "v_max [m/s]", "limits.omega_max": "omega_max [rad/s]",
               "safety.radius": "safety radius [m]", "safety.sensing_range": "sensing range [m]",
               "safety.gain": "safety gain", "safety.lookahead": "safety lookahead [m]"}
SIGNAL_UNITS = {"v0": "m/s", "omega0": "rad/s"}
TERM_PARTS = (("amplitude", None), ("frequency", "rad/s"), ("phase", "rad"))  # None: the signal's unit


def readable(path: str) -> str:
    """A label a person reads for a dotted path: `reference.v0.terms.0.0` -> "v0 amplitude (term 1) [m/s]"."""
    if path in FIELD_NAMES:
        return FIELD_NAMES[path]
    parts = path.split(".")
    if parts[0] == "gains" and len(parts) == 2:
        return parts[1]
    if parts[0] == "reference" and len(parts) >= 2 and parts[1] in SIGNAL_UNITS:
        unit = SIGNAL_UNITS[parts[1]]
        if len(parts) == 2:
            return f"{parts[1]} [{unit}]"
        if parts[2] == "mean":
            return f"{parts[1]} mean [{unit}]"
        if parts[2] == "terms" and len(parts) == 5 and parts[3].isdigit() and parts[4] in ("0", "1", "2"):
            what, its_unit = TERM_PARTS[int(parts[4])]
            return f"{parts[1]} {what} (term {int(parts[3]) + 1}) [{its_unit or unit}]"
    if parts[0] == "robots" and len(parts) >= 3:
        return f"robot {parts[1]} {' '.join(parts[2:])}"
    return path.replace(".", " ")


def _walk(doc: dict, path: str):
    try:
        return walk(doc, path)
    except FieldPathError as exc:
        raise SweepError(f"--vary {exc}") from None


def apply(doc: dict, path: str, value) -> None:
    """Set the field at `path` of a scenario document."""
    node, key = _walk(doc, path)
    node[key] = list(value) if isinstance(value, tuple) else value


def perturb(doc: dict, seed: int, sigma_xy: float, sigma_theta: float) -> None:
    """Every robot's starting pose moved by normal noise drawn from `seed` (the same for every variant of a seed:
    identical starts across a batch), robots in file order."""
    rng = np.random.default_rng(seed)
    noise = rng.normal(size=(len(doc["robots"]), 3)) * np.array([sigma_xy, sigma_xy, sigma_theta])
    for robot, d in zip(doc["robots"], noise):
        x, y, th = robot["initial"]
        robot["initial"] = [float(x + d[0]), float(y + d[1]), float(th + d[2])]


def define(base: Scenario, vary_texts: list[str], *, zipped: bool, seeds: int,
           perturb_text: str | None) -> Sweep:
    """The sweep from its options, every problem a SweepError before anything runs."""
    base_toml = scenario_to_toml(base)
    doc = tomllib.loads(base_toml)
    if not vary_texts and perturb_text is None:
        raise SweepError("--vary: nothing to sweep (give --vary FIELD=V1,V2,... or --seeds N --perturb-initial)")
    sigma = None
    if perturb_text is not None:
        items = _split_values(perturb_text)
        if len(items) != 2:
            raise SweepError(f"--perturb-initial: {perturb_text!r}: expected SIGMA_XY,SIGMA_THETA (m, rad)")
        sigma = tuple(_number(x, "--perturb-initial") for x in items)
    return _assembled(base_toml, [parse_vary(t, doc) for t in vary_texts], zipped, seeds, sigma, perturb_text)


def define_values(base: Scenario, vary: dict, *, zipped: bool, seeds: int, perturb: tuple | None,
                  labels: dict) -> Sweep:
    """The sweep of `swarm.sweep`: `vary` maps dotted paths to their values; the same checks as `define`."""
    base_toml = scenario_to_toml(base)
    doc = tomllib.loads(base_toml)
    if not vary and perturb is None:
        raise SweepError("vary: nothing to sweep (give vary={'gains.k1': [1, 2, 4]}, or seeds with perturb_initial)")
    unknown = [p for p in labels if p not in vary]
    if unknown:
        raise SweepError(f"labels: {unknown[0]!r} is not a varied field (varied: {', '.join(vary) or 'none'})")
    sigma = None
    if perturb is not None:
        if len(tuple(perturb)) != 2:
            raise SweepError(f"perturb_initial: {perturb!r}: expected (sigma_xy, sigma_theta) [m, rad]")
        sigma = tuple(_number(str(x), "perturb_initial") for x in perturb)
    return _assembled(base_toml, [vary_values(p, v, doc, labels.get(p)) for p, v in vary.items()], zipped, seeds,
                      sigma, None if perturb is None else str(tuple(perturb)))


def _assembled(base_toml: str, vary: list[Vary], zipped: bool, seeds: int, sigma: tuple | None,
               perturb_shown: str | None) -> Sweep:
    paths = [v.path for v in vary]
    dup = next((p for p in paths if paths.count(p) > 1), None)
    if dup is not None:
        raise SweepError(f"--vary {dup}: given twice (give its values once: {dup}=V1,V2,...)")
    if zipped:
        lengths = {v.path: len(v.values) for v in vary}
        if len(set(lengths.values())) > 1:
            raise SweepError("--zip: the varied fields need as many values each, got "
                             + ", ".join(f"{p}: {n}" for p, n in lengths.items()))
    if seeds < 1:
        raise SweepError(f"--seeds: must be >= 1, got {seeds}")
    if sigma is not None and min(sigma) < 0:
        raise SweepError(f"--perturb-initial: {perturb_shown!r}: the sigmas must be >= 0")
    if sigma is None and seeds > 1:
        raise SweepError(f"--seeds: {seeds} seeds without --perturb-initial would all run the same scenario")
    sweep = Sweep(base_toml, vary, zipped, seeds, sigma)
    sweep.rows = make_rows(sweep)
    return sweep


def check_variant(sweep: Sweep, row: Row) -> tuple[Scenario | None, str | None]:
    """Row's scenario, or why it is not a valid one."""
    try:
        return sweep.scenario_of(row), None
    except ScenarioError as exc:
        return None, str(exc)
