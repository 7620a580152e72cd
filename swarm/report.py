"""`swarm report RUN_DIR`: PNG figures in the style of the paper's Figs. 3-6 (fixed graph) or 8-11 (switching
graph) from a run folder's trajectory.npz and scenario.toml, plus the formation error (4), which the paper omits.
matplotlib is imported here only (Agg backend, no display needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from swarm.artifacts import load_trajectory
from swarm.metrics import errors, team, wrap_angle
from swarm.scenario import ScenarioError, load_scenario

SIZE_IN, DPI = (6.4, 4.8), 100  # 640 x 480 px


def figure_names(switching: bool) -> dict[str, str]:
    n = 8 if switching else 3
    return {
        "centroid_x": f"fig{n}_centroid_x.png",
        "centroid_y": f"fig{n + 1}_centroid_y.png",
        "heading": f"fig{n + 2}_heading_error.png",
        "path": f"fig{n + 3}_path.png",
        "formation": "formation_error.png",
    }


def write_report(run_dir: Path) -> list[Path]:
    """Write the figures into `run_dir`; returns their paths. Raises ScenarioError for a folder that is not a run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for name in ("trajectory.npz", "scenario.toml"):
        if not (run_dir / name).is_file():
            raise ScenarioError(f"RUN_DIR: {str(run_dir)!r} has no {name} (expected the folder of `swarm simulate` "
                                f"or `swarm run`)")
    scn = load_scenario(str(run_dir / "scenario.toml"))
    traj = load_trajectory(run_dir / "trajectory.npz")
    if traj.x.shape[1] != len(scn.robots):
        raise ScenarioError(f"RUN_DIR: trajectory.npz has {traj.x.shape[1]} robots, scenario.toml {len(scn.robots)}")
    switching = len(set(scn.schedule.names)) > 1
    names = figure_names(switching)
    t, ids = traj.t, scn.robot_ids
    active, _, _ = team(scn, traj)  # the centroid is the team's, a lost robot no longer counts
    count = active.sum(axis=1)
    cx = np.where(active, traj.x, 0.0).sum(axis=1) / count
    cy = np.where(active, traj.y, 0.0).sum(axis=1) / count
    written = []

    def save(fig, key):
        path = run_dir / names[key]
        fig.tight_layout()
        fig.savefig(path, dpi=DPI)
        plt.close(fig)
        written.append(path)

    for key, c, r, label in (("centroid_x", cx, traj.ref[:, 0], "x"), ("centroid_y", cy, traj.ref[:, 1], "y")):
        fig, ax = plt.subplots(figsize=SIZE_IN)
        ax.plot(t, c, "-", label=f"centroid of ${label}_i$")
        ax.plot(t, r, "--", label=f"${label}_0$")
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"{label} [m]")
        ax.legend()
        ax.grid(alpha=0.3)
        save(fig, key)

    fig, ax = plt.subplots(figsize=SIZE_IN)
    dtheta = np.where(active, wrap_angle(traj.theta - traj.ref[:, 2:3]), np.nan)  # gaps while out of the team
    for j, rid in enumerate(ids):
        ax.plot(t, dtheta[:, j], label=fr"$\theta_{{{rid}}} - \theta_0$")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("[rad]")
    ax.legend(ncol=min(5, len(ids)) if len(ids) <= 10 else 1, fontsize="small")
    ax.grid(alpha=0.3)
    save(fig, "heading")

    fig, ax = plt.subplots(figsize=SIZE_IN)
    ax.plot(traj.ref[:, 0], traj.ref[:, 1], "-", color="0.2", label="desired path")
    ax.plot(cx, cy, "--", color="tab:blue", label="centroid")
    px, py = scn.offsets
    order = np.argsort(np.arctan2(py, px))
    # the formation at several moments (red pentagons): the start, and spread over the last lap of the reference
    w0 = abs(float(scn.reference.omega0.mean))
    lap = 2 * np.pi / w0 if w0 > 0 else t[-1]
    moments = [0.0] + list(np.linspace(max(0.0, t[-1] - lap), t[-1], 6)[:-1])
    for r in np.searchsorted(t, moments).clip(0, len(t) - 1):
        ring = [j for j in order if active[r, j]]  # the team at that moment
        ring.append(ring[0])
        ax.plot(traj.x[r, ring], traj.y[r, ring], "-", color="tab:red", lw=1)
        ax.plot(traj.x[r, ring], traj.y[r, ring], ".", color="tab:red")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend()
    ax.grid(alpha=0.3)
    save(fig, "path")

    fig, ax = plt.subplots(figsize=SIZE_IN)
    err = errors(scn, traj)
    ax.semilogy(t, np.maximum(err["formation"], 1e-6), label="formation error (4) [m]")
    ax.semilogy(t, np.maximum(err["centroid"], 1e-6), label="centroid error (6)-(7) [m]")
    ax.semilogy(t, np.maximum(err["heading"], 1e-6), label="heading error (5) [rad]")
    ax.set_xlabel("t [s]")
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    save(fig, "formation")
    return written
