"""The Python API, what `import swarm` gives: a scenario, its simulation, a sweep of its variants and the
distributed run, each a function the command line calls too (docs/api.md).

    import swarm
    scn = swarm.scenario("paper-switching").replace("gains.k1", 3.0)
    result = swarm.simulate(scn, duration=20.0)          # numpy arrays, the figures of metrics.json
    rows = swarm.sweep(scn, vary={"gains.k1": [1, 2, 4]})  # one dict per variant
    result = swarm.run(scn, mode="lockstep")            # one OS process per robot, the same Result

Bad input raises the command line's one-line errors as exceptions: ScenarioError (a ValueError) for a scenario,
SweepError for a sweep's options, RunError for a distributed run that failed (its message names the process).
`simulate` and `sweep` stay in the numeric core (numpy); `run` loads zenoh and the processes when it is called.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from swarm.result import Result
from swarm.scenarios import Scenario, ScenarioError, load_scenario
from swarm.sweeps.rows import SweepRows


class RunError(RuntimeError):
    """A distributed run that failed; the message names the process and what happened."""


def scenario(name_or_path: str | os.PathLike) -> Scenario:
    """A built-in scenario by name (`paper-fixed`, `paper-switching`, `crossing`, ...) or a TOML file, validated.
    `Scenario.replace` makes variants of it."""
    return load_scenario(os.fspath(name_or_path))


def _scenario_of(scn: Scenario | str | os.PathLike, duration: float | None) -> Scenario:
    if isinstance(scn, (str, os.PathLike)):
        scn = scenario(scn)
    elif not isinstance(scn, Scenario):
        raise TypeError(f"scn: expected a Scenario, a built-in name or a TOML path, got {type(scn).__name__}")
    return scn.with_duration(duration)


def simulate(scn: Scenario | str | os.PathLike, *, duration: float | None = None,
             progress: Callable[[int], None] | None = None) -> Result:
    """Integrate every robot together in this process, as `swarm simulate` does (every distributed run in
    lockstep equals it bit for bit). `duration` [s] overrides the scenario's; `progress(step)` is called as the
    run goes. Returns the Result (nothing is written: `result.save(dir)` writes the run folder)."""
    from swarm.metrics import run_metrics
    from swarm.simulator import simulate as integrate

    scn = _scenario_of(scn, duration)
    traj, wall = integrate(scn, progress=progress)
    return Result(scn, traj, run_metrics(scn, traj, mode="simulate", wall_seconds=wall))


def sweep(scn: Scenario | str | os.PathLike, *, vary: Mapping[str, Sequence] | None = None, zipped: bool = False,
          seeds: int = 1, perturb_initial: tuple[float, float] | None = None, duration: float | None = None,
          labels: Mapping[str, str] | None = None, workers: int | None = None, cluster: str | None = None,
          out: str | os.PathLike | None = None) -> SweepRows:
    """Run `scn` over a grid of varied fields (`vary`: dotted path -> values, numbers or vectors; `zipped`: the
    i-th values together instead of every combination) and `seeds` random starts (`perturb_initial` = (sigma_xy
    [m], sigma_theta [rad]) of normal noise on every robot's start), batched and vectorised, on `workers` local
    processes (default: every usable core) or a Dask scheduler at `cluster` (tcp://HOST:PORT). `labels`: a
    readable name for a varied path, used by the plots. Returns one dict per variant (`rows.dataframe()` for
    pandas); with `out`, also writes the folder of `swarm sweep` (sweep.csv, sweep.json, the plots)."""
    from swarm.sweeps.execute import execute
    from swarm.sweeps.spec import define_values

    scn = _scenario_of(scn, duration)
    definition = define_values(scn, dict(vary or {}), zipped=zipped, seeds=seeds, perturb=perturb_initial,
                               labels=dict(labels or {}))
    return execute(definition, scn, workers=workers, cluster=cluster, out=None if out is None else Path(out))


def run(scn: Scenario | str | os.PathLike, *, mode: str = "lockstep", duration: float | None = None,
        out: str | os.PathLike | None = None, viewer: str | None = None, faults: Sequence[str] = (),
        status: Callable[[str], None] | None = None, **options: Any) -> Result:
    """The distributed run of `swarm run`, blocking until it ends: a zenoh router on a free loopback port (or
    `connect=` one), the reference, the topology manager and one OS process per robot. `mode`: lockstep (equal to
    `simulate` bit for bit) or realtime; `out`: the run folder (default runs/<time>-<name>; its logs, metrics and
    journal are kept); `viewer`: None, "save" (recording.rrd in the folder) or "connect[=URL]"; `faults`:
    "ACTION:PROCESS@T" as `--fault` takes them; `status(line)` hears the launcher's notes. Any other option of
    agents.launcher.config.RunConfig by name (on_failure="drop", max_restarts=2, namespace=..., ...).
    Raises RunError naming the process when the run fails."""
    from agents.launcher.config import RunConfig
    from agents.supervision.faults import parse_fault

    scn = _scenario_of(scn, duration)
    if scn.network is not None and mode == "realtime" and scn.network.refused_in_realtime():
        raise RunError(scn.network.refused_in_realtime())
    parsed = []
    for text in faults:
        try:
            parsed.append(parse_fault(text, scn.robot_ids, scn.duration))
        except ValueError as exc:
            raise RunError(str(exc)) from None
    folder = Path(out) if out is not None else default_folder(scn)
    sink = _viewer_sink(viewer, folder.resolve())
    try:
        config = RunConfig(scn, folder, mode=mode, viewer=sink, faults=tuple(parsed), **options)
    except TypeError as exc:
        raise TypeError(f"swarm.run: {exc} (the options are RunConfig's fields)") from None
    except ValueError as exc:
        raise RunError(f"swarm.run: {exc}") from None
    return launch(config, status=status)


def launch(config, *, resumed=None, progress: Callable[[int], None] | None = None,
           status: Callable[[str], None] | None = None, keep: Callable | None = None) -> Result:
    """Run a RunConfig to its end and write its folder (metrics.json, scenario.toml, trajectory.npz,
    reports.json); the Result. `keep(launcher)` is called before the launcher lets its processes go (the
    command line serves the finished run's viewer from there)."""
    import json

    from agents.launcher.failures import LaunchError
    from agents.launcher.launcher import Launcher
    from swarm.artifacts import write_run_folder
    from swarm.metrics import run_metrics

    launcher = Launcher(config, progress=progress, resumed=resumed, status=status or (lambda line: None))
    try:
        traj, wall, extras = launcher.run()
    except LaunchError as exc:
        raise RunError(str(exc)) from None
    scn = launcher.final_scenario  # as it happened: the team's changes and live graph changes included
    metrics = run_metrics(scn, traj, mode=config.mode.value, wall_seconds=wall, **extras)
    write_run_folder(config.work_dir, scn, traj, metrics)
    (config.work_dir / "reports.json").write_text(json.dumps(launcher.reports, indent=1) + "\n", encoding="utf-8")
    launcher.finish()
    if keep is not None:
        keep(launcher)
    return Result(scn, traj, metrics, run_dir=config.work_dir)


def default_folder(scn: Scenario, kind: str = "") -> Path:
    """runs/<timestamp>-<kind><scenario>/ (git-ignored; `kind` e.g. "sweep-"), a fresh one."""
    import re
    from datetime import datetime

    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    name = kind + (re.sub(r"[^A-Za-z0-9_.-]+", "-", scn.name).strip("-") or "run")
    path = Path("runs") / f"{stamp}-{name}"
    k = 1
    while path.exists():
        k += 1
        path = Path("runs") / f"{stamp}-{name}-{k}"
    return path


def _viewer_sink(viewer: str | None, folder: Path) -> tuple[str, str | None] | None:
    if viewer is None or viewer == "none":
        return None
    mode, _, arg = viewer.partition("=")
    if mode == "save" and not arg:
        return "save", str(folder / "recording.rrd")
    if mode == "connect":
        return "connect", arg or None
    raise RunError(f"viewer: {viewer!r} is not a viewer of swarm.run (None, 'save', 'connect[=URL]')")


__all__ = ["Result", "RunError", "Scenario", "ScenarioError", "run", "scenario", "simulate", "sweep"]
