"""The rerun recording of a swarm: the blueprint, the logging of one frame (`SwarmLogger`), a recording stream on
one sink, a whole trajectory logged after the run. No zenoh: `swarm simulate --viewer` uses it in its own process,
and the live observer (`agents.viewer.observer`) frame by frame. Robot processes never import it (rerun costs
~60 MB).
"""

from __future__ import annotations

import atexit
import os
import socket
import subprocess
import threading
import time
import uuid

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from swarm.membership import shifted_offsets
from swarm.metrics import error_series, wrap_angle
from swarm.scenarios import Scenario

APP_ID = "swarm"


def serve_url(ports: str, bind: str | None = None) -> str:
    """The web viewer's address for `--viewer serve=WEB_PORT:GRPC_PORT` (on this host; `bind`: the address it
    listens on, if one)."""
    web, grpc = ports.split(":")
    host = "127.0.0.1" if bind in (None, "0.0.0.0", "::") else bind
    return f"http://{host}:{web}/?url=rerun%2Bhttp://{host}:{grpc}/proxy"


def serve_line(ports: str, keep_serving: bool = False, bind: str | None = None, why: str = "") -> str:
    """The line that says where the web viewer is; `bind`: the one address it listens on (None: every interface);
    `why`: why that address."""
    where = "" if bind is None else f"; listening on {bind} only{why}"
    return (f"web viewer: {serve_url(ports, bind)} ({'until Ctrl-C' if keep_serving else 'for as long as the run lasts'}"
            f"{where})")


def start_bound_server(bind: str, web: int, grpc: int, timeout_s: float = 20.0) -> subprocess.Popen:
    """rerun's own server (`rerun --serve-web --bind ADDR`) for a web viewer that listens on one address only:
    rerun's in-process server (`serve_grpc`, `serve_web_viewer`) listens on every interface. It ends with this
    process (SIGTERM on its death, and at exit); returns once it accepts connections."""
    import rerun_cli

    exe = os.path.join(os.path.dirname(rerun_cli.__file__), "rerun")
    server = subprocess.Popen([exe, "--serve-web", "--bind", bind, "--port", str(grpc), "--web-viewer-port", str(web)],
                              stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              preexec_fn=_die_with_parent)
    atexit.register(_stop, server)
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection((bind, grpc), timeout=0.5):
                return server
        except OSError:
            if server.poll() is not None or time.monotonic() > deadline:
                err = server.stderr.read().decode(errors="replace").strip().splitlines() if server.poll() is not None \
                    else ["it did not listen in time"]
                _stop(server)
                raise OSError(f"the web viewer's server on {bind}: {err[-1] if err else 'exited'}") from None
            try:  # not up yet: a short wait, which ends at once if it died (the look above then says why)
                server.wait(0.05)
            except subprocess.TimeoutExpired:
                pass


def _die_with_parent() -> None:
    import ctypes
    import signal

    ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def _stop(server: subprocess.Popen) -> None:
    if server.poll() is None:
        server.terminate()
        try:
            server.wait(5)
        except subprocess.TimeoutExpired:
            server.kill()


GREY = np.array([170, 170, 170], dtype=np.uint8)  # a robot out of the team
# A robot's safety disc (radius / 2: two discs touch at the least distance) is a ring in the robot's own colour
# around its point, which shrinks to fit inside it, label legible on it (rerun's web viewer draws points opaque:
# a filled disc hid the robot); orange and thicker while its safety filter changes its command.
DISC_ACTING = np.array([255, 140, 0], dtype=np.uint8)
DISC_WIDTH, DISC_WIDTH_ACTING = 0.08, 0.16  # the ring's line radius, in disc radii
DISC_SEGMENTS = 36
ROBOT_IN_DISC = 0.6  # a robot's point radius, in disc radii (at most the usual ROBOT_RADIUS)
ROBOT_RADIUS = 0.15  # [m]
LABEL_COLOUR = np.array([40, 40, 40], dtype=np.uint8)
SAVE_FLUSH_S = 2.0  # a saved recording is written in chunks of at most this much wall time (or 2 MiB)
BACKLOG_FRAMES = 50  # a viewer this many complete samples behind jumps to the newest (skipping the others)
TRAIL_S = 3.0  # simulated seconds of each robot's trail that are drawn
PALETTE = np.array([[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189], [140, 86, 75],
                    [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207]], dtype=np.uint8)


