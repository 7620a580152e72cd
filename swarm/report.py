"""`swarm report RUN_DIR`: PNG figures in the style of the paper's Figs. 3-6 (fixed graph) or 8-11 (switching
graph) from a run folder's trajectory.npz and scenario.toml, plus the formation error (4), which the paper omits,
and with [safety] the least distance between two robots against time.
matplotlib is imported here only (Agg backend, no display needed)."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np

from swarm.artifacts import load_trajectory
from swarm.membership import shifted_offsets
from swarm.metrics import errors, least_distance_series, team, wrap_angle
from swarm.safety import discretisation_bound
from swarm.scenarios import ScenarioError, load_scenario

SIZE_IN, DPI = (6.4, 4.8), 100  # 640 x 480 px


def figure_names(switching: bool) -> dict[str, str]:
    n = 8 if switching else 3
    return {
        "centroid_x": f"fig{n}_centroid_x.png",
        "centroid_y": f"fig{n + 1}_centroid_y.png",
        "heading": f"fig{n + 2}_heading_error.png",
        "path": f"fig{n + 3}_path.png",
        "formation": "formation_error.png",
        "least_distance": "least_distance.png",
        "graph": "graph_lambda2.png",
    }


def load_run(run_dir: Path):
    """The scenario and trajectory of a run folder; ScenarioError for a folder that is not a run."""
    for name in ("trajectory.npz", "scenario.toml"):
        if not (run_dir / name).is_file():
            raise ScenarioError(f"RUN_DIR: {str(run_dir)!r} has no {name} (expected the folder of `swarm simulate` "
                                f"or `swarm run`)")
    scn = load_scenario(str(run_dir / "scenario.toml"))
    traj = load_trajectory(run_dir / "trajectory.npz")
    if traj.x.shape[1] != len(scn.robots):
        raise ScenarioError(f"RUN_DIR: trajectory.npz has {traj.x.shape[1]} robots, scenario.toml {len(scn.robots)}")
    return scn, traj


def write_report(run_dir: Path) -> list[Path]:
    """Write the figures into `run_dir`; returns their paths. Raises ScenarioError for a folder that is not a run."""
    scn, traj = load_run(run_dir)
    names = figure_names(len(set(scn.schedule.names)) > 1)
    figures = report_figures(scn, traj)
    import matplotlib.pyplot as plt

    written = []
    for key, fig in figures.items():
        path = run_dir / names[key]
        fig.savefig(path, dpi=DPI)
        plt.close(fig)
        written.append(path)
    traj = until_diverged(traj)
    active, cx, cy = _team_centroid(scn, traj)
    written.append(write_animation(run_dir / ANIMATION, scn, traj, active, cx, cy))
    return written


def report_figures(scn, traj) -> dict:
    """The figures of a run, key (figure_names) -> matplotlib Figure, laid out (Agg backend unless one is chosen:
    no display needed)."""
    import matplotlib

    if "matplotlib.pyplot" not in sys.modules:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    traj = until_diverged(traj)
    active, cx, cy = _team_centroid(scn, traj)
    figures = {"centroid_x": _centroid_figure(plt, traj.t, cx, traj.ref[:, 0], "x"),
               "centroid_y": _centroid_figure(plt, traj.t, cy, traj.ref[:, 1], "y"),
               "heading": _heading_figure(plt, scn, traj, active),
               "path": _path_figure(plt, scn, traj, active, cx, cy),
               "formation": _errors_figure(plt, scn, traj)}
    if scn.safety is not None:
        figures["least_distance"] = _least_distance_figure(plt, scn, traj)
    if traj.graph is not None:
        figures["graph"] = _graph_figure(plt, scn, traj)
    for fig in figures.values():
        fig.tight_layout()
    return figures


def until_diverged(traj):
    """The samples before a run's state left the floating-point range (metrics' diverged_at_s): the figures draw
    what there is to see, not axes scaled to infinity."""
    finite = np.isfinite(traj.x) & np.isfinite(traj.y) & np.isfinite(traj.theta)
    finite &= (np.abs(traj.x) < DIVERGED_M) & (np.abs(traj.y) < DIVERGED_M)
    rows = finite.all(axis=1)
    if rows.all():
        return traj
    n = max(1, int(np.argmin(rows)))
    cut = {f.name: getattr(traj, f.name) for f in dataclasses.fields(traj)}
    for name in ("t", "x", "y", "theta", "ref", "active", "filtering"):
        if cut[name] is not None:
            cut[name] = cut[name][:n]
    if cut["rho"] is not None:
        cut["rho"] = cut["rho"][:, :n]
    return dataclasses.replace(traj, **cut)


DIVERGED_M = 1e9  # a robot farther than this [m] has diverged (its numbers are on their way to overflow)


def _team_centroid(scn, traj):
    """(active (n, m), cx (n,), cy (n,)): the centroid is the team's, a lost robot no longer counts."""
    active, _, _ = team(scn, traj)
    count = active.sum(axis=1)
    return (active, np.where(active, traj.x, 0.0).sum(axis=1) / count,
            np.where(active, traj.y, 0.0).sum(axis=1) / count)


