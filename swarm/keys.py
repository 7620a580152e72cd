"""Every zenoh key expression of a swarm, built in one place. A run lives under `swarm/<namespace>/`.

    swarm/<ns>/robot/<id>/state      each step: what the neighbours need (see swarm.messages.RobotState)
    swarm/<ns>/robot/<id>/sample     every record_interval: the pose, for the launcher and observers
    swarm/<ns>/robot/<id>/report     once, at the end: timing and memory figures
    swarm/<ns>/reference/state       each step: q0, v0, omega0 (system 0)
    swarm/<ns>/topology/plan/<id>    queryable: a robot's neighbour sets, epoch by epoch (?from=<step>)
    swarm/<ns>/topology/graph        queryable: the graph epochs as edge lists (?from=<step>), for observers
    swarm/<ns>/topology/set          queryable: a live topology change (payload: swarm.messages.TopologySet)
    swarm/<ns>/topology/event        a publication per accepted live change
    swarm/<ns>/scenario              queryable: the resolved scenario TOML, for agents started without a file
    swarm/<ns>/alive/<role>[/<id>]   liveliness tokens: robot/<id>, reference, topology, launcher, start, done
"""

from __future__ import annotations

import re

_NAMESPACE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def check_namespace(namespace: str) -> str:
    if not _NAMESPACE.match(namespace):
        raise ValueError(f"--namespace: {namespace!r} is not valid (1-64 letters, digits, '_' or '-')")
    return namespace


class Keys:
    def __init__(self, namespace: str):
        self.ns = check_namespace(namespace)
        self.root = f"swarm/{namespace}"

    def robot_state(self, robot_id: int) -> str:
        return f"{self.root}/robot/{robot_id}/state"

    def robot_sample(self, robot_id: int) -> str:
        return f"{self.root}/robot/{robot_id}/sample"

    def robot_report(self, robot_id: int) -> str:
        return f"{self.root}/robot/{robot_id}/report"

    @property
    def all_samples(self) -> str:
        return f"{self.root}/robot/*/sample"

    @property
    def all_reports(self) -> str:
        return f"{self.root}/robot/*/report"

    @property
    def reference_state(self) -> str:
        return f"{self.root}/reference/state"

    def topology_plan(self, robot_id: int) -> str:
        return f"{self.root}/topology/plan/{robot_id}"

    @property
    def all_plans(self) -> str:
        return f"{self.root}/topology/plan/*"

    @property
    def topology_graph(self) -> str:
        return f"{self.root}/topology/graph"

    @property
    def topology_set(self) -> str:
        return f"{self.root}/topology/set"

    @property
    def topology_event(self) -> str:
        return f"{self.root}/topology/event"

    @property
    def scenario(self) -> str:
        return f"{self.root}/scenario"

    def alive(self, role: str, robot_id: int | None = None) -> str:
        return f"{self.root}/alive/{role}" + ("" if robot_id is None else f"/{robot_id}")

    @property
    def alive_robots(self) -> str:
        return f"{self.root}/alive/robot/*"

    @property
    def alive_all(self) -> str:
        return f"{self.root}/alive/**"


def robot_id_of(key: str) -> int | None:
    """The robot id in a `.../robot/<id>/...` key, or None."""
    parts = key.split("/")
    try:
        return int(parts[parts.index("robot") + 1])
    except (ValueError, IndexError):
        return None
