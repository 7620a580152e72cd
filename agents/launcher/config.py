"""Everything a run is told at its start, as one frozen value (`swarm run`'s options, checked at the boundary)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from agents.defaults import (
    JOIN_BASE_S,
    JOIN_PER_ROBOT_S,
    LAUNCHER_GRACE_S,
    MAX_RESTARTS,
    STEP_TIMEOUT_S,
)
from agents.kinds import JournalSync, Mode, OnFailure, Repair, ViewerSink, WhenExhausted
from agents.robot.plant import PlantSpec
from agents.supervision.faults import Fault
from swarm.scenarios import Scenario


@dataclass(frozen=True)
class RunConfig:
    """One distributed run. `connect`: join this router instead of being one (embedded); `external_agents`: the
    robots are started elsewhere (other hosts); `viewer`: (sink, target) of `swarm viewer`; `secure`: the folder of
    `swarm secure init` (every process joins with its own identity); `zenoh_config`: this process's own zenoh
    configuration only (and the run's own router's, without `connect`); `plants`: robot id -> how a robot not driving its own simulation drives its robot."""

    scn: Scenario
    work_dir: Path
    mode: Mode = Mode.LOCKSTEP
    connect: str | None = None
    external_agents: bool = False
    namespace: str | None = None
    step_timeout_s: float = STEP_TIMEOUT_S
    join_timeout_s: float | None = None  # default: JOIN_BASE_S + JOIN_PER_ROBOT_S per robot
    receive_window: float | None = None  # None: RECEIVE_WINDOW, or 0 with [network]'s trigger (the robot decides)
    viewer: tuple[ViewerSink, str | None] | None = None
    keep_serving: bool = False  # a web viewer goes on serving the finished run
    serve_bind: str | None = None  # the one address a served web viewer listens on (None: every interface)
    on_failure: OnFailure = OnFailure.RESTART
    max_restarts: int = MAX_RESTARTS
    when_exhausted: WhenExhausted = WhenExhausted.FAIL
    repair: Repair = Repair.CHAIN
    faults: tuple[Fault, ...] = ()
    secure: Path | None = None
    zenoh_config: str | None = None
    plants: dict[int, PlantSpec] = field(default_factory=dict)
    extra_env: dict[str, str] = field(default_factory=dict)
    launcher_grace_s: float = LAUNCHER_GRACE_S  # with no launcher, the others hold this long (for --resume)
    journal_sync: JournalSync = JournalSync.END

    def __post_init__(self):
        # the str enums accept their words too (benchmarks and tests write mode="realtime")
        object.__setattr__(self, "mode", Mode(self.mode))
        object.__setattr__(self, "on_failure", OnFailure(self.on_failure))
        object.__setattr__(self, "when_exhausted", WhenExhausted(self.when_exhausted))
        object.__setattr__(self, "repair", Repair(self.repair))
        object.__setattr__(self, "journal_sync", JournalSync(self.journal_sync))
        object.__setattr__(self, "faults", tuple(sorted(self.faults, key=lambda f: f.at_s)))
        if self.viewer is not None:
            object.__setattr__(self, "viewer", (ViewerSink(self.viewer[0]), self.viewer[1]))
        if self.secure is not None:
            object.__setattr__(self, "secure", Path(self.secure).resolve())

    @property
    def join_timeout(self) -> float:
        if self.join_timeout_s is not None:
            return self.join_timeout_s
        return JOIN_BASE_S + JOIN_PER_ROBOT_S * len(self.scn.robots)

    @property
    def serves_after(self) -> bool:
        """The web viewer outlives the run (--keep-serving with --viewer serve)."""
        return self.keep_serving and self.viewer is not None and self.viewer[0] == ViewerSink.SERVE

    @property
    def keeps_checkpoints(self) -> bool:
        """Restarts need them: every policy but fail."""
        return self.on_failure != OnFailure.FAIL
