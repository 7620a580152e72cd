"""What a run gives back to Python: `swarm.simulate` and `swarm.run` return a `Result`, the same for both.

Its arrays are the run's samples (the scenario's record steps), columns in robot file order; its figures are those
of metrics.json. Drawing (`figures`, matplotlib) and the rerun recording (`to_rerun`) are imported only when asked
for, so a Result costs numpy alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from swarm.metrics import errors
from swarm.scenarios import Scenario
from swarm.simulator import Trajectory


@dataclass(frozen=True, eq=False)  # arrays inside: two results are compared by their arrays, not ==
class Result:
    """One run of a scenario: its samples, its errors and its figures.

    Arrays (n samples, m robots): `t` (n,) [s]; `x`, `y` (n, m) [m]; `theta` (n, m) [rad]; `x0`, `y0`, `theta0`
    (n,) the reference [m, m, rad]; `centroid_error`, `formation_error` (n,) [m] and `heading_error` (n,) [rad],
    the paper's (6)-(7), (4) and (5) over the robots in the team; `rho` (2, n, m) each robot's rho1, rho2 with
    adaptive gains (None without); `active` (n, m) who was in the team. `metrics` is metrics.json's object,
    `run_dir` the folder of a distributed run (None for a simulation not saved)."""

    scenario: Scenario
    trajectory: Trajectory = field(repr=False)
    metrics: dict = field(repr=False)
    run_dir: Path | None = None

    # ---- the samples -------------------------------------------------------------------------------------------
    @property
    def mode(self) -> str:
        """simulate, lockstep or realtime."""
        return self.metrics["mode"]

    @property
    def t(self) -> np.ndarray:
        return self.trajectory.t

    @property
    def x(self) -> np.ndarray:
        return self.trajectory.x

    @property
    def y(self) -> np.ndarray:
        return self.trajectory.y

    @property
    def theta(self) -> np.ndarray:
        return self.trajectory.theta

    @property
    def x0(self) -> np.ndarray:
        return self.trajectory.ref[:, 0]

    @property
    def y0(self) -> np.ndarray:
        return self.trajectory.ref[:, 1]

    @property
    def theta0(self) -> np.ndarray:
        return self.trajectory.ref[:, 2]

    @property
    def rho(self) -> np.ndarray | None:
        return self.trajectory.rho

    @property
    def active(self) -> np.ndarray:
        a = self.trajectory.active
        return np.ones(self.x.shape, dtype=bool) if a is None else a

    @property
    def centroid_error(self) -> np.ndarray:
        return self._errors["centroid"]

    @property
    def heading_error(self) -> np.ndarray:
        return self._errors["heading"]

    @property
    def formation_error(self) -> np.ndarray:
        return self._errors["formation"]

    @property
    def _errors(self) -> dict[str, np.ndarray]:
        cached = self.__dict__.get("_errors_cache")
        if cached is None:
            cached = errors(self.scenario, self.trajectory)
            object.__setattr__(self, "_errors_cache", cached)
        return cached

    # ---- the figures of metrics.json ----------------------------------------------------------------------------
    @property
    def final_centroid_error(self) -> float:
        """[m] at the last sample."""
        return self.metrics["final"]["centroid_error"]

    @property
    def final_heading_error(self) -> float:
        """[rad] at the last sample."""
        return self.metrics["final"]["heading_error"]

    @property
    def final_formation_error(self) -> float:
        """[m] at the last sample."""
        return self.metrics["final"]["formation_error"]

    @property
    def settling_time(self) -> dict[str, float | None]:
        """centroid, heading, formation -> when [s] the error comes to stay within its tolerance (None: never)."""
        return dict(self.metrics["settling_time"])

    @property
    def wall_seconds(self) -> float:
        return self.metrics["wall_seconds"]

    @property
    def steps_per_second(self) -> float | None:
        return self.metrics["steps_per_second"]

    # ---- what a result is turned into ----------------------------------------------------------------------------
    def save(self, out_dir: str | Path) -> Path:
        """Write the run folder of `swarm simulate` (metrics.json, scenario.toml, trajectory.npz) into `out_dir`;
        `swarm report` reads it. Returns the folder."""
        from swarm.artifacts import write_run_folder

        out = Path(out_dir)
        write_run_folder(out, self.scenario, self.trajectory, self.metrics)
        return out

    def figures(self) -> dict:
        """The paper's figures (3-6, or 8-11 for a switching graph), the formation error and, with [safety], the
        least distance: name -> matplotlib Figure (the caller shows, saves or closes them)."""
        from swarm.report import report_figures

        return report_figures(self.scenario, self.trajectory)

    def to_rerun(self, path: str | Path) -> Path:
        """Write a rerun recording of the run (the viewer's 2D view, its plots and graphs) to `path` (.rrd);
        `rerun PATH` opens it."""
        from agents.viewer.recording import log_simulation

        out = Path(path)
        if out.suffix != ".rrd":
            raise ValueError(f"path: {str(out)!r} must end in .rrd (a rerun recording)")
        out.parent.mkdir(parents=True, exist_ok=True)
        rec, _ = log_simulation(self.scenario, self.trajectory, ("save", str(out)))
        rec.disconnect()
        return out

    def __repr__(self) -> str:
        return (f"Result({self.scenario.name!r}, {self.mode}, {len(self.t)} samples of {self.x.shape[1]} robots, "
                f"final errors: centroid {self.final_centroid_error:.4g} m, heading {self.final_heading_error:.4g} "
                f"rad, formation {self.final_formation_error:.4g} m)")
