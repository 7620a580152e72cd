"""Identities and kinds of the process layer as types, from the command line down: the run's mode, the failure
policy, the viewer's sink, a robot's plant, and which process is which (`ProcessId`).

Each enum is a `str` enum: its members compare equal to the words the command line, the wire (the start token's
key) and `metrics.json` use, so what goes out is unchanged; inside, code compares members, not strings.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


class Mode(str, Enum):
    """How steps are paced: lockstep (every step's inputs awaited: equal to `swarm simulate`) or realtime (the
    wall-clock rate 1/dt, late data held)."""

    LOCKSTEP = "lockstep"
    REALTIME = "realtime"


class OnFailure(str, Enum):
    """What the launcher does when a supervised process fails (`--on-failure`)."""

    RESTART = "restart"
    FAIL = "fail"
    DROP = "drop"


class WhenExhausted(str, Enum):
    """`--when-exhausted`: a robot past its restarts ends the run or is taken out of the team."""

    FAIL = "fail"
    DROP = "drop"


class Repair(str, Enum):
    """`--repair`: how the graph is mended when a robot is taken out (chain its neighbours, or not at all)."""

    CHAIN = "chain"
    NONE = "none"


class ViewerSink(str, Enum):
    """Where `swarm run --viewer` sends the live view."""

    SAVE = "save"
    SPAWN = "spawn"
    SERVE = "serve"
    CONNECT = "connect"


class PlantKind(str, Enum):
    """What a robot process drives: its own simulated unicycle, or a ROS 2 robot over rmw_zenoh."""

    SIM = "sim"
    ROS2 = "ros2"


class RoleKind(str, Enum):
    """The kinds of process a run has. The first three are supervised (restarted, resumed); the viewer is an
    observer (watched, never restarted); the router is the run's own (started without --connect: restarted on the
    same endpoint if it dies, and not asked where to resume)."""

    ROBOT = "robot"
    REFERENCE = "reference"
    TOPOLOGY = "topology"
    VIEWER = "viewer"
    ROUTER = "router"


@dataclass(frozen=True, order=True)
class ProcessId:
    """One process of a run: its role and, for a robot, its id. `str()` is its name in messages, logs and error
    lines ("robot 3", "reference"); `slug` its name in file names and on the command line ("robot-3")."""

    role: RoleKind
    robot_id: int | None = None

    def __post_init__(self):
        if (self.role is RoleKind.ROBOT) != (self.robot_id is not None):
            raise ValueError(f"{self.role.value}: a robot, and only a robot, has an id (got {self.robot_id!r})")

    @classmethod
    def robot(cls, robot_id: int) -> ProcessId:
        return cls(RoleKind.ROBOT, int(robot_id))

    @classmethod
    def parse(cls, name: str) -> ProcessId:
        """The inverse of `str()`: "robot 3" -> robot 3, "reference" -> the reference."""
        role, _, rid = name.partition(" ")
        return cls(RoleKind(role), int(rid) if rid else None)

    @property
    def is_robot(self) -> bool:
        return self.role is RoleKind.ROBOT

    @property
    def slug(self) -> str:
        return f"{self.role.value}-{self.robot_id}" if self.is_robot else self.role.value

    def __str__(self) -> str:
        return f"{self.role.value} {self.robot_id}" if self.is_robot else self.role.value


REFERENCE = ProcessId(RoleKind.REFERENCE)
TOPOLOGY = ProcessId(RoleKind.TOPOLOGY)
VIEWER = ProcessId(RoleKind.VIEWER)
ROUTER = ProcessId(RoleKind.ROUTER)
