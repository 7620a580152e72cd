"""Every zenoh key expression of a swarm, built and parsed in this one place. A run lives under `swarm/<namespace>/`.

    swarm/<ns>/robot/<id>/state         each step: what the neighbours need (see swarm.wire.messages.RobotState);
                                        queryable: messages again (?from=<step>;to=<step>)
    swarm/<ns>/robot/<id>/sample        at checkpoint steps: pose and complete state, for the launcher and
                                        observers; queryable: samples again (?from=;to=)
    swarm/<ns>/robot/<id>/report        once, at the end: timing and memory figures
    swarm/<ns>/robot/<id>/heard/<j>     queryable: the newest message robot <id> holds from robot <j>
    swarm/<ns>/reference/state          batches of steps: q0, v0, omega0 (system 0); queryable (?from=;to=)
    swarm/<ns>/topology/plan/<id>       queryable: a robot's neighbour sets, epoch by epoch (?from=<step>)
    swarm/<ns>/topology/graph           queryable: the graph epochs as edge lists (?from=<step>), for observers
    swarm/<ns>/topology/set             queryable: a live topology change (payload: a TopologySet)
    swarm/<ns>/topology/event           a publication per accepted live change
    swarm/<ns>/topology/state           the planner's state, kept by the launcher for a restarted manager
    swarm/<ns>/topology/membership      queryable: lose or join a robot at run time; and a publication per change
    swarm/<ns>/topology/partition       the robots the topology manager cannot hear, whenever that changes
    swarm/<ns>/topology/observed        [communication]: the graph of each record step, from the robots' samples
    swarm/<ns>/scenario                 queryable: the resolved scenario TOML, for agents started without a file
    swarm/<ns>/supervisor/resume/<role>[/<id>]   queryable (the launcher): where a (re)started process resumes
    swarm/<ns>/supervisor/event         the launcher's record of each failure and restart
    swarm/<ns>/supervisor/progress      the step the team has reached, for robots out of it (they keep pace)
    swarm/<ns>/alive/<role>[/<id>]      liveliness tokens: robot/<id>, reference, topology, viewer,
                                        launcher/<router|client>, start/<mode>/<wall time in µs>, done
    swarm/<ns>/journal/live             the launcher's journal records as it appends them, while a standby is there
    swarm/<ns>/journal/bytes            queryable (the launcher): the journal file's bytes (?from=<offset>)
    swarm/<ns>/standby/<syncing|ready>/<name>   liveliness tokens of the standbys (`swarm standby`), oldest first
"""

from __future__ import annotations

import re

from swarm.wire.identity import ProcessId, RoleKind

_NAMESPACE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
MODES = ("lockstep", "realtime")


def check_namespace(namespace: str) -> str:
    if not _NAMESPACE.match(namespace):
        raise ValueError(f"--namespace: {namespace!r} is not valid (1-64 letters, digits, '_' or '-')")
    return namespace


