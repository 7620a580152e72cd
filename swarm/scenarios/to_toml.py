"""A scenario written back as TOML (the resolved scenario of a run folder, what the topology manager serves)."""

from __future__ import annotations

import math

from swarm.reference import Signal
from swarm.scenarios.communication_section import communication_toml
from swarm.scenarios.model import GAINS_FIELDS, LIMITS_FIELDS, Scenario
from swarm.scenarios.network_section import network_toml


def _toml_safety(scn: Scenario) -> list[str]:
    s = scn.safety
    if s is None:
        return []
    out = ["", "[safety]", *(f"{k} = {_toml_float(getattr(s, k))}" for k in ("radius", "sensing_range", "gain",
                                                                            "lookahead"))]
    if s.arena is not None:
        out.append("arena = [" + ", ".join(_toml_float(v) for v in s.arena) + "]")
    return out


def _toml_float(x: float) -> str:
    r = repr(float(x))
    return r if ("." in r or "e" in r or "n" in r) else r + ".0"


def _toml_signal(s: Signal) -> str:
    if not s.terms:
        return _toml_float(s.mean)
    terms = ", ".join("[" + ", ".join(_toml_float(v) for v in t) + "]" for t in s.terms)
    return f"{{ mean = {_toml_float(s.mean)}, terms = [{terms}] }}"


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _toml_key(s: str) -> str:
    return s if s.replace("_", "").replace("-", "").isalnum() else _toml_str(s)


def scenario_to_toml(scn: Scenario) -> str:
    """The resolved scenario (defaults filled in, offsets centred) as TOML that loads back to an equal Scenario."""
    g = scn.gains
    lines = [
        f"name = {_toml_str(scn.name)}",
        f"duration = {_toml_float(scn.duration)}",
        f"dt = {_toml_float(scn.dt)}",
        f"record_interval = {_toml_float(scn.record_interval)}",
        "",
        "[gains]",
        *(f"{k} = {_toml_float(getattr(g, k))}" for k in GAINS_FIELDS),
        *([f"rho_adaptive = {{ rate = {_toml_float(g.rho_rate)}, dead_zone = {_toml_float(g.rho_dead_zone)}, "
           f"leak = {_toml_float(g.rho_leak)} }}"] if g.adaptive or g.rho_leak or g.rho_dead_zone else []),
        "",
        *(["[limits]", *(f"{k} = {_toml_float(getattr(scn.limits, k))}" for k in LIMITS_FIELDS
                         if math.isfinite(getattr(scn.limits, k))), ""] if scn.limits.bounded else []),
        "[reference]",
        f"v0 = {_toml_signal(scn.reference.v0)}",
        f"omega0 = {_toml_signal(scn.reference.omega0)}",
        "initial = [" + ", ".join(_toml_float(v) for v in scn.reference.initial) + "]",
    ]
    for r in scn.robots:
        lines += [
            "",
            "[[robots]]",
            f"id = {r.id}",
            "offset = [" + ", ".join(_toml_float(v) for v in r.offset) + "]",
            "initial = [" + ", ".join(_toml_float(v) for v in r.initial) + "]",
            f"informed = {_toml_float(r.informed)}",
        ]
        if r.active is not None:
            lines.append("active = [" + ", ".join(f"[{_toml_float(a)}, {_toml_float(b)}]" for a, b in r.active) + "]")
    t = scn.topology
    if scn.communication is not None:  # its topology is the graph of step 0, derived
        return "\n".join(lines + _toml_safety(scn) + communication_toml(scn.communication, scn.safety,
                                                                         _toml_float)) + "\n"
    lines += ["", "[topology]", f"weight = {_toml_float(t.weight)}"]
    lines.append("schedule = [" + ", ".join(f"[{_toml_float(s)}, {_toml_str(n)}]" for s, n in t.schedule) + "]")
    if t.period is not None:
        lines.append(f"period = {_toml_float(t.period)}")
    lines += ["", "[topology.graphs]"]
    for gr in t.graphs:
        edges = ", ".join(f"[{i}, {j}, {_toml_float(w)}]" for i, j, w in gr.edges)
        lines.append(f"{_toml_key(gr.name)} = [{edges}]")
    lines += _toml_safety(scn)
    lines += network_toml(scn.network, _toml_float)
    return "\n".join(lines) + "\n"
