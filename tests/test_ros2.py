"""ROS 2 robots over rmw_zenoh: the wire format against the specification, `swarm ros2-sim`, and realtime runs
that drive simulated ROS 2 robots (all of them, or some beside simulated ones), stop them, and refuse lockstep.

The expected keys, tokens and bytes are written out here from rmw_zenoh's docs/design.md and sources
(liveliness_utils.cpp, attachment_helpers.cpp), the CDR rules and the published RIHS01 type hashes, not taken
from the project's own encoder.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import struct
import threading

import numpy as np
import pytest
import zenoh
from procs import Proc, start_router, wait_until

from swarm.safety import discretisation_bound
from swarm.scenarios import load_scenario
from swarm.wire import ros2
from swarm.wire.transport import free_loopback_endpoint, open_client

TWIST_HASH = "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"  # geometry_msgs/msg/Twist
ODOMETRY_HASH = "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"  # nav_msgs/msg/Odometry
POSE_STAMPED_HASH = "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
STRING = ros2.MessageType("std_msgs/msg/String",
                          "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18")


# ---- the wire format, against the specification -----------------------------------------------------------


def test_type_names_and_hashes_are_the_published_ones():
    assert (ros2.TWIST.dds_name, ros2.TWIST.type_hash) == ("geometry_msgs::msg::dds_::Twist_", TWIST_HASH)
    assert (ros2.ODOMETRY.dds_name, ros2.ODOMETRY.type_hash) == ("nav_msgs::msg::dds_::Odometry_", ODOMETRY_HASH)
    assert (ros2.POSE_STAMPED.dds_name, ros2.POSE_STAMPED.type_hash) == ("geometry_msgs::msg::dds_::PoseStamped_",
                                                                         POSE_STAMPED_HASH)


def test_data_keys():
    assert ros2.data_key(0, ros2.qualified("/robot1", "cmd_vel"), ros2.TWIST) == \
        "0/robot1/cmd_vel/geometry_msgs::msg::dds_::Twist_/" + TWIST_HASH
    assert ros2.data_key(7, ros2.qualified("/", "chatter"), STRING) == \
        "7/chatter/std_msgs::msg::dds_::String_/" + STRING.type_hash
    assert ros2.qualified("/robot1", "/mocap/robot1/pose") == "/mocap/robot1/pose"  # absolute names stay


def test_liveliness_tokens_are_design_md_examples():
    """The two tokens design.md gives verbatim: a node in the root namespace, and a publisher of depth 7."""
    assert ros2.node_token(0, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "/", "listener") == \
        "@ros2_lv/0/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
    assert ros2.endpoint_token("MP", 0, "8b20917502ee955ac4476e0266340d5c", 0, 10, "/", "talker", "/chatter", STRING,
                               qos="::,7:,:,:,,") == \
        ("@ros2_lv/0/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
         "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,")
    # a namespaced robot: every / of a name becomes %
    assert ros2.endpoint_token("MS", 0, "ab", 0, 2, "/robot1", "swarm_robot_1", "/robot1/odom", ros2.ODOMETRY) == \
        f"@ros2_lv/0/ab/0/2/MS/%/%robot1/swarm_robot_1/%robot1%odom/nav_msgs::msg::dds_::Odometry_/{ODOMETRY_HASH}/::,10:,:,:,,"


def test_the_attachment_is_33_bytes_of_zenoh_ext_serialization():
    gid = bytes(range(16))
    want = bytes.fromhex("0100000000000000" "00ca9a3b00000000" "10" "000102030405060708090a0b0c0d0e0f")
    assert ros2.encode_attachment(1, 1_000_000_000, gid) == want
    from zenoh.ext import Int64, z_serialize  # zenoh's own serializer agrees (the spec: arrays are sequences)
    assert z_serialize((Int64(1), Int64(1_000_000_000), gid)).to_bytes() == want
    assert ros2.decode_attachment(want) == (1, 1_000_000_000, gid)
    with pytest.raises(ros2.RosWireError, match="attachment: expected 33 bytes"):
        ros2.decode_attachment(want[:-1])


def test_twist_bytes():
    """Encapsulation 00 01 00 00 (little-endian CDR), then linear xyz and angular xyz as float64: 52 bytes."""
    payload = ros2.encode_twist(0.5, -1.25)
    want = bytes.fromhex("00010000" "000000000000e03f" + "0000000000000000" * 4 + "000000000000f4bf")
    assert payload == want and len(payload) == 52
    assert ros2.decode_twist(want) == (0.5, -1.25)


def test_odometry_layout_alignment_and_big_endian():
    """Header (int32 sec, uint32 nanosec, string frame_id), string child_frame_id, then float64s aligned to 8 from
    the end of the encapsulation: 'odom' ends at 17, pad to 20; 'base_footprint' ends at 39, pad to 40."""
    yaw = 0.75
    payload = ros2.encode_odometry(1_000_000_002, 1.5, -2.0, yaw, 0.1, 0.2)
    head = bytes.fromhex("00010000" "01000000" "02000000" "05000000") + b"odom\0" + b"\0" * 3 + \
        bytes.fromhex("0f000000") + b"base_footprint\0" + b"\0"
    assert payload.startswith(head) and len(head) == 44
    body = struct.unpack_from("<7d", payload, 44)
    assert body == (1.5, -2.0, 0.0, 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    assert len(payload) == 4 + 40 + 8 * (7 + 36 + 6 + 36)
    assert struct.unpack_from("<6d", payload, 44 + 8 * 43) == (0.1, 0.0, 0.0, 0.0, 0.0, 0.2)  # twist.twist
    p = ros2.decode_odometry(payload)
    assert (p.stamp_ns, p.x, p.y) == (1_000_000_002, 1.5, -2.0) and abs(p.yaw - yaw) < 1e-15
    # the same message from a big-endian host decodes to the same pose
    be = bytearray(b"\x00\x00\x00\x00") + struct.pack(">iI", 1, 2) + struct.pack(">I", 5) + b"odom\0\0\0\0" + \
        struct.pack(">I", 15) + b"base_footprint\0" + b"\0" + struct.pack(">7d", 1.5, -2.0, 0, 0, 0, 0, 1)
    be += b"\0" * (8 * (36 + 6 + 36))
    assert ros2.decode_odometry(bytes(be)) == ros2.Pose2D(1_000_000_002, 1.5, -2.0, 0.0)


def test_pose_stamped_and_bad_payloads():
    payload = ros2.encode_pose_stamped(5, 1.0, 2.0, -3.0)
    assert payload[16:22] == b"world\0" and len(payload) == 4 + 24 + 56
    p = ros2.decode_pose_stamped(payload)
    assert (p.x, p.y) == (1.0, 2.0) and abs(p.yaw + 3.0) < 1e-12
    with pytest.raises(ros2.RosWireError, match=r"Odometry: not a CDR payload \(encapsulation 7b22, expected"):
        ros2.decode_odometry(b'{"')
    with pytest.raises(ros2.RosWireError, match=r"Twist: payload too short \(20 bytes\)"):
        ros2.decode_twist(ros2.encode_twist(1.0, 1.0)[:20])


@pytest.mark.parametrize("bad", ["robot1", "/robot 1", "/1robot", "/robot1/", "//r"])
def test_bad_namespaces_are_named(bad):
    with pytest.raises(ros2.RosWireError, match=f"{bad!r} is not a ROS 2 namespace"):
        ros2.check_namespace(bad)


# ---- swarm ros2-sim on its own ------------------------------------------------------------------------------


class Tap:
    """A plain zenoh client of the router that records what goes over the robots' ROS 2 keys."""

    def __init__(self, endpoint: str):
        self.session = open_client(endpoint)
        self.lock = threading.Lock()
        self.twists: dict[str, list[tuple[float, float]]] = {}
        self.attachments: dict[str, list[bytes]] = {}
        self.odometry: dict[str, list[ros2.Pose2D]] = {}
        self.tokens: set[str] = set()
        self.subs = [
            self.session.declare_subscriber(f"0/*/cmd_vel/{ros2.TWIST.dds_name}/{TWIST_HASH}", self._on_twist),
            self.session.declare_subscriber(f"0/*/odom/{ros2.ODOMETRY.dds_name}/{ODOMETRY_HASH}", self._on_odom),
            self.session.liveliness().declare_subscriber("@ros2_lv/0/**", self._on_token, history=True),
        ]

    def _on_twist(self, sample: zenoh.Sample) -> None:
        ns = str(sample.key_expr).split("/")[1]
        with self.lock:
            self.twists.setdefault(ns, []).append(ros2.decode_twist(sample.payload.to_bytes()))
            self.attachments.setdefault(ns, []).append(sample.attachment.to_bytes())

    def _on_odom(self, sample: zenoh.Sample) -> None:
        ns = str(sample.key_expr).split("/")[1]
        with self.lock:
            self.odometry.setdefault(ns, []).append(ros2.decode_odometry(sample.payload.to_bytes()))

    def _on_token(self, sample: zenoh.Sample) -> None:
        with self.lock:
            (self.tokens.add if sample.kind == zenoh.SampleKind.PUT else self.tokens.discard)(str(sample.key_expr))

    def put_twist(self, ns: str, v: float, w: float, seq: int) -> None:
        self.session.put(ros2.data_key(0, f"/{ns}/cmd_vel", ros2.TWIST), ros2.encode_twist(v, w),
                         attachment=ros2.encode_attachment(seq, 0, bytes(16)))

    def close(self) -> None:
        self.session.close()


