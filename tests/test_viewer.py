"""The rerun viewer (an observer), run folders and `swarm report`."""

from __future__ import annotations

import json
import os
import secrets
import signal
import struct
import subprocess
import sys
import time

import numpy as np
import pytest
from procs import Proc, pids_with
from rerun.chunk import RrdReader
from test_distributed import assert_same_trajectory


def rows_and_texts(path):
    """Rows logged per entity (on the timelines; static ones left out) and the texts of the event log of a saved
    recording, after `rerun rrd verify` has checked that the viewer can load it."""
    verify = subprocess.run([sys.executable, "-m", "rerun", "rrd", "verify", str(path)], capture_output=True,
                            text=True)
    assert verify.returncode == 0, f"rerun rrd verify {path}: {verify.stdout}{verify.stderr}"
    chunks = RrdReader(str(path)).stream().to_chunks()
    rows: dict[str, int] = {}
    texts: list[str] = []
    for c in chunks:
        if c.is_static:
            continue
        rows[c.entity_path] = rows.get(c.entity_path, 0) + c.num_rows
        if c.entity_path == "/events":
            rb = c.to_record_batch()
            col = [n for n in rb.schema.names if n.endswith("TextLog:text")][0]
            texts += [v[0] for v in rb.column(col).to_pylist()]
    return rows, texts


def assert_each_sample_logged_once(rows, logged, team_changes=0):
    """The lean layout: one row per entity and frame; the segments of trails and paths from the second frame on;
    colours, labels and the pattern once more at the start and at each change of the team; the reference (a
    moving frame) and the series wherever the frame has a reference sample (all but the last step's)."""
    assert rows["/world/robots"] == logged + 1 + team_changes
    assert rows["/world/robots/heading"] == logged + 1 + team_changes
    assert rows["/world/graph"] == logged
    assert rows["/world/trails"] == logged - 1 and rows["/world/paths"] == logged - 1
    assert rows["/world/reference/pattern"] == 1 + team_changes
    assert logged - 1 <= rows["/world/reference"] <= logged
    for series in ("centroid_x", "centroid_y"):
        assert rows[f"/plots/{series}"] == logged, series
    for series in ("heading", "errors"):
        assert logged - 1 <= rows[f"/plots/{series}"] <= logged, series
    assert not [e for e in rows if e.startswith("/world/robots/r")]  # no entity per robot: nothing re-logged


def test_saved_recording_of_a_distributed_run(tmp_path):
    """Every sample (or its skipping) and every event, a restart included (robot 2 is killed half-way)."""
    run = Proc("run", "paper-switching", "--duration", "1", "--viewer", "save", "--out", tmp_path, "--json",
               "--fault", "kill:robot-2@0.5")
    code, _, err = run.finish()
    assert code == 0, err
    assert f"recording: {tmp_path.resolve() / 'recording.rrd'}" in err
    rows, texts = rows_and_texts(tmp_path / "recording.rrd")
    (summary,) = [t for t in texts if t.startswith("viewer: logged")]
    logged, skipped = int(summary.split()[2]), int(summary.split()[5])
    assert logged + skipped == 101 and logged >= 50  # one sample per record_interval, some may be skipped
    assert_each_sample_logged_once(rows, logged)
    assert "topology: graph 'fig2' from step 0 (t = 0 s)" in texts
    assert "topology: graph 'fig7' from step 500 (t = 0.5 s)" in texts
    assert sum(t.endswith(" joined") for t in texts) == 6  # five, and robot 2 again
    assert "robot 2 left" in texts
    (restart,) = [t for t in texts if t.startswith("restart: ")]
    assert restart.startswith("restart: robot 2 killed by signal 9 at step ")


