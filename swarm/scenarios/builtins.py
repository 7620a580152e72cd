"""Where a scenario comes from: a built-in name (the TOML files beside this module) or a file path."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

from swarm.scenarios.model import Scenario, ScenarioError
from swarm.scenarios.parse import parse_scenario_data


def builtin_names() -> list[str]:
    return sorted(p.name[: -len(".toml")] for p in resources.files("swarm.scenarios.builtin").iterdir() if p.name.endswith(".toml"))


def builtin_text(name: str) -> str:
    if name not in builtin_names():
        raise ScenarioError(f"scenario: {name!r} is not a built-in scenario (built-ins: {', '.join(builtin_names())})")
    return resources.files("swarm.scenarios.builtin").joinpath(f"{name}.toml").read_text(encoding="utf-8")


def resolve_text(spec: str) -> tuple[str, str]:
    """A built-in name or a path -> (source label, TOML text)."""
    path = Path(spec)
    if spec in builtin_names() and not path.exists():
        return f"built-in {spec}", builtin_text(spec)
    if not path.exists():
        raise ScenarioError(
            f"scenario: {spec!r} is neither a file nor a built-in scenario (built-ins: {', '.join(builtin_names())})"
        )
    if path.is_dir():
        raise ScenarioError(f"scenario: {spec!r} is a directory, expected a .toml file or a built-in name")
    try:
        return str(path), path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"scenario: cannot read {spec!r}: {exc}") from None


def load_scenario(spec: str) -> Scenario:
    """A built-in name or a TOML file path -> a validated Scenario."""
    source, text = resolve_text(spec)
    return parse_scenario_text(text, source=source)


def parse_scenario_text(text: str, source: str = "<scenario>") -> Scenario:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: TOML syntax error: {exc}") from None
    return parse_scenario_data(data)