@pytest.fixture
def router():
    r = start_router(free_loopback_endpoint())
    yield r
    r.kill_group()
    r.finish()


@pytest.fixture
def tap(router):
    """A Tap of the router, closed however the test ends (a zenoh session left open hangs pytest's exit)."""
    t = Tap(router.endpoint)
    yield t
    t.close()


def test_ros2_sim_publishes_odometry_follows_twists_within_limits_and_stops_on_timeout(router, tap):
    sim = Proc("ros2-sim", "--connect", router.endpoint, "--ros-namespace", "/robot7", "--initial", "1,2,1.5707963",
               "--v-max", "0.2", "--command-timeout", "0.3")
    try:
        sim.wait_for_line("swarm ros2-sim: /robot7", 30)
        wait_until(lambda: len(tap.odometry.get("robot7", [])) > 5, 30, "odometry from ros2-sim")
        # the graph shows its node, its odometry publisher and its cmd_vel subscription
        kinds = {t.split("/")[5]: t for t in tap.tokens if "/%robot7/swarm_ros2_sim" in t}
        assert set(kinds) == {"NN", "MP", "MS"}, tap.tokens
        assert kinds["MP"].endswith(f"/%robot7%odom/nav_msgs::msg::dds_::Odometry_/{ODOMETRY_HASH}/::,10:,:,:,,")
        assert "/%robot7%cmd_vel/geometry_msgs::msg::dds_::Twist_/" in kinds["MS"]
        # drive at 1 m/s (above its 0.2 limit) for ~1 s: odometry is in its own frame, so it moves along +x
        seq = 0
        start = tap.odometry["robot7"][-1]
        for _ in range(20):
            seq += 1
            tap.put_twist("robot7", 1.0, 0.0, seq)
            wait_until(lambda n=len(tap.odometry["robot7"]): len(tap.odometry["robot7"]) >= n + 2, 10, "odometry")
        moved = tap.odometry["robot7"][-1]
        dt = (moved.stamp_ns - start.stamp_ns) / 1e9
        assert moved.x - start.x > 0.05 and abs(moved.y - start.y) < 1e-9
        assert 0.15 < (moved.x - start.x) / dt <= 0.2 * 1.01  # saturated at --v-max (stamps: another clock)
        # no more commands: it stops after the timeout (0.3 s)
        x_after = wait_until(lambda: (o := tap.odometry["robot7"][-12:]) and len({p.x for p in o}) == 1 and o[-1].x,
                             10, "the robot to stand still after the command timeout")
        assert x_after > moved.x - 1e-9
    finally:
        sim.kill_group()
        sim.finish()