def _graph_figure(plt, scn, traj):
    """[communication]: lambda2 of the graph's Laplacian and its edge count against time; a split shaded."""
    g = traj.graph
    t = np.asarray(g.t)
    fig, ax = plt.subplots(figsize=SIZE_IN)
    lam = np.array([np.nan if v is None else v for v in g.lambda2])
    ax.plot(t, lam, "-", label=r"$\lambda_2$ (algebraic connectivity)")
    split = ~np.asarray(g.connected)
    if split.any():
        ax.fill_between(t, 0, 1, where=split, transform=ax.get_xaxis_transform(), color="tab:red", alpha=0.15,
                        label="disconnected")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\lambda_2$")
    ax.grid(alpha=0.3)
    right = ax.twinx()
    right.step(t, g.edges, "-", where="post", color="tab:gray", alpha=0.7, label="edges")
    right.set_ylabel("edges")
    c = scn.communication
    ax.set_title(f"range {c.range:g} m, hysteresis {c.hysteresis:g} m{', maintained' if c.maintain else ''}")
    lines = ax.get_legend_handles_labels()
    more = right.get_legend_handles_labels()
    ax.legend(lines[0] + more[0], lines[1] + more[1], fontsize="small")
    return fig


def _centroid_figure(plt, t, c, r, label: str):
    fig, ax = plt.subplots(figsize=SIZE_IN)
    ax.plot(t, c, "-", label=f"centroid of ${label}_i$")
    ax.plot(t, r, "--", label=f"${label}_0$")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"{label} [m]")
    ax.legend()
    ax.grid(alpha=0.3)
    return fig


def _heading_figure(plt, scn, traj, active):
    ids = scn.robot_ids
    fig, ax = plt.subplots(figsize=SIZE_IN)
    dtheta = np.where(active, wrap_angle(traj.theta - traj.ref[:, 2:3]), np.nan)  # gaps while out of the team
    for j, rid in enumerate(ids):
        ax.plot(traj.t, dtheta[:, j], label=fr"$\theta_{{{rid}}} - \theta_0$")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("[rad]")
    ax.legend(ncol=min(5, len(ids)) if len(ids) <= 10 else 1, fontsize="small")
    ax.grid(alpha=0.3)
    return fig


PATH_SNAPSHOTS = 6  # formations drawn on the path figure: the start, then spread over the reference's last lap