def test_simulate_recording_has_every_sample(tmp_path):
    p = Proc("simulate", "paper-fixed", "--duration", "1", "--viewer", "save", "--out", tmp_path)
    code, _, err = p.finish()
    assert code == 0, err
    rows, texts = rows_and_texts(tmp_path / "recording.rrd")
    assert_each_sample_logged_once(rows, 101)
    assert "topology: graph 'fig2' from step 0 (t = 0 s)" in texts
    # the trails and paths are drawn from their segments over a time range, on both timelines: the viewer opens on
    # either, and a range given for one timeline only shows nothing on the other (a 2-point segment, latest-at)
    reader = RrdReader(str(tmp_path / "recording.rrd"))
    ranges = {}
    for c in reader.stream(store=reader.blueprints()[0]).to_chunks():
        if "/ViewContents/overrides/world/" in c.entity_path:
            rb = c.to_record_batch()
            entity = c.entity_path.split("/overrides")[1].removesuffix("/visualizers")
            ranges[entity] = {r["timeline"]: (r["range"]["start"], r["range"]["end"])
                              for r in rb.column("VisibleTimeRanges:ranges").to_pylist()[-1]}
    assert ranges == {"/world/trails": {"sim_time": (-3_000_000_000, 0), "step": (-3000, 0)},  # 3 s, in ns / steps
                      "/world/paths": {"sim_time": (None, 0), "step": (None, 0)}}  # from the start


def test_a_recording_takes_at_most_1_mb_per_robot_minute(tmp_path):
    """The README's figure, in the default layout (record_interval = 10 ms): a 20 s run of five robots, whose
    recording used to be ~12 MB when every frame logged the trails and paths again."""
    assert Proc("simulate", "paper-switching", "--duration", "20", "--viewer", "save", "--out", tmp_path).finish()[0] == 0
    size = (tmp_path / "recording.rrd").stat().st_size
    per_robot_minute = size / (5 * 20 / 60)
    assert per_robot_minute <= 1e6, f"{size} bytes: {per_robot_minute / 1e6:.2f} MB per robot-minute"
    rows_and_texts(tmp_path / "recording.rrd")  # and it verifies


def test_a_killed_viewer_changes_nothing(tmp_path):
    ns = f"t{secrets.token_hex(4)}"
    run = Proc("run", "paper-fixed", "--duration", "8", "--viewer", "save", "--namespace", ns, "--out",
               tmp_path / "run", "--json")
    try:
        run.wait_for_line("processes joined")
        (viewer,) = [pid for pid in pids_with(ns) if " viewer " in _cmd(pid)]
        os.kill(viewer, signal.SIGKILL)
        code, stdout, err = run.finish(timeout_s=60)
    finally:
        run.kill_group()
    assert code == 0, err
    assert f"warning: the viewer (pid {viewer}) exited with code -9; the run goes on" in err, err.splitlines()
    sim = Proc("simulate", "paper-fixed", "--duration", "8", "--out", tmp_path / "sim")
    assert sim.finish()[0] == 0
    assert_same_trajectory(np.load(tmp_path / "sim" / "trajectory.npz"), np.load(tmp_path / "run" / "trajectory.npz"))


def _cmd(pid):
    with open(f"/proc/{pid}/cmdline", "rb") as f:
        return " " + f.read().replace(b"\0", b" ").decode() + " "


def test_run_folder_defaults_to_runs_timestamp_scenario(tmp_path):
    p = Proc("simulate", "paper-fixed", "--duration", "0.2", "--json", cwd=tmp_path)
    code, stdout, err = p.finish()
    assert code == 0, err
    (folder,) = list((tmp_path / "runs").iterdir())
    assert folder.name.endswith("-paper-fixed") and len(folder.name) == len("20261212-120000-paper-fixed")
    assert json.loads((folder / "metrics.json").read_text()) == json.loads(stdout.strip().splitlines()[-1])
    assert (folder / "trajectory.npz").is_file() and (folder / "scenario.toml").is_file()