# ---- runs that drive ROS 2 robots ----------------------------------------------------------------------------

TURTLEBOT_START = ["-1.0,-2.6,0.3", "-0.5,-2.3,1.2", "0.0,-2.7,-0.4", "0.5,-2.3,2.0", "1.0,-2.6,0.8"]  # its initial


def start_sims(endpoint: str, ids, *extra) -> dict[int, Proc]:
    sims = {rid: Proc("ros2-sim", "--connect", endpoint, "--ros-namespace", f"/robot{rid}",
                      f"--initial={TURTLEBOT_START[rid - 1]}", *[e.replace("{id}", str(rid)) for e in extra])
            for rid in ids}
    for rid, p in sims.items():
        p.wait_for_line(f"swarm ros2-sim: /robot{rid}", 30)
    return sims


def stop_all(*procs) -> None:
    for p in procs:
        p.kill_group()
        p.finish()


def metrics_of(stdout: str) -> dict:
    return json.loads(stdout.strip().splitlines()[-1])


def assert_stopped_at_the_end(tap: Tap, namespaces, run_dir=None, err: str = "") -> None:
    """Every robot was driven (many Twists, each with its 33-byte attachment, sequence numbers 1, 2, ...) and
    the last Twist it got was zero. On failure it shows what the run and the robot's process said."""
    with tap.lock:
        for ns in namespaces:
            twists, atts = tap.twists.get(ns, []), tap.attachments.get(ns, [])
            assert len(twists) > 100, (ns, len(twists))
            log = run_dir / "logs" / f"robot-{ns.removeprefix('robot')}.log" if run_dir is not None else None
            said = log.read_text()[-3000:] if log is not None and log.is_file() else ""
            assert twists[-1] == (0.0, 0.0), (ns, twists[-3:], err[-3000:], said)
            seqs = [ros2.decode_attachment(a)[0] for a in atts]
            assert seqs == list(range(1, len(seqs) + 1)), ns


