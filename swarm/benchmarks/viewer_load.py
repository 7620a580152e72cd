"""Benchmark: does the live viewer keep up with a large swarm, and does its memory stay flat over a long run?

    python -m swarm.benchmarks.viewer_load [--robots 50] [--seconds 600] [--out DIR]

The real observer process (`swarm viewer --save`) against a stand-in swarm, so that what is measured is the
viewer alone: this process is the router, the launcher and the topology manager (their tokens, the scenario, the
graph epochs), and it publishes every robot's sample and the reference at each record step, at real time
(record_interval = 10 ms: 50 robots are 5,000 samples a second). The samples are the robots of a generated
scenario (`swarm scenario generate`, a ring lattice) held at their pattern around a reference driving its circle.

Prints the viewer's resident memory over the run, the samples it logged and skipped, its CPU time, the
recording's size per robot-minute, and, as the baseline measured in the same run, the time `SwarmLogger` takes
to log one frame of this swarm in this process (the budget is one record interval).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from swarm.generate import generate_scenario_data
from swarm.planner import TopologyPlanner
from swarm.scenarios import Scenario, parse_scenario_data, scenario_to_toml
from swarm.wire import messages as msg
from swarm.wire.keys import Keys
from swarm.wire.transport import free_loopback_endpoint, open_router

RECORD_S = 0.01


def load_scenario_for(robots: int, seconds: float) -> Scenario:
    doc = generate_scenario_data(robots, duration_s=seconds, dt_s=RECORD_S)
    doc["record_interval"] = RECORD_S
    return parse_scenario_data(doc)


def rss_mb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def cpu_s(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except OSError:
        return None


def poses_at(scn: Scenario, step: int) -> tuple[np.ndarray, np.ndarray]:
    """(m, 3) robot poses and the reference q0 at `step`: the pattern around q0 on a circle of 10 m."""
    t = step * scn.dt
    w = 0.5
    q0 = np.array([10 * np.cos(w * t), 10 * np.sin(w * t), w * t + np.pi / 2])
    px, py = scn.offsets
    poses = np.stack([q0[0] + px, q0[1] + py, np.full(len(px), q0[2])], axis=1)
    return poses, q0


def feed_viewer(robots: int, seconds: float, out: Path, progress=None) -> dict:
    """One run of the real viewer process against the stand-in swarm; returns what was measured. A benchmark's
    run kept in one piece (over 60 lines): what is started, fed, timed and stopped reads in the order it happens."""
    scn = load_scenario_for(robots, seconds)
    keys = Keys(f"viewerload-{os.getpid()}")
    endpoint = free_loopback_endpoint()
    recording = out / "recording.rrd"
    planner = TopologyPlanner(scn)
    text = scenario_to_toml(scn)
    lock = threading.Lock()

    def on_scenario(query: zenoh.Query) -> None:
        with query:
            query.reply(keys.scenario, text)

    def on_graph(query: zenoh.Query) -> None:
        with query:
            try:
                k = max(0, int(query.parameters.get("from") or 0))
            except ValueError:
                k = 0
            with lock:
                epochs = planner.graph_epochs(k)
            query.reply(keys.topology_graph, msg.GraphEpochs([msg.GraphEpoch(*e) for e in epochs]).encode())

    alive: set[str] = set()
    cond = threading.Condition()

    def on_alive(sample: zenoh.Sample) -> None:
        with cond:
            (alive.add if sample.kind == zenoh.SampleKind.PUT else alive.discard)(str(sample.key_expr))
            cond.notify_all()

    with open_router([endpoint]) as session:
        decls = [session.declare_queryable(keys.scenario, on_scenario),
                 session.declare_queryable(keys.topology_graph, on_graph),
                 session.liveliness().declare_subscriber(keys.alive_all, on_alive, history=True),
                 session.liveliness().declare_token(keys.launcher_token(embedded_router=True)),
                 session.liveliness().declare_token(keys.alive("topology"))]
        log = open(out / "viewer.log", "wb")
        viewer = subprocess.Popen([sys.executable, "-m", "swarm", "viewer", "--connect", endpoint, "--namespace",
                                   keys.ns, "--save", str(recording)], stdout=log, stderr=subprocess.STDOUT)
        try:
            with cond:
                if not cond.wait_for(lambda: keys.alive("viewer") in alive or viewer.poll() is not None, 60):
                    raise RuntimeError("the viewer did not join within 60 s")
            if viewer.poll() is not None:
                raise RuntimeError(f"the viewer exited with code {viewer.returncode}: see {out / 'viewer.log'}")
            block = zenoh.CongestionControl.BLOCK  # as a robot's own sample publisher: none dropped under a burst
            sample_pubs = [session.declare_publisher(keys.robot_sample(rid), congestion_control=block)
                           for rid in scn.robot_ids]
            ref_pub = session.declare_publisher(keys.reference_state, congestion_control=block)
            for pub in [*sample_pubs, ref_pub]:  # a put right after a declare can be lost (the notes, A3)
                deadline = time.monotonic() + 10
                while not pub.matching_status.matching and time.monotonic() < deadline:
                    time.sleep(0.01)  # ok-sleep: zenoh has no wait on matching in Python
            t0 = time.time() + 0.2
            start = session.liveliness().declare_token(keys.start_token("realtime", t0))
            record_steps = scn.record_steps()
            memory: list[tuple[float, float]] = []
            next_memory = 0.0
            zero, rest = [0.0, 0.0], [0.0] * 7  # command and the rest of the state: the viewer does not use them
            late = 0
            for k in record_steps:
                k = int(k)
                due = t0 + k * scn.dt
                ahead = due - time.time()
                if ahead > 0:
                    time.sleep(ahead)  # ok-sleep: pacing the stand-in swarm at real time
                else:
                    late += 1
                poses, q0 = poses_at(scn, k)
                for j, pub in enumerate(sample_pubs):
                    pub.put(msg.Sample.pack(scn.robot_ids[j], k, poses[j].tolist(), zero, rest, 0, True, False))
                if k < scn.steps:
                    ref_pub.put(msg.ReferenceBatch.pack(k, [q0.tolist()], [[6.0, 0.5]], [0.0]))
                elapsed = k * scn.dt
                if elapsed >= next_memory:
                    memory.append((round(elapsed, 3), rss_mb(viewer.pid) or float("nan")))
                    next_memory += 1.0
                    if progress is not None:
                        progress(elapsed, memory[-1][1])
            wall = time.time() - t0
            cpu = cpu_s(viewer.pid)
            done = session.liveliness().declare_token(keys.alive("done"))
            code = viewer.wait(timeout=120)
            del start, done
        finally:
            if viewer.poll() is None:
                viewer.kill()
                viewer.wait()
            log.close()
        del decls
    logged, skipped = viewer_summary(recording)
    return {"robots": robots, "seconds": seconds, "samples": len(record_steps), "logged": logged,
            "skipped": skipped, "exit_code": code, "memory": memory, "viewer_cpu_s": cpu, "wall_s": wall,
            "late_steps": late, "recording_bytes": recording.stat().st_size,
            "mb_per_robot_minute": recording.stat().st_size / 1e6 / (robots * seconds / 60),
            "frame_ms": frame_time_ms(scn)}


def viewer_summary(recording: Path) -> tuple[int, int]:
    """(logged, skipped) from the viewer's closing event in its recording."""
    from rerun.chunk import RrdReader

    for c in RrdReader(str(recording)).stream().to_chunks():
        if c.entity_path != "/events" or c.is_static:
            continue
        rb = c.to_record_batch()
        col = [n for n in rb.schema.names if n.endswith("TextLog:text")][0]
        for v in rb.column(col).to_pylist():
            if v[0].startswith("viewer: logged"):
                words = v[0].split()
                return int(words[2]), int(words[5])
    raise RuntimeError(f"{recording} has no 'viewer: logged ...' event")


