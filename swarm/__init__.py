"""swarm: distributed formation control of wheeled mobile robots (Dong, Ben Ghalia, Farrell).

The Python API (docs/api.md), loaded on first use so that a robot process importing `swarm.law` pays nothing:

    import swarm
    scn = swarm.scenario("paper-fixed")            # a built-in name or a TOML file -> Scenario
    result = swarm.simulate(scn, duration=10.0)    # -> Result: numpy arrays and the figures of metrics.json
    rows = swarm.sweep(scn, vary={"gains.k1": [1.0, 2.0, 4.0]})
    result = swarm.run(scn, mode="lockstep")       # the distributed run: one OS process per robot

Layers: `swarm.law`, `swarm.graph`, `swarm.reference`, `swarm.scenarios`, `swarm.simulator`, `swarm.batch`,
`swarm.sweeps` and `swarm.metrics` are the numeric core (numpy and the standard library only); the API
(`swarm.api`, `swarm.result`), the command line (`swarm.cli.app`, typer), the wire protocol and the robot
processes (zenoh) and the viewer (rerun) sit at the edges and import the core, never the reverse.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

__version__ = "0.1.0"

__all__ = ["Result", "RunError", "Scenario", "ScenarioError", "run", "scenario", "simulate", "sweep"]
_API = frozenset(__all__)

if TYPE_CHECKING:  # what a type checker and an editor see; at run time __getattr__ loads them on first use
    from swarm.api import Result, RunError, Scenario, ScenarioError, run, scenario, simulate, sweep


def __getattr__(name: str):
    if name in _API:
        from swarm import api

        return getattr(api, name)
    raise AttributeError(f"module 'swarm' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_API})