class Keys:
    def __init__(self, namespace: str):
        self.ns = check_namespace(namespace)
        self.root = f"swarm/{namespace}"

    # ---- robots ---------------------------------------------------------------------------------------------
    def robot_state(self, robot_id: int) -> str:
        return f"{self.root}/robot/{robot_id}/state"

    def pose_cell(self, cx: int, cy: int, robot_id: int | str = "*") -> str:
        """A robot's state message again, on the key of the grid cell its centre is in (the safety filter's
        sensing: a robot subscribes to the cells around it, not to every robot)."""
        return f"{self.root}/pose/{cx}/{cy}/{robot_id}"

    def all_states(self) -> str:
        return f"{self.root}/robot/*/state"

    def robot_sample(self, robot_id: int) -> str:
        return f"{self.root}/robot/{robot_id}/sample"

    def robot_report(self, robot_id: int) -> str:
        return f"{self.root}/robot/{robot_id}/report"

    def robot_event(self, robot_id: int | str) -> str:
        """What a robot's plant has to say while it runs (a ROS 2 robot's odometry went stale, came back)."""
        return f"{self.root}/robot/{robot_id}/event"

    def heard_by(self, holder_id: int) -> str:
        """What robot `holder_id` answers: the newest message it holds from any robot."""
        return f"{self.root}/robot/{holder_id}/heard/*"

    def heard_of(self, robot_id: int, holder_id: int | str = "*") -> str:
        return f"{self.root}/robot/{holder_id}/heard/{robot_id}"

    def robot_puts(self, robot_id: int | str) -> str:
        """Everything robot `robot_id` publishes (state, sample, report, event)."""
        return f"{self.root}/robot/{robot_id}/*"

    def robot_keys(self, robot_id: int | str) -> str:
        """Every key of robot `robot_id`, its queryables' included."""
        return f"{self.root}/robot/{robot_id}/**"

    @property
    def all_samples(self) -> str:
        return f"{self.root}/robot/*/sample"

    @property
    def all_reports(self) -> str:
        return f"{self.root}/robot/*/report"

    # ---- reference and topology -------------------------------------------------------------------------------
    @property
    def reference_state(self) -> str:
        return f"{self.root}/reference/state"

    def topology_plan(self, robot_id: int) -> str:
        return f"{self.root}/topology/plan/{robot_id}"

    @property
    def all_plans(self) -> str:
        return f"{self.root}/topology/plan/*"

    @property
    def topology_keys(self) -> str:
        return f"{self.root}/topology/**"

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
    def topology_state(self) -> str:
        return f"{self.root}/topology/state"

    @property
    def topology_membership(self) -> str:
        return f"{self.root}/topology/membership"

    @property
    def topology_partition(self) -> str:
        return f"{self.root}/topology/partition"

    @property
    def topology_observed(self) -> str:
        return f"{self.root}/topology/observed"

    @property
    def scenario(self) -> str:
        return f"{self.root}/scenario"

    # ---- supervision ------------------------------------------------------------------------------------------
    def resume(self, process: ProcessId) -> str:
        return f"{self.root}/supervisor/resume/{process.path}"

    @property
    def all_resume(self) -> str:
        return f"{self.root}/supervisor/resume/**"

    @property
    def supervisor_event(self) -> str:
        return f"{self.root}/supervisor/event"

    @property
    def supervisor_progress(self) -> str:
        return f"{self.root}/supervisor/progress"

    def moved(self, process: ProcessId) -> str:
        """Where a process (by its slug: robot-3, reference, topology, viewer, launcher) tells that it moved to
        another router, and that it held while no launcher led the run."""
        return f"{self.root}/moved/{process.slug}"

    @property
    def all_moved(self) -> str:
        return f"{self.root}/moved/*"

    def dropped(self, process: ProcessId) -> str:
        """Where a process that sends no report of its own tells the launcher what it dropped, at the end."""
        return f"{self.root}/dropped/{process.slug}"

    @property
    def all_dropped(self) -> str:
        return f"{self.root}/dropped/*"

    # ---- the journal's mirror (swarm standby) ------------------------------------------------------------------
    @property
    def journal_live(self) -> str:
        return f"{self.root}/journal/live"

    @property
    def journal_bytes(self) -> str:
        return f"{self.root}/journal/bytes"

    def standby(self, name: str = "*") -> str:
        return f"{self.root}/standby/{name}"

    def standby_name(self, key: str) -> str | None:
        """`standby/<syncing|ready>/<name>` -> name, or None."""
        parts = self._tail(key, "standby")
        return parts[1] if parts and len(parts) == 2 and parts[0] in ("syncing", "ready") else None

    # ---- liveliness -------------------------------------------------------------------------------------------
    def alive(self, role: str, robot_id: int | None = None) -> str:
        return f"{self.root}/alive/{role}" + ("" if robot_id is None else f"/{robot_id}")

    def token(self, process: ProcessId) -> str:
        """The liveliness token of a process of the run: `alive/robot/3`, `alive/topology`."""
        return f"{self.root}/alive/{process.path}"

    def launcher_token(self, embedded_router: bool) -> str:
        """The launcher's token says whether its process is the router (then losing the router is losing it)."""
        return self.alive("launcher") + ("/router" if embedded_router else "/client")

    def start_token(self, mode: str, wall_s: float) -> str:
        return f"{self.alive('start')}/{mode}/{int(wall_s * 1e6)}"

    @property
    def alive_robots(self) -> str:
        return f"{self.root}/alive/robot/*"

    @property
    def alive_all(self) -> str:
        return f"{self.root}/alive/**"

    # ---- parsing ----------------------------------------------------------------------------------------------
    def _tail(self, key: str, section: str) -> list[str] | None:
        prefix = f"{self.root}/{section}/"
        return key[len(prefix):].split("/") if key.startswith(prefix) else None

    def alive_name(self, key: str) -> str:
        """What a liveliness token stands for, for messages: `robot/3`, `topology`, ... (the key if not ours)."""
        parts = self._tail(key, "alive")
        return "/".join(parts) if parts else key

    def token_process(self, key: str) -> ProcessId | None:
        """The process a liveliness token stands for (`.../alive/robot/3` -> robot 3, `.../alive/reference` -> the
        reference), or None (another token, or not of this run)."""
        return _process(self._tail(key, "alive"))

    def parse_start(self, key: str) -> tuple[str, float] | None:
        """A start token -> (mode, wall time [s]), or None."""
        parts = self._tail(key, "alive")
        if parts and len(parts) == 3 and parts[0] == "start" and parts[1] in MODES and parts[2].isdigit():
            return parts[1], int(parts[2]) / 1e6
        return None

    def parse_launcher(self, key: str) -> bool | None:
        """A launcher token -> True if the launcher is the router, False if a client of one; else None."""
        parts = self._tail(key, "alive")
        if parts and len(parts) == 2 and parts[0] == "launcher" and parts[1] in ("router", "client"):
            return parts[1] == "router"
        return None

    def parse_resume(self, key: str) -> ProcessId | None:
        """`.../supervisor/resume/robot/3` -> robot 3; `.../resume/topology` -> the topology manager; only the
        supervised processes ask."""
        process = _process(self._tail(key, "supervisor/resume"))
        return process if process is not None and process.supervised else None

    def plan_robot_id(self, key: str) -> int | None:
        parts = self._tail(key, "topology/plan")
        return int(parts[0]) if parts and len(parts) == 1 and parts[0].isdigit() else None

    def heard_robot_id(self, key: str) -> int | None:
        """The robot asked about in a `robot/<holder>/heard/<id>` query, or None."""
        parts = self._tail(key, "robot")
        return int(parts[2]) if parts and len(parts) == 3 and parts[1] == "heard" and parts[2].isdigit() else None