def _since(seconds: float | None, dt: float) -> rrb.VisibleTimeRanges:
    """What a view shows of an entity's past, on both timelines: the last `seconds` before the time cursor, or all
    of it (None)."""
    inf, cursor = rrb.TimeRangeBoundary.infinite(), rrb.TimeRangeBoundary.cursor_relative
    return rrb.VisibleTimeRanges([
        rrb.VisibleTimeRange("sim_time", start=inf if seconds is None else cursor(seconds=-seconds), end=cursor()),
        rrb.VisibleTimeRange("step", start=inf if seconds is None else cursor(seq=-round(seconds / dt)),
                             end=cursor()),
    ])


def blueprint(dt: float) -> rrb.Blueprint:
    """The 2D view beside the time series of the paper's figures and the event log. The trails and paths are
    short segments logged once each; the view draws the recent ones (trails) or all up to the cursor (paths)."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(name="robots (Figs. 6 and 11)", origin="/world",
                              overrides={"/world/trails": _since(TRAIL_S, dt), "/world/paths": _since(None, dt)}),
            rrb.Vertical(
                rrb.TimeSeriesView(name="centroid x vs x0 (Figs. 3, 8)", origin="/plots/centroid_x"),
                rrb.TimeSeriesView(name="centroid y vs y0 (Figs. 4, 9)", origin="/plots/centroid_y"),
                rrb.TimeSeriesView(name="theta_i - theta0 (Figs. 5, 10)", origin="/plots/heading"),
                rrb.TimeSeriesView(name="errors (4)-(7)", origin="/plots/errors"),
                rrb.TextLogView(name="events", origin="/events"),
                row_shares=[2, 2, 2, 2, 1],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="sim_time", state="collapsed"),
        collapse_panels=True,
    )


class SwarmLogger:
    """Logs frames of a swarm (poses of all robots at one step) to a rerun recording.

    Each sample is logged once: the robots are one entity (m points, m arrows); their trails and the paths of the
    centroid and the reference are the segments from the previous frame to this one (the blueprint shows their
    past); the reference q0 is a moving frame holding its marker and the desired pattern, which are logged when
    the team changes, like the colours and labels; each plot is one row of series per frame."""

    def __init__(self, rec: rr.RecordingStream, scn: Scenario):
        self.rec, self.scn = rec, scn
        self.ids = scn.robot_ids
        self.offsets = scn.offsets.T  # (m, 2)
        self.colors = PALETTE[np.arange(len(self.ids)) % len(PALETTE)]
        self.last_xy: np.ndarray | None = None
        self.last_paths: list | None = None  # the centroid's and the reference's previous points
        self.shown_team: np.ndarray | None = None
        self.disc_colors = self.colors  # set with the team, as its colours
        self.ring = np.zeros((0, 2))
        self.label_offset = np.zeros(2)
        self.team_offsets: np.ndarray | None = None
        self.edges: list[tuple[int, int]] = []
        self.frames = 0
        rec.set_log_time_enabled(False)  # deterministic files: only the simulated-time timelines
        order = np.argsort(np.arctan2(self.offsets[:, 1], self.offsets[:, 0]))
        self.pattern_order = np.append(order, order[0])
        rec.log("plots/heading", rr.SeriesLines(names=[f"theta_{rid} - theta0" for rid in self.ids],
                                                colors=self.colors), static=True)
        centroid_and_ref = [[31, 119, 180], [220, 20, 20]]
        for path, names, colors in [
                ("plots/centroid_x", ["mean x_i", "x0"], centroid_and_ref),
                ("plots/centroid_y", ["mean y_i", "y0"], centroid_and_ref),
                ("plots/errors", ["centroid error [m]", "heading error [rad]", "formation error [m]"],
                 [[31, 119, 180], [255, 127, 14], [44, 160, 44]])]:
            rec.log(path, rr.SeriesLines(names=names, colors=colors), static=True)
        disc = 0.5 * scn.safety.radius if scn.safety is not None else None
        robot = ROBOT_RADIUS if disc is None else min(ROBOT_RADIUS, ROBOT_IN_DISC * disc)
        rec.log("world/robots", rr.Points2D.from_fields(radii=robot), static=True)
        self.label_offset = np.full(2, 0.5 * (robot if disc is None else disc) + 0.05)
        rec.log("world/labels", rr.Points2D.from_fields(radii=0.02), static=True)
        # a visible time range joins each segment with the components logged at its own time: static colours
        rec.log("world/trails", rr.LineStrips2D.from_fields(radii=0.02, colors=self.colors), static=True)
        rec.log("world/graph", rr.LineStrips2D.from_fields(colors=[[120, 120, 120]], radii=0.03), static=True)
        # strip 0: the team's centroid (Figs. 6, 11), strip 1: the reference q0
        rec.log("world/paths", rr.LineStrips2D.from_fields(colors=[[0, 0, 0], [220, 20, 20]], radii=[0.03, 0.02]),
                static=True)
        rec.log("world/reference/q0", rr.Points2D([[0.0, 0.0]], radii=0.2, colors=[[220, 20, 20]], labels=["q0"]),
                static=True)
        rec.log("world/reference/pattern", rr.LineStrips2D.from_fields(colors=[[230, 30, 30]], radii=0.03),
                static=True)
        if scn.safety is not None:
            self._safety_static(scn.safety)
        if scn.gains.adaptive:  # each robot's sliding gains as they adapt
            rec.log("plots/rho", rr.SeriesLines(names=[f"rho{q}_{rid}" for q in (1, 2) for rid in self.ids],
                                                colors=np.concatenate([self.colors, self.colors])), static=True)

    def _safety_static(self, safety) -> None:
        """The ring of each robot's safety disc (DISC_ACTING) and the arena's walls."""
        angle = np.linspace(0.0, 2 * np.pi, DISC_SEGMENTS + 1)
        self.ring = 0.5 * safety.radius * np.stack([np.cos(angle), np.sin(angle)], axis=1)  # (segments + 1, 2)
        if safety.arena is not None:
            x0, x1, y0, y1 = safety.arena
            self.rec.log("world/arena", rr.LineStrips2D([[[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]],
                                                        colors=[[90, 90, 90]], radii=0.03), static=True)

    def _time(self, step: int) -> None:
        self.rec.set_time("step", sequence=step)
        self.rec.set_time("sim_time", duration=step * self.scn.dt)

    def set_graph(self, step: int, name: str, edges: list) -> None:
        """The communication graph from `step` on (robot id pairs)."""
        self.edges = [(int(e[0]), int(e[1])) for e in edges]
        self.event(step, f"topology: graph {name!r} from step {step} (t = {step * self.scn.dt:g} s)")

    def set_edges(self, step: int, edges: list[tuple[int, int]]) -> None:
        """A range-limited graph's edges at `step` (robot id pairs, i < j); a change is a line of the log."""
        old, new = set(self.edges), set(edges)
        if old != new:
            gone, came = sorted(old - new), sorted(new - old)
            text = ", ".join([*(f"+{a}-{b}" for a, b in came), *(f"-{a}-{b}" for a, b in gone)])
            self.event(step, f"communication: edges {text} ({len(new)} now)")
        self.edges = list(edges)

    def event(self, step: int, text: str, level: str = "INFO") -> None:
        self._time(step)
        self.rec.log("events", rr.TextLog(text, level=level))

    def _team(self, on: np.ndarray) -> None:
        """Colours, labels and the desired pattern of the robots present (the paper's red pentagon, placed at the
        reference): logged at the first frame and whenever the team changes."""
        if self.shown_team is not None and np.array_equal(self.shown_team, on):
            return
        self.shown_team = on.copy()
        colors = np.where(on[:, None], self.colors, GREY)
        self.disc_colors = colors
        labels = [str(rid) if on[j] else f"{rid} (out)" for j, rid in enumerate(self.ids)]
        self.rec.log("world/robots", rr.Points2D.from_fields(colors=colors))
        # the ids beside the robots, on their own tiny dark points (a label on the robot's point is drawn in its
        # colour, faint on it)
        self.rec.log("world/labels", rr.Points2D.from_fields(colors=LABEL_COLOUR, labels=labels, show_labels=True))
        self.rec.log("world/robots/heading", rr.Arrows2D.from_fields(colors=colors))
        self.team_offsets = offsets = shifted_offsets(self.scn.offsets, on).T  # (m, 2), used by every frame's errors
        ring = [j for j in self.pattern_order[:-1] if on[j]]
        self.rec.log("world/reference/pattern", rr.LineStrips2D.from_fields(strips=[offsets[ring + ring[:1]]]))

    def frame(self, step: int, poses: np.ndarray, ref: np.ndarray | None, active=None, filtering=None,
              rho=None) -> None:
        """poses (m, 3): x, y, theta of every robot in file order at `step`; ref (3,): x0, y0, theta0 or None;
        `active` (m,) bool: who is in the team (the others are drawn grey where they were left), None: all;
        `filtering` (m,) bool: whose safety filter changed its command (its disc turns orange), None: nobody;
        `rho` (2, m): the adaptive sliding gains, None: fixed ones."""
        rec = self.rec
        self._time(step)
        on = np.ones(len(self.ids), dtype=bool) if active is None else np.asarray(active, dtype=bool)
        self._team(on)
        xy = np.asarray(poses[:, :2], dtype=np.float64)
        heading = np.stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])], axis=1)
        rec.log("world/robots", rr.Points2D.from_fields(positions=xy))
        rec.log("world/labels", rr.Points2D.from_fields(positions=xy + self.label_offset))
        rec.log("world/robots/heading", rr.Arrows2D.from_fields(origins=xy, vectors=0.6 * heading))
        if self.last_xy is not None:
            rec.log("world/trails", rr.LineStrips2D.from_fields(strips=np.stack([self.last_xy, xy], axis=1)))
        self.last_xy = xy
        if rho is not None:
            rec.log("plots/rho", rr.Scalars(np.asarray(rho, dtype=np.float64).reshape(-1)))
        if self.scn.safety is not None:
            acting = np.zeros(len(xy), dtype=bool) if filtering is None else np.asarray(filtering, dtype=bool)
            width = 0.5 * self.scn.safety.radius * np.where(acting, DISC_WIDTH_ACTING, DISC_WIDTH)
            rec.log("world/safety", rr.LineStrips2D.from_fields(
                strips=xy[:, None, :] + self.ring[None], radii=width,
                colors=np.where(acting[:, None], DISC_ACTING, self.disc_colors)))
        index = self.scn.index_of
        segs = [[xy[index[i]], xy[index[j]]] for i, j in self.edges if i in index and j in index]
        rec.log("world/graph", rr.LineStrips2D.from_fields(strips=segs))
        centroid = xy[on].mean(axis=0)  # the team's
        points = [centroid] if ref is None else [centroid, np.asarray(ref[:2], dtype=np.float64)]
        if self.last_paths is not None:
            rec.log("world/paths", rr.LineStrips2D.from_fields(strips=[[a, b] for a, b in zip(self.last_paths, points)]))
        self.last_paths = points
        if ref is None:  # the last step has no reference sample
            rec.log("plots/centroid_x", rr.Scalars(centroid[:1]))
            rec.log("plots/centroid_y", rr.Scalars(centroid[1:]))
        else:
            rec.log("world/reference", rr.Transform3D(translation=[float(ref[0]), float(ref[1]), 0.0]))
            offsets = self.team_offsets  # the pattern of the robots present
            rec.log("plots/centroid_x", rr.Scalars([centroid[0], ref[0]]))
            rec.log("plots/centroid_y", rr.Scalars([centroid[1], ref[1]]))
            rec.log("plots/heading", rr.Scalars(wrap_angle(poses[:, 2] - ref[2])))
            err = error_series(poses[None, :, 0], poses[None, :, 1], poses[None, :, 2], ref[None, :3],
                               offsets[:, 0], offsets[:, 1], on[None, :])
            rec.log("plots/errors", rr.Scalars([float(err[name][0]) for name in ("centroid", "heading", "formation")]))
        self.frames += 1