@pytest.mark.parametrize("scenario,first", [("paper-fixed", 3), ("paper-switching", 8)])
def test_report_writes_the_paper_figures(tmp_path, scenario, first):
    assert Proc("simulate", scenario, "--duration", "2", "--out", tmp_path).finish()[0] == 0
    code, stdout, err = Proc("report", tmp_path).finish()
    assert code == 0, err
    names = [f"fig{first}_centroid_x.png", f"fig{first + 1}_centroid_y.png", f"fig{first + 2}_heading_error.png",
             f"fig{first + 3}_path.png", "formation_error.png"]
    assert [os.path.basename(line) for line in stdout.split()] == names + ["swarm.gif"]
    for name in names:
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
        assert struct.unpack(">II", data[16:24]) == (640, 480)
    from PIL import Image  # comes with matplotlib

    with Image.open(tmp_path / "swarm.gif") as gif:  # the 2D view over time: 80 frames at 20 per second
        assert gif.format == "GIF" and gif.size == (384, 288) and gif.n_frames == 80
        assert gif.info["duration"] * gif.n_frames == 4000  # ms
        first_frame = np.asarray(gif.convert("RGB"))
        gif.seek(gif.n_frames - 1)
        assert not np.array_equal(first_frame, np.asarray(gif.convert("RGB")))  # the robots moved
    assert (tmp_path / "swarm.gif").stat().st_size < 1_000_000


def test_report_plots_the_least_distance_with_the_radius_when_there_is_safety(tmp_path):
    """With [safety] the report adds the least distance between two robots against time; its curve (blue) stays
    above the radius' line (red) in the plot: the pixel rows of the curve are all above the line's."""
    from PIL import Image

    assert Proc("simulate", "crossing", "--duration", "30", "--out", tmp_path).finish()[0] == 0
    code, stdout, err = Proc("report", tmp_path).finish()
    assert code == 0, err
    assert "least_distance.png" in [os.path.basename(line) for line in stdout.split()]
    im = np.asarray(Image.open(tmp_path / "least_distance.png").convert("RGB")).astype(int)
    blue = np.nonzero((np.abs(im - [31, 119, 180]).sum(axis=2) < 30))[0]
    red = np.nonzero((np.abs(im - [214, 39, 40]).sum(axis=2) < 30))[0]
    assert len(blue) > 500 and len(red) > 100
    assert blue.max() < np.median(red)  # image rows grow downwards: the curve is above the radius


def test_report_on_a_folder_that_is_not_a_run(tmp_path):
    code, _, err = Proc("report", tmp_path).finish()
    assert code == 2
    assert err.strip() == f"error: RUN_DIR: {str(tmp_path)!r} has no trajectory.npz (expected the folder of `swarm " \
                          "simulate` or `swarm run`)"


def test_a_robot_out_of_the_team_is_drawn_grey_where_it_was_left(tmp_path):
    import tomllib

    from swarm.scenarios import builtin_text, parse_scenario_data, scenario_to_toml

    doc = tomllib.loads(builtin_text("paper-fixed"))
    doc["duration"] = 1.0
    doc["robots"][4]["active"] = [[0.0, 0.5]]
    f = tmp_path / "leave.toml"
    f.write_text(scenario_to_toml(parse_scenario_data(doc)))
    code, _, err = Proc("simulate", f, "--viewer", "save", "--out", tmp_path).finish()
    assert code == 0, err
    rows, _ = rows_and_texts(tmp_path / "recording.rrd")
    assert_each_sample_logged_once(rows, 101, team_changes=1)
    labels, colors = [], []  # (step, robot 5's) for each row that sets them: at the start and when it leaves
    for c in RrdReader(str(tmp_path / "recording.rrd")).stream().to_chunks():
        if c.entity_path in ("/world/robots", "/world/labels") and not c.is_static:  # ids beside the robots
            rb = c.to_record_batch()
            steps = rb.column("step").to_pylist()
            wanted = (("Points2D:labels", labels),) if c.entity_path == "/world/labels" else (("Points2D:colors",
                                                                                                colors),)
            for name, out in wanted:
                for col in [n for n in rb.schema.names if n.endswith(name)]:
                    out += [(k, v[4]) for k, v in zip(steps, rb.column(col).to_pylist()) if v is not None]
    assert sorted(labels) == [(0, "5"), (500, "5 (out)")]  # in until step 490, out from step 500
    (c0, c1) = [c for _, c in sorted(colors)]
    assert c0 != c1 and c1 == int.from_bytes(bytes([170, 170, 170, 255]), "big")  # grey once out


