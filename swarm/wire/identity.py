"""Which process is which: a run's roles and `ProcessId`, as the keys (`alive/robot/3`), the messages ("robot 3"),
the log files and the command line (`robot-3`) name them. The one place a process's name is made and read back.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


class RoleKind(str, Enum):
    """The kinds of process a run has. The first three are supervised (restarted, resumed); the viewer is an
    observer (watched, never restarted); the router is the run's own (started without --connect: restarted on the
    same endpoint if it dies, and not asked where to resume); the launcher leads the run."""

    ROBOT = "robot"
    REFERENCE = "reference"
    TOPOLOGY = "topology"
    VIEWER = "viewer"
    ROUTER = "router"
    LAUNCHER = "launcher"


SUPERVISED = (RoleKind.ROBOT, RoleKind.REFERENCE, RoleKind.TOPOLOGY)  # restarted by the launcher, resumed


@dataclass(frozen=True, order=True)
class ProcessId:
    """One process of a run: its role and, for a robot, its id. `str()` is its name in messages, logs and error
    lines ("robot 3", "reference"); `slug` its name in file names, keys and on the command line ("robot-3")."""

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
        """The inverse of `str()` ("robot 3", "reference") and of `slug` ("robot-3"); ValueError otherwise."""
        role, sep, rid = name.replace("-", " ").partition(" ")
        if sep and not (rid.isdigit() and rid.isascii()):
            raise ValueError(f"{name!r} is not a process name (robot N, reference, topology, viewer, router, "
                             f"launcher)")
        return cls(RoleKind(role), int(rid) if sep else None)

    @property
    def is_robot(self) -> bool:
        return self.role is RoleKind.ROBOT

    @property
    def supervised(self) -> bool:
        return self.role in SUPERVISED

    @property
    def slug(self) -> str:
        return f"{self.role.value}-{self.robot_id}" if self.is_robot else self.role.value

    @property
    def path(self) -> str:
        """Its part of a key: `robot/3`, `reference`."""
        return f"{self.role.value}/{self.robot_id}" if self.is_robot else self.role.value

    def __str__(self) -> str:
        return f"{self.role.value} {self.robot_id}" if self.is_robot else self.role.value


REFERENCE = ProcessId(RoleKind.REFERENCE)
TOPOLOGY = ProcessId(RoleKind.TOPOLOGY)
VIEWER = ProcessId(RoleKind.VIEWER)
ROUTER = ProcessId(RoleKind.ROUTER)
LAUNCHER = ProcessId(RoleKind.LAUNCHER)