def open_recording(sink: str, target: str | None, scn: Scenario,
                   bind: str | None = None) -> tuple[rr.RecordingStream, str | None]:
    """A recording stream on one sink: save (target = .rrd path), spawn, connect (target = URL or None), serve
    (on every interface, or on the address `bind` only). Returns (stream, a line telling the user where to look,
    or None)."""
    # a file is read later: larger chunks. rerun's default flushes every 0.2 s, and each chunk carries its schema
    # (~1.5 kB, at 100 frames/s most of the file). Longer than 2 s buys nothing: the file is no smaller, and the
    # batch waiting to be written costs memory (10 s: ~50 MB more for 50 robots). A viewer watching live gets the
    # default
    batching = rr.ChunkBatcherConfig(flush_tick=SAVE_FLUSH_S) if sink == "save" else None
    rec = rr.RecordingStream(APP_ID, recording_id=f"{scn.name}-{uuid.uuid4().hex[:8]}", batcher_config=batching)
    bp = blueprint(scn.dt)
    if sink == "save":
        rec.save(target, default_blueprint=bp)
        return rec, f"recording: {target} (open it with: rerun {target})"
    if sink == "spawn":
        rec.spawn(default_blueprint=bp)
        return rec, None
    if sink == "connect":
        if target:
            rec.connect_grpc(target, default_blueprint=bp)
        else:
            rec.connect_grpc(default_blueprint=bp)
        return rec, None
    if sink == "serve":  # target: "WEB_PORT:GRPC_PORT", checked free by the caller
        web, grpc = (int(p) for p in target.split(":"))
        if bind is not None:
            start_bound_server(bind, web, grpc)
            rec.connect_grpc(f"rerun+http://{bind}:{grpc}/proxy", default_blueprint=bp)
            return rec, serve_line(target, bind=bind)
        url = rec.serve_grpc(grpc_port=grpc, default_blueprint=bp)
        rr.serve_web_viewer(web_port=web, open_browser=False, connect_to=url)
        return rec, serve_line(target)
    raise ValueError(f"--viewer: unknown sink {sink!r}")