def _path_figure(plt, scn, traj, active, cx, cy):
    """The desired path, the centroid's, each robot's own (thin, in its colour) and the formation at a few
    moments, each labelled with its time and shaded from light (early) to dark (late)."""
    t = traj.t
    fig, ax = plt.subplots(figsize=SIZE_IN)
    colours = plt.get_cmap("tab10")
    for j in range(len(scn.robot_ids)):
        xs, ys = np.where(active[:, j], traj.x[:, j], np.nan), np.where(active[:, j], traj.y[:, j], np.nan)
        ax.plot(xs, ys, "-", lw=0.6, alpha=0.55, color=colours(j % 10),
                label="robots' paths" if j == 0 else None)
    ax.plot(traj.ref[:, 0], traj.ref[:, 1], "-", color="0.2", label="desired path")
    ax.plot(cx, cy, "--", color="tab:blue", label="centroid")
    px, py = scn.offsets
    order = np.argsort(np.arctan2(py, px))
    w0 = abs(float(scn.reference.omega0.mean))
    lap = 2 * np.pi / w0 if w0 > 0 else t[-1]
    moments = [0.0] + list(np.linspace(max(0.0, t[-1] - lap), t[-1], PATH_SNAPSHOTS))
    shades = plt.get_cmap("Reds")(np.linspace(0.45, 1.0, len(moments)))
    for r, shade in zip(np.searchsorted(t, moments).clip(0, len(t) - 1), shades):
        ring = [j for j in order if active[r, j]]  # the team at that moment
        ring.append(ring[0])
        ax.plot(traj.x[r, ring], traj.y[r, ring], ".-", color=shade, lw=1)
        ax.annotate(f"{t[r]:.3g} s", (float(cx[r]), float(cy[r])), ha="center", va="center", fontsize=7,
                    color=shade, bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.7})
    ax.plot([], [], ".-", color=shades[-1], lw=1, label="formation at the time shown")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3)
    return fig


def _errors_figure(plt, scn, traj):
    fig, ax = plt.subplots(figsize=SIZE_IN)
    err = errors(scn, traj)
    ax.semilogy(traj.t, np.maximum(err["formation"], 1e-6), label="formation error (4) [m]")
    ax.semilogy(traj.t, np.maximum(err["centroid"], 1e-6), label="centroid error (6)-(7) [m]")
    ax.semilogy(traj.t, np.maximum(err["heading"], 1e-6), label="heading error (5) [rad]")
    ax.set_xlabel("t [s]")
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    return fig


def _least_distance_figure(plt, scn, traj):
    """With [safety]: the least centre distance between two robots at each sample, against the radius (and the
    radius less the filter's discretisation bound, docs/safety.md)."""
    safety, lim = scn.safety, scn.limits
    d = least_distance_series(traj, safety.sensing_range)
    fig, ax = plt.subplots(figsize=SIZE_IN)
    ax.plot(traj.t, d, "-", label="least distance between two robots [m]")
    ax.axhline(safety.radius, color="tab:red", ls="--", label=f"radius {safety.radius:g} m")
    bound = discretisation_bound(safety, lim.v_max, lim.omega_max, scn.dt)
    if bound < safety.radius:
        ax.axhline(safety.radius - bound, color="tab:red", ls=":", lw=1, label="radius - discretisation bound")
    ax.set_ylim(0.0, safety.sensing_range)
    ax.set_xlim(0.0, float(traj.t[-1]))
    ax.set_xlabel("t [s]")
    ax.set_ylabel("[m] (blank: nobody within sensing range)")
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3)
    return fig


ANIMATION = "swarm.gif"
ANIMATION_FRAMES, ANIMATION_FPS, ANIMATION_SIZE_IN, ANIMATION_DPI = 80, 20, (4.8, 3.6), 80  # 4 s, 384 x 288 px
# (a GIF counts frame times in 10 ms: 20 frames per second is exact)