def frame_time_ms(scn: Scenario, frames: int = 200) -> float:
    """The baseline: one frame of this swarm logged by SwarmLogger to an in-memory recording, in this process."""
    import rerun as rr

    from agents.viewer.recording import SwarmLogger

    rec = rr.RecordingStream("swarm-bench", recording_id="frame-time")
    memory = rec.memory_recording()
    logger = SwarmLogger(rec, scn)
    logger.set_graph(0, scn.topology.graphs[0].name, scn.topology.graphs[0].edges)
    started = time.perf_counter()
    for k in range(frames):
        poses, q0 = poses_at(scn, k)
        logger.frame(k, poses, q0)
    rec.flush()
    took = time.perf_counter() - started
    memory.drain_as_bytes()
    return took / frames * 1e3


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", type=int, default=50)
    p.add_argument("--seconds", type=float, default=600.0)
    p.add_argument("--out", type=Path, default=None, help="keep the recording and the viewer's log here")
    a = p.parse_args(argv)

    def progress(t: float, mb: float) -> None:
        if int(t) % 60 == 0:
            print(f"  t = {t:5.0f} s: viewer RSS {mb:.1f} MB", flush=True)

    # the RSS saw-tooths (~15 MB for 50 robots) as rerun fills a chunk and writes it: compare highs, not readings

    with tempfile.TemporaryDirectory() as d:
        out = a.out or Path(d)
        out.mkdir(parents=True, exist_ok=True)
        print(f"viewer against {a.robots} robots at record_interval {RECORD_S * 1e3:g} ms for {a.seconds:g} s "
              f"({a.robots / RECORD_S:,.0f} samples/s)", flush=True)
        r = feed_viewer(a.robots, a.seconds, out, progress)
    print(f"  samples {r['samples']}: logged {r['logged']}, skipped {r['skipped']} (viewer exit code "
          f"{r['exit_code']}; {r['late_steps']} record steps published late by this process)")
    minutes: dict[int, float] = {}
    for t, mb in r["memory"]:
        minutes[int(t // 60)] = max(minutes.get(int(t // 60), 0.0), mb)
    print("  viewer RSS, highest in each minute: " + ", ".join(f"{mb:.0f}" for mb in minutes.values()) + " MB")
    print(f"  viewer CPU: {r['viewer_cpu_s']:.1f} s in {r['wall_s']:.1f} s "
          f"({r['viewer_cpu_s'] / r['wall_s']:.2f} of a core)")
    print(f"  recording: {r['recording_bytes'] / 1e6:.1f} MB, {r['mb_per_robot_minute']:.2f} MB per robot-minute")
    print(f"  baseline, same run: SwarmLogger logs one frame of {a.robots} robots in {r['frame_ms']:.2f} ms here "
          f"(budget {RECORD_S * 1e3:g} ms)")


if __name__ == "__main__":
    main()