def _free_ports(n: int) -> list[int]:
    import socket

    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("0.0.0.0", 0))  # where rerun listens
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def _robots_drawn(png: bytes) -> list[int]:
    """Pixels of each of the five robots' colours in the 2D view (the left three fifths of the page, below the
    top bar): their points, heading arrows and trails."""
    import io

    from PIL import Image  # comes with matplotlib

    from agents.viewer.recording import PALETTE

    im = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    h, w, _ = im.shape
    view = im[int(0.06 * h):int(0.93 * h), :int(0.58 * w)]
    return [int((np.abs(view - c).sum(axis=2) < 40).sum()) for c in PALETTE[:5].astype(int)]


def test_the_web_viewer_shows_a_served_run_in_a_browser(tmp_path):
    """`--viewer serve --keep-serving`: the page at the printed URL loads in headless Chromium, the run's
    recording arrives and the robots are drawn (the screenshot is kept in the run folder: web-viewer.png), the
    finished run is served until Ctrl-C, which ends it with exit code 0 and no process left."""
    from browser import Browser, ensure_chromium

    exe = ensure_chromium()
    if exe is None:
        pytest.skip("the web viewer test needs Chromium (Debian: apt-get install chromium; installed here as root)")
    web, grpc = _free_ports(2)
    ns = f"t{secrets.token_hex(4)}"
    out = tmp_path / "run"
    run = Proc("run", "paper-switching", "--duration", "3", "--viewer", f"serve={web}:{grpc}", "--keep-serving",
               "--namespace", ns, "--out", out)
    try:
        line = run.wait_for_line("(until Ctrl-C)", timeout_s=120)
        url = f"http://127.0.0.1:{web}/?url=rerun%2Bhttp://127.0.0.1:{grpc}/proxy"
        assert line.strip() == f"viewer: web viewer: {url} (until Ctrl-C)"
        assert (out / "metrics.json").is_file()  # the run is over, its viewer still serves
        browser = Browser(exe, tmp_path / "chromium.log")
        try:
            browser.open(url)
            deadline, png, drawn = time.monotonic() + 120, b"", []
            while time.monotonic() < deadline:  # the viewer's wasm loads, then the recording streams in
                png = browser.screenshot()
                drawn = _robots_drawn(png)
                if min(drawn) >= 50:
                    break
                time.sleep(1.0)  # ok-sleep: polling what the page shows, bounded by the deadline
            (out / "web-viewer.png").write_bytes(png)
            assert min(drawn) >= 50, (f"robot colours in the 2D view: {drawn} pixels (see {out / 'web-viewer.png'}); "
                                      f"console: {browser.console()[-10:]}")
        finally:
            browser.close()
        os.killpg(run.p.pid, signal.SIGINT)
        code, _, err = run.finish(timeout_s=60)
    finally:
        run.kill_group()
    assert code == 0, err
    assert pids_with(ns) == []


@pytest.mark.realtime
def test_the_viewer_keeps_up_with_50_robots_and_its_memory_stays_flat(tmp_path):
    """The live observer (`swarm viewer --save`) against a stand-in swarm of 50 robots at record_interval = 10 ms,
    5,000 samples a second, for 40 s (`python -m swarm.benchmarks.viewer_load`; docs/benchmarks.md gives its
    10-minute figures): every sample is logged or counted as skipped, the recording stays under 1 MB per
    robot-minute, and the viewer's memory does not grow with the samples: its RSS rises and falls by ~4 MB every
    2 s as rerun fills and writes a chunk (steady from ~5 s), and the highest of the last 12 s is less than 6 MB
    above the highest from 8 to 20 s. A sample kept per robot and step would add ~1 MB a second, ~20 MB between
    the two; measured here over 60 s the two differed by 0.3 MB at 40 s and 2.8 MB at 60 s (rerun's own slow
    growth, ~1 MB a minute, is in docs/benchmarks.md)."""
    from swarm.benchmarks.viewer_load import feed_viewer

    r = feed_viewer(50, 40.0, tmp_path)
    assert r["exit_code"] == 0, (tmp_path / "viewer.log").read_text()
    assert r["logged"] + r["skipped"] == r["samples"] == 4001 and r["logged"] > 0, r
    assert r["mb_per_robot_minute"] <= 1.0, r
    early = max(mb for t, mb in r["memory"] if 8.0 <= t < 20.0)  # MB, every simulated second
    late = max(mb for t, mb in r["memory"] if t >= 28.0)
    assert late - early < 6.0, f"the viewer's RSS grew from {early:.1f} to {late:.1f} MB: {r['memory']}"
    rows, _ = rows_and_texts(tmp_path / "recording.rrd")
    assert rows["/world/robots"] == r["logged"] + 1


