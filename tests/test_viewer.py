"""The rerun viewer (an observer), run folders and `swarm report`."""

from __future__ import annotations

import json
import os
import secrets
import signal
import struct

import numpy as np
import pytest
from rerun.chunk import RrdReader

from procs import Proc, pids_with
from test_distributed import assert_same_trajectory


def rows_and_texts(path):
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
    for rid in range(1, 6):
        assert rows[f"/world/robots/r{rid}"] == logged
        assert rows[f"/world/robots/r{rid}/heading"] == logged
        assert rows[f"/plots/heading/r{rid}"] >= logged - 1  # the last sample (step N) has no reference step
    assert rows["/world/graph"] == logged and rows["/world/trails"] == logged
    assert rows["/world/reference"] >= logged - 1 and rows["/world/pattern"] >= logged - 1
    for series in ("centroid_x/centroid", "centroid_x/x0", "centroid_y/centroid", "centroid_y/y0",
                   "errors/centroid", "errors/heading", "errors/formation"):
        assert rows[f"/plots/{series}"] >= logged - 1, series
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
    assert rows["/world/robots/r3"] == 101 and rows["/world/reference"] == 101 and rows["/plots/errors/formation"] == 101
    assert "topology: graph 'fig2' from step 0 (t = 0 s)" in texts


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
    assert [os.path.basename(line) for line in stdout.split()] == names
    for name in names:
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
        assert struct.unpack(">II", data[16:24]) == (640, 480)


def test_report_on_a_folder_that_is_not_a_run(tmp_path):
    code, _, err = Proc("report", tmp_path).finish()
    assert code == 2
    assert err.strip() == f"error: RUN_DIR: {str(tmp_path)!r} has no trajectory.npz (expected the folder of `swarm " \
                          "simulate` or `swarm run`)"


def test_a_robot_out_of_the_team_is_drawn_grey_where_it_was_left(tmp_path):
    import tomllib

    from swarm.scenario import builtin_text, parse_scenario_data, scenario_to_toml

    doc = tomllib.loads(builtin_text("paper-fixed"))
    doc["duration"] = 1.0
    doc["robots"][4]["active"] = [[0.0, 0.5]]
    f = tmp_path / "leave.toml"
    f.write_text(scenario_to_toml(parse_scenario_data(doc)))
    code, _, err = Proc("simulate", f, "--viewer", "save", "--out", tmp_path).finish()
    assert code == 0, err
    labels, colors = [], []
    for c in RrdReader(str(tmp_path / "recording.rrd")).stream().to_chunks():
        if c.entity_path == "/world/robots/r5" and not c.is_static:
            rb = c.to_record_batch()
            labels += [v[0] for v in rb.column([n for n in rb.schema.names if n.endswith("Points2D:labels")][0]).to_pylist()]
            colors += [v[0] for v in rb.column([n for n in rb.schema.names if n.endswith("Points2D:colors")][0]).to_pylist()]
    assert labels.count("5") == 50 and labels.count("5 (out)") == 51  # steps 0-490 in, 500-1000 out
    assert len(set(colors[labels.index("5 (out)"):])) == 1 and colors[0] != colors[-1]  # grey once out