def write_animation(path: Path, scn, traj, active, cx, cy) -> Path:
    """The 2D view over time as a small GIF to paste into a slide or an issue: the robots (grey while out of the
    team) with their recent trails, the reference q0 and the desired pattern at it, the paths of the reference and
    of the centroid so far. ANIMATION_FRAMES frames spread over the run."""
    import matplotlib.pyplot as plt

    t, x, y, ref = traj.t, traj.x, traj.y, traj.ref
    n, m = x.shape
    rows = np.unique(np.linspace(0, n - 1, min(ANIMATION_FRAMES, n)).round().astype(int))
    trail = max(1, (rows[1] - rows[0]) * 3 if len(rows) > 1 else 1)  # about three frames' worth of motion
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    robot_colors = [colors[j % len(colors)] for j in range(m)]
    px, py = scn.offsets
    order = np.argsort(np.arctan2(py, px))

    fig, ax = plt.subplots(figsize=ANIMATION_SIZE_IN, dpi=ANIMATION_DPI)
    xs, ys = np.concatenate([x.ravel(), ref[:, 0]]), np.concatenate([y.ravel(), ref[:, 1]])
    pad = 0.05 * max(np.ptp(xs), np.ptp(ys), 1.0)
    ax.set_xlim(xs.min() - pad, xs.max() + pad)
    ax.set_ylim(ys.min() - pad, ys.max() + pad)
    ax.set_aspect("equal", adjustable="box")
    ax.grid(alpha=0.3)
    ax.tick_params(labelsize=7)
    ref_path, = ax.plot([], [], "-", color="0.3", lw=0.8)
    centroid_path, = ax.plot([], [], "--", color="tab:blue", lw=0.8)
    pattern, = ax.plot([], [], "-", color="tab:red", lw=1)
    trails = [ax.plot([], [], "-", color=robot_colors[j], lw=0.8, alpha=0.6)[0] for j in range(m)]
    robots = ax.scatter(x[0], y[0], s=14, zorder=3)
    q0 = ax.scatter([ref[0, 0]], [ref[0, 1]], s=24, color="tab:red", marker="x", zorder=3)
    title = ax.set_title(f"{scn.name}: t = {t[-1]:.1f} s", fontsize=8)  # laid out with its longest text

    def draw(r: int):
        ref_path.set_data(ref[: r + 1, 0], ref[: r + 1, 1])
        centroid_path.set_data(cx[: r + 1], cy[: r + 1])
        ring = [j for j in order if active[r, j]]  # the pattern of the team at that moment, placed at q0
        ring.append(ring[0])
        ox, oy = shifted_offsets(scn.offsets, active[r])
        pattern.set_data(ref[r, 0] + ox[ring], ref[r, 1] + oy[ring])
        lo = max(0, r - trail)
        for j, line in enumerate(trails):
            line.set_data(x[lo: r + 1, j], y[lo: r + 1, j])
        robots.set_offsets(np.stack([x[r], y[r]], axis=1))
        robots.set_color([robot_colors[j] if active[r, j] else "0.7" for j in range(m)])
        q0.set_offsets([[ref[r, 0], ref[r, 1]]])
        title.set_text(f"{scn.name}: t = {t[r]:.1f} s")
        return [ref_path, centroid_path, pattern, *trails, robots, q0, title]

    fig.tight_layout()
    frames = list(blitted_frames(fig, draw(int(rows[0])), draw, rows))
    plt.close(fig)
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=1000 // ANIMATION_FPS, loop=0)
    return path


def blitted_frames(fig, moving, draw, rows):
    """The frames of an animation whose axes stand still: the still parts (axes, ticks, grid, labels) are drawn
    once, and each frame draws only what moves over a copy of them (`moving`, the artists `draw(r)` changes).
    Drawing every frame whole, as matplotlib's FuncAnimation does (two to three times each, with its writer's
    savefig), took 13.6 s of a report's 16.6 here, 80 frames; this is the same picture in 2.5 s."""
    from PIL import Image

    canvas = fig.canvas
    for artist in moving:
        artist.set_animated(True)
    canvas.draw()
    still = canvas.copy_from_bbox(fig.bbox)
    for r in rows:
        canvas.restore_region(still)
        for artist in draw(int(r)):
            fig.draw_artist(artist)
        yield Image.fromarray(np.array(canvas.buffer_rgba())).convert("RGB")
