"""Identities and kinds of the process layer as types, from the command line down: the run's mode, the failure
policy, the viewer's sink, a robot's plant, and which process is which (`ProcessId`, from swarm.wire.identity).

Each enum is a `str` enum: its members compare equal to the words the command line, the wire (the start token's
key) and `metrics.json` use, so what goes out is unchanged; inside, code compares members, not strings.
"""

from __future__ import annotations

from enum import Enum

from swarm.wire.identity import LAUNCHER, REFERENCE, ROUTER, TOPOLOGY, VIEWER, ProcessId, RoleKind

# which process is which is made and read in the wire layer, where keys and messages name processes
__all__ = ["LAUNCHER", "REFERENCE", "ROUTER", "TOPOLOGY", "VIEWER", "ProcessId", "RoleKind", "Mode", "OnFailure",
           "WhenExhausted", "Repair", "ViewerSink", "PlantKind"]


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


class JournalSync(str, Enum):
    """When the launcher makes its journal durable on disk (`--journal-sync`): at the end only (it is handed to the
    kernel every 50 ms, which survives the death of processes, not of the machine's power), or at every checkpoint
    the whole team has (fsync: a power cut then loses at most the steps since)."""

    END = "end"
    CHECKPOINT = "checkpoint"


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

