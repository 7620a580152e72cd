"""The `[network]` section of a scenario: the network as a model (swarm.network; docs/network.md), parsed and
checked at the boundary, each problem one line naming the field."""

from __future__ import annotations

from typing import Any

from swarm.network import Bursts, Network, Trigger
from swarm.scenarios.model import ScenarioError, number

NETWORK_FIELDS = ("delay_steps", "loss", "bursts", "trigger", "seed", "max_age_steps")
BURSTS_FIELDS = ("enter", "leave", "loss")
TRIGGER_FIELDS = ("threshold", "max_silence_steps")


def _whole(v: Any, name: str, least: int) -> int:
    """A whole number (a float with no fraction too: what `swarm sweep --vary` and Python give) >= least."""
    if isinstance(v, float) and v.is_integer():
        v = int(v)
    if not isinstance(v, int) or isinstance(v, bool) or v < least:
        raise ScenarioError(f"{name}: must be a whole number >= {least}, got {v!r}")
    return v


def _probability(v: Any, name: str, *, one: bool, zero: bool = True) -> float:
    x = number(v, name)
    if not ((0.0 <= x if zero else 0.0 < x) and (x <= 1.0 if one else x < 1.0)):
        raise ScenarioError(f"{name}: must be in {'[' if zero else '('}0, 1{']' if one else ')'}, got {v!r}")
    return x


def _delays(raw: Any, table, no_unknown, edges: set[frozenset]) -> tuple[int, tuple]:
    """network.delay_steps: one number, or { default = D, edges = [[ID, ID, D], ...] } -> (default, per edge)."""
    if not isinstance(raw, dict):
        return _whole(raw, "network.delay_steps", 0), ()
    t = table(raw, "network.delay_steps")
    no_unknown(t, ("default", "edges"), "network.delay_steps")
    default = _whole(t.get("default", 0), "network.delay_steps.default", 0)
    out = []
    for k, e in enumerate(t.get("edges", [])):
        where = f"network.delay_steps.edges[{k}]"
        if not isinstance(e, list) or len(e) != 3:
            raise ScenarioError(f"{where}: expected [ID, ID, STEPS], got {e!r}")
        a, b = (_whole(x, where, 0) for x in e[:2])
        if frozenset((a, b)) not in edges:
            raise ScenarioError(f"{where}: robots {a} and {b} share no edge in any of the scenario's graphs")
        out.append((a, b, _whole(e[2], f"{where}[2]", 0)))
    return default, tuple(out)


def parse_network(t: dict, no_unknown, table, edges: set[frozenset]) -> Network:
    """A `[network]` table -> Network; `edges`: the scenario's edges (robot id pairs) a per-edge delay may name."""
    no_unknown(t, NETWORK_FIELDS, "network")
    delay, edge_delays = _delays(t.get("delay_steps", 0), table, no_unknown, edges)
    delay = max([delay, *(d for _, _, d in edge_delays)])  # the checks below hold for the longest
    loss = _probability(t.get("loss", 0.0), "network.loss", one=False)
    max_age = _whole(t.get("max_age_steps", Network.max_age_steps), "network.max_age_steps", 1)
    if max_age <= delay:
        raise ScenarioError(f"network.max_age_steps: {max_age} must be above the longest delay_steps = {delay} "
                            f"(else no message is ever read)")
    bursts = None
    if "bursts" in t:
        b = table(t["bursts"], "network.bursts")
        no_unknown(b, BURSTS_FIELDS, "network.bursts")
        for key in ("enter", "leave"):
            if key not in b:
                raise ScenarioError(f"network.bursts.{key}: missing (Gilbert-Elliott: enter = P(good -> bad) and "
                                    f"leave = P(bad -> good) per step, loss = P(lost) in the bad state, default 1)")
        bursts = Bursts(enter=_probability(b["enter"], "network.bursts.enter", one=True, zero=False),
                        leave=_probability(b["leave"], "network.bursts.leave", one=True, zero=False),
                        loss=_probability(b.get("loss", 1.0), "network.bursts.loss", one=True))
    trigger = None
    if "trigger" in t:
        g = table(t["trigger"], "network.trigger")
        no_unknown(g, TRIGGER_FIELDS, "network.trigger")
        if "threshold" not in g:
            raise ScenarioError("network.trigger.threshold: missing (send when a value moved more than this from "
                                "what was last sent)")
        threshold = number(g["threshold"], "network.trigger.threshold")
        if threshold < 0.0:
            raise ScenarioError(f"network.trigger.threshold: must be >= 0, got {g['threshold']!r}")
        silence = _whole(g.get("max_silence_steps", max_age // 2), "network.trigger.max_silence_steps", 1)
        if silence + delay > max_age:
            raise ScenarioError(f"network.trigger.max_silence_steps: {silence} + the longest delay_steps {delay} must be at most "
                                f"max_age_steps = {max_age} (else a silent robot's neighbours stop hearing it)")
        trigger = Trigger(threshold=threshold, max_silence_steps=silence)
    seed = _whole(t.get("seed", 0), "network.seed", 0)
    default = t["delay_steps"].get("default", 0) if isinstance(t.get("delay_steps"), dict) else delay
    return Network(delay_steps=default, loss=loss, bursts=bursts, trigger=trigger, seed=seed, max_age_steps=max_age,
                   edge_delays=edge_delays)


def network_toml(net: Network | None, fmt) -> list[str]:
    """The `[network]` section written back (every field explicit), or nothing."""
    if net is None:
        return []
    delay = str(net.delay_steps) if not net.edge_delays else (
        f"{{ default = {net.delay_steps}, edges = [{', '.join(f'[{a}, {b}, {d}]' for a, b, d in net.edge_delays)}] }}")
    out = ["", "[network]", f"delay_steps = {delay}", f"loss = {fmt(net.loss)}", f"seed = {net.seed}",
           f"max_age_steps = {net.max_age_steps}"]
    if net.bursts is not None:
        b = net.bursts
        out.append(f"bursts = {{ enter = {fmt(b.enter)}, leave = {fmt(b.leave)}, loss = {fmt(b.loss)} }}")
    if net.trigger is not None:
        g = net.trigger
        out.append(f"trigger = {{ threshold = {fmt(g.threshold)}, max_silence_steps = {g.max_silence_steps} }}")
    return out