@pytest.mark.realtime
def test_turtlebot_on_ros2_sim_robots_converges_in_realtime(router, tap, tmp_path):
    """Five `swarm ros2-sim` TurtleBots driven by five robot processes over rmw_zenoh keys: the errors, computed
    from the poses the robots report (their odometry), come down as in `swarm simulate` (50 s: 0.024 m centroid,
    0.020 m formation), and every robot gets a zero Twist at the end. The scenario without its [safety] (with it,
    settling takes 70 s; the filter on ROS 2 robots is the mixed-plants test's)."""
    from swarm.scenarios import scenario_to_toml

    free = tmp_path / "turtlebot-free.toml"
    free.write_text(scenario_to_toml(dataclasses.replace(load_scenario("turtlebot"), safety=None)))
    sims = start_sims(router.endpoint, range(1, 6))
    run = Proc("run", free, "--mode", "realtime", "--plant", "ros2", "--connect", router.endpoint,
               "--duration", "50", "--viewer", "none", "--out", tmp_path / "run", "--json")
    try:
        # while it runs, the ROS 2 graph shows each robot process's node with its cmd_vel publisher and odom
        # subscription (what `ros2 node list` and `ros2 topic list` read)
        def graph():
            with tap.lock:
                return {(t.split("/")[7], t.split("/")[5]) for t in tap.tokens if "/swarm_robot_" in t}
        want = {(f"%robot{r}", kind) for r in range(1, 6) for kind in ("NN", "MP", "MS")}
        wait_until(lambda: graph() == want, 60, "the robot processes' ROS 2 nodes")
        code, out, err = run.finish(180)
        assert code == 0, err
    finally:
        run.kill_group()
        stop_all(*sims.values())
    m = metrics_of(out)
    assert m["plants"] == {str(r): "ros2" for r in range(1, 6)}
    assert m["final"]["centroid_error"] < 0.06 and m["final"]["formation_error"] < 0.06, m["final"]
    assert m["final"]["heading_error"] < 0.01
    traj = np.load(tmp_path / "run" / "trajectory.npz")
    assert np.hypot(traj["x"][0] - traj["x"][-1], traj["y"][0] - traj["y"][-1]).min() > 1.0  # they drove there
    assert sum(m["stale_pose_steps"].values()) < 0.01 * 5 * 2500
    assert_stopped_at_the_end(tap, [f"robot{r}" for r in range(1, 6)])
    wait_until(lambda: not graph(), 30, "the robot processes' ROS 2 nodes to leave the graph")


