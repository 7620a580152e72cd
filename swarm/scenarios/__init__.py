"""Scenarios: one TOML file describes the swarm (robots, pattern, gains, reference, graphs and their schedule).

`model` holds the frozen dataclasses and the invariants every scenario keeps; `parse` reads and validates a file
at the boundary (`ScenarioError`, a `ValueError`, names the field, the value and what would be valid);
`paths` names a field by its dotted path (what `Scenario.replace` and `swarm sweep --vary` take); `builtins` finds a built-in scenario (the TOML files in `builtin/`) or a file; `to_toml` writes one back.
"""

from swarm.scenarios import model as _model
from swarm.scenarios import paths as _paths
from swarm.scenarios.builtins import builtin_names, builtin_text, load_scenario, parse_scenario_text, resolve_text
from swarm.scenarios.model import (
                                  DEFAULT_RECORD_INTERVAL_S,
                                  DEFAULT_WEIGHT,
                                  Graph,
                                  RobotSpec,
                                  Scenario,
                                  ScenarioError,
                                  Schedule,
                                  Topology,
                                  check_connected,
                                  check_membership,
                                  membership_notices,
                                  steps_of,
)
from swarm.scenarios.parse import parse_edges, parse_scenario_data, reference_warnings
from swarm.scenarios.to_toml import scenario_to_toml

_model.EDITOR[:] = [_paths.replaced]  # Scenario.replace: written back, edited, parsed again

__all__ = ["DEFAULT_RECORD_INTERVAL_S", "DEFAULT_WEIGHT", "Graph", "RobotSpec", "Scenario", "ScenarioError",
           "Schedule", "Topology", "builtin_names", "builtin_text", "check_connected", "check_membership",
           "load_scenario", "membership_notices", "parse_edges", "parse_scenario_data", "parse_scenario_text",
           "reference_warnings", "resolve_text", "scenario_to_toml", "steps_of"]