def safety_discs(path) -> tuple[int, set, set]:
    """Rows of the safety discs of a saved recording, the (step, robot index) whose disc is orange, and the
    (robot index, colour) of the others."""
    from agents.viewer.recording import DISC_ACTING

    orange = int.from_bytes(bytes([*DISC_ACTING.tolist(), 255]), "big")
    rows, acting, idle = 0, set(), set()
    for c in RrdReader(str(path)).stream().to_chunks():
        if c.entity_path == "/world/safety" and not c.is_static:
            rb = c.to_record_batch()
            rows += c.num_rows
            steps = rb.column("step").to_pylist()
            for col in [n for n in rb.schema.names if n.endswith("LineStrips2D:colors")]:
                for k, v in zip(steps, rb.column(col).to_pylist()):
                    acting |= {(k, j) for j, colour in enumerate(v or []) if colour == orange}
                    idle |= {(j, colour) for j, colour in enumerate(v or []) if colour != orange}
    return rows, acting, idle


def test_each_robot_has_a_safety_disc_that_turns_orange_while_its_filter_acts(tmp_path):
    """`swarm simulate crossing`: a disc (a ring) per robot and sample, in the robot's own colour, orange exactly
    at the samples whose step the filter changed the command of (the trajectory's own record of it)."""
    from agents.viewer.recording import PALETTE
    from swarm.scenarios import load_scenario
    from swarm.simulator import simulate

    code, _, err = Proc("simulate", "crossing", "--duration", "30", "--viewer", "save", "--out", tmp_path).finish()
    assert code == 0, err
    rows, acting, idle = safety_discs(tmp_path / "recording.rrd")
    own = {(j, int.from_bytes(bytes([*PALETTE[j].tolist(), 255]), "big")) for j in range(6)}
    assert idle == own, (idle, own)
    traj, _ = simulate(load_scenario("crossing").with_duration(30.0))
    assert rows == len(traj.t)
    want = {(int(k), int(j)) for r, k in enumerate(load_scenario("crossing").with_duration(30.0).record_steps())
            for j in np.flatnonzero(traj.filtering[r])}
    assert len(want) > 100 and acting == want


def test_adaptive_gains_are_plotted_per_robot(tmp_path):
    """`swarm simulate adaptive-rho --viewer save`: a row of rho1, rho2 for every robot at every sample."""
    code, _, err = Proc("simulate", "adaptive-rho", "--duration", "1", "--viewer", "save", "--out", tmp_path).finish()
    assert code == 0, err
    rows, _ = rows_and_texts(tmp_path / "recording.rrd")
    assert rows["/plots/rho"] == 101  # every sample, 10 ms apart, and the last step's
    values = []
    for c in RrdReader(str(tmp_path / "recording.rrd")).stream().to_chunks():
        if c.entity_path == "/plots/rho" and not c.is_static:
            rb = c.to_record_batch()
            col = [n for n in rb.schema.names if n.endswith("Scalars:scalars")][0]
            values += rb.column(col).to_pylist()
    assert all(len(v) == 10 for v in values) and values[0] == [0.1] * 10 and values[-1] != values[0]
