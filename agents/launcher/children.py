"""The command lines of the processes a launcher starts: the topology manager, the reference, the robots and the
viewer, each a `python -m swarm ...` (forked by the fork server where it can be)."""

from __future__ import annotations

import sys
from pathlib import Path

from agents.kinds import ViewerSink
from agents.launcher.config import RunConfig
from agents.supervision.forking import ForkPlan

# what the fork server runs (the console script's entry) and imports once before it forks: the processes started
# most (robots, the topology manager, the reference; a run's router imports what it needs after its fork) and the
# light front of their command lines
FORK_PLAN = ForkPlan("swarm.cli.entry:main", ("agents.reference_publisher", "agents.robot.agent",
                                             "agents.topology_manager", "swarm.cli.processes", "swarm.cli.entry"))


def swarm_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "swarm", *args]


class Commands:
    """`endpoint`: the router every child joins; `ns`: the run's namespace."""

    def __init__(self, config: RunConfig, endpoint: str, ns: str):
        self.config, self.endpoint, self.ns = config, endpoint, ns

    def _identity(self, ident: str) -> list[str]:
        secure = self.config.secure
        return [] if secure is None else ["--zenoh-config", str(secure / f"{ident}.json5")]

    def _common(self, ident: str) -> list[str]:
        return ["--connect", self.endpoint, "--namespace", self.ns, "--step-timeout",
                str(self.config.step_timeout_s), "--launcher-grace", str(self.config.launcher_grace_s),
                *self._identity(ident)]

    def router(self) -> list[str]:
        """The run's own router (without --connect): a process of its own, so that it outlives the launcher."""
        cfg = self.config
        own = str(cfg.secure / "router.json5") if cfg.secure else cfg.zenoh_config
        return swarm_command("router", "--listen", self.endpoint, "--for-run", self.ns,
                             *(["--zenoh-config", own] if own else []))

    def topology(self, scenario_file: Path) -> list[str]:
        return swarm_command("topology", *self._common("topology"), "--scenario", str(scenario_file))

    def reference(self) -> list[str]:
        return swarm_command("reference", *self._common("reference"))

    def robot(self, robot_id: int) -> list[str]:
        plant = self.config.plants.get(robot_id)
        drive = [] if plant is None else ["--plant", plant.kind, "--ros-namespace", plant.namespace,
                                          "--ros-domain", str(plant.domain),
                                          *(["--pose-topic", plant.pose_topic] if plant.pose_topic else [])]
        window = [] if self.config.receive_window is None else ["--receive-window", str(self.config.receive_window)]
        return swarm_command("agent", *self._common(f"robot-{robot_id}"), "--robot-id", str(robot_id), *window,
                             *drive)

    def viewer(self) -> list[str]:
        sink, target = self.config.viewer
        flag = {ViewerSink.SAVE: ["--save", str(target)], ViewerSink.SPAWN: ["--spawn"],
                ViewerSink.SERVE: ["--serve", str(target)] + (["--keep-serving"] if self.config.serves_after else [])
                + (["--serve-bind", self.config.serve_bind] if self.config.serve_bind else []),
                ViewerSink.CONNECT: ["--connect-viewer"] + ([target] if target else [])}[sink]
        return swarm_command("viewer", "--connect", self.endpoint, "--namespace", self.ns, "--launcher-grace",
                             str(self.config.launcher_grace_s), *self._identity("observer"), *flag)