def _process(parts: list[str] | None) -> ProcessId | None:
    """["robot", "3"] -> robot 3, ["reference"] -> the reference; None for anything else."""
    if not parts or parts[0] not in {r.value for r in RoleKind}:
        return None
    if parts[0] == RoleKind.ROBOT.value:
        ok = len(parts) == 2 and parts[1].isdigit() and parts[1].isascii()
        return ProcessId.robot(int(parts[1])) if ok else None
    return ProcessId(RoleKind(parts[0])) if len(parts) == 1 else None


def robot_id_of(key: str) -> int | None:
    """The robot id in a `.../robot/<id>/...` key, or None."""
    parts = key.split("/")
    try:
        return int(parts[parts.index("robot") + 1])
    except (ValueError, IndexError):
        return None


def step_range(parameters, default_span: int = 1) -> tuple[int, int] | None:
    """`?from=<a>;to=<b>` (b exclusive; `to` defaults to a + default_span) of a query, or None if malformed."""
    try:
        lo = int(parameters.get("from"))
        hi = int(parameters.get("to")) if parameters.get("to") is not None else lo + default_span
    except (TypeError, ValueError):
        return None
    return (lo, hi) if 0 <= lo < hi else None


def range_selector(key: str, lo: int, hi: int) -> str:
    return f"{key}?from={lo};to={hi}"