def log_trajectory(logger: SwarmLogger, traj, record_steps: np.ndarray, graph_at) -> None:
    """Log an in-process run (swarm simulate) sample by sample; `graph_at(step)` -> (name, edges) of the graph
    in use (over the robots in the team)."""
    current = None
    pairs = None if traj.graph is None else traj.graph.pairs  # [communication]: each sample's own edges
    ids = logger.scn.robot_ids
    for r, step in enumerate(record_steps):
        if pairs is not None:
            logger.set_edges(int(step), [(ids[a], ids[b]) for a, b in pairs[r]])
        elif traj.graph is None:
            name, edges = graph_at(int(step))
            if (name, edges) != current:
                logger.set_graph(int(step), name, edges)
                current = (name, edges)
        poses = np.stack([traj.x[r], traj.y[r], traj.theta[r]], axis=1)
        filtering = None if traj.filtering is None else traj.filtering[r]
        rho = None if traj.rho is None else traj.rho[:, r]
        logger.frame(int(step), poses, traj.ref[r], None if traj.active is None else traj.active[r], filtering, rho)


# ---- the live observer process --------------------------------------------------------------------------------


def serve_until_interrupted(rec: rr.RecordingStream) -> None:
    """Keep a served recording up (the gRPC server lives as long as its stream) until Ctrl-C or SIGTERM."""
    try:
        threading.Event().wait()  # ends with the KeyboardInterrupt of Ctrl-C or SIGTERM (install_signal_handlers)
    except KeyboardInterrupt:
        pass
    finally:
        rec.disconnect()


def log_simulation(scn: Scenario, traj, sink: tuple[str, str | None]) -> tuple[rr.RecordingStream, str | None]:
    """Stream an in-process run to rerun, sample by sample on the simulated-time timeline; returns the stream
    (flushed; the caller disconnects it) and the line telling the user where to look (or None)."""
    rec, where = open_recording(sink[0], sink[1], scn)
    logger = SwarmLogger(rec, scn)
    graphs = {g.name: g for g in scn.topology.graphs}

    def graph_at(step: int) -> tuple[str, tuple]:
        name = scn.schedule.graph_at(step)
        return name, scn.restricted(graphs[name], scn.membership.active_at(step)).edges

    log_trajectory(logger, traj, scn.record_steps(), graph_at)
    rec.flush()
    return rec, where
