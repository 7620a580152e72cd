"""Fields of a scenario by their dotted path (`gains.k1`, `reference.v0.terms.0.0`, `robots.3.initial`): what
`Scenario.replace` and `swarm sweep --vary` name. A path is walked in the scenario's TOML document (the resolved
scenario written back, every default explicit), so every field a file can hold can be named, and the changed
document is validated again as a whole, with the errors of any scenario file."""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from typing import Any

from swarm.scenarios.model import Scenario, ScenarioError


class FieldPathError(ScenarioError):
    """A dotted path that names no field of the scenario; the message starts with the path."""


def is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def walk(doc: dict, path: str, create: bool = False):
    """The container and key of the field at a dotted path of a scenario document (`robots.ID` picks the robot
    with that id, a number picks a list's item); FieldPathError naming what is there for a path that names nothing
    (`create`: a last key a table does not hold yet is named all the same, for the parser to judge)."""
    where = path
    parts = path.split(".")
    node, at = doc, "the scenario"
    if parts[0] == "robots":
        ids = [r["id"] for r in doc["robots"]]
        if len(parts) < 3:
            raise FieldPathError(f"{where}: expected robots.ID.FIELD (e.g. robots.3.initial)")
        if not parts[1].isdigit() or int(parts[1]) not in ids:
            raise FieldPathError(f"{where}: {parts[1]!r} is not a robot id of the scenario (ids: "
                                 f"{', '.join(map(str, ids[:20]))}{', ...' if len(ids) > 20 else ''})")
        node, at, parts = next(r for r in doc["robots"] if r["id"] == int(parts[1])), f"robot {parts[1]}", parts[2:]
        if parts == ["id"]:
            raise FieldPathError(f"{where}: a robot's id names it; it cannot vary")
    for q, part in enumerate(parts):
        last = q == len(parts) - 1
        if isinstance(node, dict):
            if part not in node and not (create and last):
                if q == 0 and at == "the scenario" and part in ("safety", "limits"):
                    raise FieldPathError(f"{where}: the scenario has no [{part}] section")
                raise FieldPathError(f"{where}: unknown field ({at} has: {', '.join(node)})")
            key = part
        elif isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise FieldPathError(f"{where}: {part!r}: {at} is a list of {len(node)} (index 0 to {len(node) - 1})")
            key = int(part)
        else:
            raise FieldPathError(f"{where}: {at} is a number; it has no field {part!r}")
        if last:
            return node, key
        node, at = node[key], f"{at.removeprefix('the scenario')}.{part}".lstrip(".") or part


def replaced(scn: Scenario, changes: Mapping[str, Any]) -> Scenario:
    """`scn` with the fields at the dotted paths of `changes` set to their values (None: the field or section
    taken out, e.g. `{"safety": None}`), validated as a scenario file is (ScenarioError naming the field)."""
    from swarm.scenarios.builtins import parse_scenario_data
    from swarm.scenarios.to_toml import scenario_to_toml

    doc = tomllib.loads(scenario_to_toml(scn))
    for path, value in changes.items():
        if not isinstance(path, str) or not path:
            raise FieldPathError(f"{path!r}: a field is named by its dotted path, e.g. 'gains.k1'")
        node, key = walk(doc, path, create=True)
        if value is None:  # a field or a section taken out: the scenario without it (or the parser's refusal)
            node.pop(key, None) if isinstance(node, dict) else node.pop(key)
        else:
            node[key] = list(value) if isinstance(value, tuple) else value
    return parse_scenario_data(doc)
