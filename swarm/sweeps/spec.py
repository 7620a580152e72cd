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


class SweepError(ValueError):
    """A sweep that cannot run; the message names the option, the value and what would be valid."""


@dataclass(frozen=True)
class Vary:
    """One `--vary`: a field's dotted path and the values it takes (numbers, or lists of numbers)."""

    path: str
    values: tuple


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
                "vary": [{"field": v.path, "values": list(v.values)} for v in self.vary]}

    @classmethod
    def from_json(cls, o: dict) -> Sweep:
        if not isinstance(o, dict) or o.get("version") != 1:
            raise SweepError("sweep.json: not a sweep definition of this version (expected \"version\": 1)")
        vary = [Vary(v["field"], tuple(tuple(x) if isinstance(x, list) else x for x in v["values"]))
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


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _walk(doc: dict, path: str):
    """The container and key of the field at a dotted path of a scenario document (`robots.ID` picks the robot
    with that id, a number picks a list's item); SweepError naming what is there for a path that names nothing."""
    where = f"--vary {path}"
    parts = path.split(".")
    node, at = doc, "the scenario"
    if parts[0] == "robots":
        ids = [r["id"] for r in doc["robots"]]
        if len(parts) < 3:
            raise SweepError(f"{where}: expected robots.ID.FIELD (e.g. robots.3.initial)")
        if not parts[1].isdigit() or int(parts[1]) not in ids:
            raise SweepError(f"{where}: {parts[1]!r} is not a robot id of the scenario (ids: "
                             f"{', '.join(map(str, ids[:20]))}{', ...' if len(ids) > 20 else ''})")
        node, at, parts = next(r for r in doc["robots"] if r["id"] == int(parts[1])), f"robot {parts[1]}", parts[2:]
        if parts == ["id"]:
            raise SweepError(f"{where}: a robot's id names it; it cannot vary")
    for q, part in enumerate(parts):
        last = q == len(parts) - 1
        if isinstance(node, dict):
            if part not in node:
                if q == 0 and at == "the scenario" and part in ("safety", "limits"):
                    raise SweepError(f"{where}: the scenario has no [{part}] section")
                raise SweepError(f"{where}: unknown field ({at} has: {', '.join(node)})")
            key = part
        elif isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise SweepError(f"{where}: {part!r}: {at} is a list of {len(node)} (index 0 to {len(node) - 1})")
            key = int(part)
        else:
            raise SweepError(f"{where}: {at} is a number; it has no field {part!r}")
        if last:
            return node, key
        node, at = node[key], f"{at.removeprefix('the scenario')}.{part}".lstrip(".") or part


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
    """`FIELD=V1,V2,...` or `FIELD=START:STOP:COUNT` -> Vary."""
    if "=" not in text:
        raise SweepError(f"--vary: {text!r}: expected FIELD=V1,V2,... or FIELD=START:STOP:COUNT")
    path, _, raw = text.partition("=")
    path = path.strip()
    kind = field_kind(path, base)
    where = f"--vary {path}"
    if not raw.strip():
        raise SweepError(f"{where}: no values")
    if kind == 0:
        items = _split_values(raw)
        if len(items) == 1 and ":" in items[0]:
            return Vary(path, tuple(_range(items[0], where)))
        return Vary(path, tuple(_number(x, where) for x in items))
    values = []
    for item in _split_values(raw):
        if not (item.startswith("[") and item.endswith("]")):
            raise SweepError(f"{where}: {item!r}: expected a vector of {kind} numbers, e.g. "
                             f"[{', '.join(['0'] * kind)}]")
        nums = [x.strip() for x in item[1:-1].split(",")]
        if len(nums) != kind:
            raise SweepError(f"{where}: {item!r}: expected {kind} numbers, got {len(nums)}")
        values.append(tuple(_number(x, where) for x in nums))
    return Vary(path, tuple(values))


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
    vary = [parse_vary(t, doc) for t in vary_texts]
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
    sigma = None
    if perturb_text is not None:
        items = _split_values(perturb_text)
        if len(items) != 2:
            raise SweepError(f"--perturb-initial: {perturb_text!r}: expected SIGMA_XY,SIGMA_THETA (m, rad)")
        sigma = tuple(_number(x, "--perturb-initial") for x in items)
        if min(sigma) < 0:
            raise SweepError(f"--perturb-initial: {perturb_text!r}: the sigmas must be >= 0")
    elif seeds > 1:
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