@pytest.mark.realtime
def test_mixed_plants_and_a_stale_pose_stops_the_robot_until_it_is_back(router, tap, tmp_path):
    """Robots 2 and 4 are ROS 2 robots located by a (simulated) motion-capture system, the others simulate
    themselves. Robot 2's pose source is frozen (SIGSTOP) mid-run: its process sends zero Twists and says so,
    and resumes when the pose comes back."""
    sims = start_sims(router.endpoint, (2, 4), "--pose-topic", "/mocap/robot{id}/pose")
    run = Proc("run", "turtlebot", "--mode", "realtime", "--plant", "ros2:2,4", "--pose-topic-template",
               "/mocap/robot{id}/pose", "--connect", router.endpoint, "--duration", "14", "--viewer", "none",
               "--out", tmp_path, "--json")
    try:
        wait_until(lambda: len(tap.twists.get("robot2", [])) > 50, 60, "commands to robot 2")
        os.kill(sims[2].p.pid, signal.SIGSTOP)
        try:
            line = run.wait_for_line("robot 2 at t = ", 30)
            assert "pose on 0/mocap/robot2/pose/geometry_msgs::msg::dds_::PoseStamped_/" in line
            assert "(> 5 control periods of 0.02 s): robot stopped until it comes back" in line
            n = len(tap.twists["robot2"])
            wait_until(lambda: len(tap.twists["robot2"]) > n + 10, 10, "commands while the pose is stale")
            assert set(tap.twists["robot2"][n:n + 10]) == {(0.0, 0.0)}
        finally:
            os.kill(sims[2].p.pid, signal.SIGCONT)
        assert "resumed" in run.wait_for_line("robot 2 at t = ", 30)
        code, out, err = run.finish(120)
        assert code == 0, err
    finally:
        run.kill_group()
        stop_all(*sims.values())
    m = metrics_of(out)
    assert m["plants"] == {"1": "sim", "2": "ros2", "3": "sim", "4": "ros2", "5": "sim"}
    assert m["stale_pose_steps"]["2"] >= 10 and set(m["stale_pose_steps"]) == {"2", "4"}
    # every robot filtered its command against the others' poses (the ROS 2 ones' from motion capture): robots 1
    # and 4, which pass 0.040 m apart unfiltered, stayed the radius apart, less the discretisation bound and
    # what the age of the poses sensed adds (docs/safety.md)
    safe, scn = m["safety"], load_scenario("turtlebot")
    slack = discretisation_bound(scn.safety, 0.22, 2.84, scn.dt) + 2 * 0.22 * safe["max_pose_age_ms"] * 1e-3
    assert safe["min_distance"] >= scn.safety.radius - slack, safe
    assert safe["filter_active_steps"]["4"] > 0 and safe["max_pose_age_ms"] <= 500.0, safe
    assert [e["robot"] for e in m["plant_events"]][:2] == [2, 2]
    assert set(tap.twists) == {"robot2", "robot4"}  # the simulated robots have no ROS 2 topics
    assert_stopped_at_the_end(tap, ["robot2", "robot4"])
    # the run came on as simulate's would: the errors at the end are those of the same scenario simulated, to
    # within what a real-time run and a 0.1-0.5 s stop of one robot change. At 14 s the team is mid-transient with
    # the filter acting on every robot, so when it acts shifts the errors: simulate ends at 1.283 m / 0.172 rad /
    # 0.999 m; ten runs of this test ended 1.121-1.288 m / 0.136-0.193 rad / 0.888-1.02 m (the widest spreads in
    # the full suite; 2026-12-18, 2-core VM). A robot that stayed stopped would be ~0.5 m off in centroid alone.
    sim = Proc("simulate", "turtlebot", "--duration", "14", "--json")
    code, sout, _ = sim.finish()
    assert code == 0
    within = {"centroid_error": 0.3, "heading_error": 0.15, "formation_error": 0.3}  # m, rad, m
    for k, v in metrics_of(sout)["final"].items():
        assert abs(m["final"][k] - v) < within[k], (k, m["final"][k], v)


@pytest.mark.realtime
def test_an_interrupted_run_stops_its_ros2_robots(router, tap, tmp_path):
    sims = start_sims(router.endpoint, (1,))
    run = Proc("run", "turtlebot", "--mode", "realtime", "--plant", "ros2:1", "--connect", router.endpoint,
               "--viewer", "none", "--out", tmp_path)
    try:
        wait_until(lambda: len(tap.twists.get("robot1", [])) > 150, 60, "commands to robot 1")
        assert tap.twists["robot1"][-1] != (0.0, 0.0)  # it is being driven
        os.killpg(run.p.pid, signal.SIGINT)
        code, _, err = run.finish(60)
        assert code == 130 and "interrupted; every process of the run was stopped" in err
    finally:
        run.kill_group()
        stop_all(*sims.values())
    assert_stopped_at_the_end(tap, ["robot1"], tmp_path, err)


def test_lockstep_with_ros2_robots_is_refused():
    code, _, err = Proc("run", "turtlebot", "--plant", "ros2").finish()
    assert code == 2 and err.strip() == ("error: --plant ros2: a ROS 2 robot runs in real time and cannot wait for "
                                         "lockstep between steps (add --mode realtime)")
    code, _, err = Proc("run", "turtlebot", "--plant", "ros2:1,x", "--mode", "realtime").finish()
    assert code == 2 and "error: --plant: 'ros2:1,x': expected ros2:IDS" in err
    code, _, err = Proc("agent", "--robot-id", "1", "--ros-namespace", "/r1").finish()
    assert code == 2 and "--ros-namespace: only with --plant ros2" in err


def test_limits_give_the_same_trajectory_in_lockstep_and_simulate(tmp_path):
    """The turtlebot scenario saturates its commands from the first step: lockstep still equals simulate."""
    for args in (["simulate"], ["run", "--viewer", "none"]):
        code, _, err = Proc(*args, "turtlebot", "--duration", "6", "--out", tmp_path / args[0]).finish()
        assert code == 0, err
    a, b = (np.load(tmp_path / d / "trajectory.npz") for d in ("simulate", "run"))
    for key in ("x", "y", "theta"):
        assert np.abs(a[key] - b[key]).max() <= 1e-9, key
    speed = np.hypot(np.diff(a["x"], axis=0), np.diff(a["y"], axis=0)) / 0.1
    assert speed.max() > 0.2  # the limits were in play
