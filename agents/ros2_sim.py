"""`swarm ros2-sim`: a simulated ROS 2 differential-drive robot on rmw_zenoh, for runs without hardware.

It does what a TurtleBot's driver does on the robot's own network: subscribes to `<namespace>/cmd_vel`
(`geometry_msgs/msg/Twist`), saturates the command to its limits like the motors would, integrates the unicycle
exactly along the arc at `rate` Hz, and publishes `<namespace>/odom` (`nav_msgs/msg/Odometry`, starting at its
own origin, frame `odom`, child `base_footprint`). With `pose_topic` it also publishes its true world pose as a
`geometry_msgs/msg/PoseStamped` (what a motion-capture system would). A command older than `command_timeout_s`
is dropped and the robot stops, as robot bases do when their driver stops hearing from the controller.

It is not a swarm process: it knows nothing of the run, only its ROS 2 topics, so it can stand beside real robots.
"""

from __future__ import annotations

import math
import sys
import threading
import time

from swarm.law import ScalarOps, unicycle_step
from swarm.wire import ros2


class SimulatedRobot:
    def __init__(self, session, *, namespace: str, domain: int, initial: tuple[float, float, float], rate_hz: float,
                 v_max: float, omega_max: float, command_timeout_s: float, pose_topic: str | None = None):
        from agents.robot.ros_node import RosNode

        self.x, self.y, self.theta = initial  # the true pose, in the world frame
        self.x0, self.y0, self.theta0 = initial  # where odometry starts
        self.period = 1.0 / rate_hz
        self.v_max, self.omega_max = v_max, omega_max
        self.command_timeout_s = command_timeout_s
        self.lock = threading.Lock()
        self.command = (0.0, 0.0)
        self.command_at = -math.inf
        self.commands = 0
        self.node = RosNode(session, namespace=namespace, name="swarm_ros2_sim", domain=domain)
        self.odom = self.node.publisher("odom", ros2.ODOMETRY)
        self.pose = self.node.publisher(pose_topic, ros2.POSE_STAMPED) if pose_topic else None
        self.cmd_key = self.node.subscribe("cmd_vel", ros2.TWIST, self._on_twist)

    def _on_twist(self, payload: bytes) -> None:
        try:
            v, w = ros2.decode_twist(payload)
        except ros2.RosWireError:
            return
        if not (math.isfinite(v) and math.isfinite(w)):
            v = w = 0.0
        with self.lock:
            self.command = (ScalarOps.clip(v, -self.v_max, self.v_max), ScalarOps.clip(w, -self.omega_max, self.omega_max))
            self.command_at = time.monotonic()
            self.commands += 1

    def step(self, dt: float) -> tuple[float, float]:
        """Drive for dt with the current command (zero if it timed out); returns the command used."""
        with self.lock:
            v, w = self.command
            if self.command_timeout_s > 0 and time.monotonic() - self.command_at > self.command_timeout_s:
                v = w = 0.0
        self.x, self.y, self.theta = unicycle_step(self.x, self.y, self.theta, v, w, dt, ScalarOps)
        return v, w

    def publish(self, v: float, w: float) -> None:
        """Odometry from the robot's own origin (and the world pose, if asked)."""
        stamp = time.time_ns()
        c, s = math.cos(self.theta0), math.sin(self.theta0)
        dx, dy = self.x - self.x0, self.y - self.y0
        self.odom.put(ros2.encode_odometry(stamp, c * dx + s * dy, -s * dx + c * dy, self.theta - self.theta0, v, w))
        if self.pose is not None:
            self.pose.put(ros2.encode_pose_stamped(stamp, self.x, self.y, self.theta))

    def run(self, stop: threading.Event, duration_s: float | None = None) -> None:
        started = last = time.monotonic()
        v = w = 0.0
        k = 0
        while not stop.is_set():
            self.publish(v, w)
            k += 1
            wake = started + k * self.period
            now = time.monotonic()
            if wake > now:
                stop.wait(wake - now)
            now = time.monotonic()
            v, w = self.step(now - last)
            last = now
            if duration_s is not None and now - started >= duration_s:
                break

    def close(self) -> None:
        self.node.close()


def run_ros2_sim(*, endpoint: str, zenoh_config: str | None, namespace: str, domain: int,
                 initial: tuple[float, float, float], rate_hz: float, v_max: float, omega_max: float,
                 command_timeout_s: float, pose_topic: str | None, duration_s: float | None) -> None:
    from swarm.wire.transport import open_client

    with open_client(endpoint, config_file=zenoh_config) as session:
        robot = SimulatedRobot(session, namespace=namespace, domain=domain, initial=initial, rate_hz=rate_hz,
                               v_max=v_max, omega_max=omega_max, command_timeout_s=command_timeout_s,
                               pose_topic=pose_topic)
        print(f"swarm ros2-sim: {namespace} on {endpoint}: odometry on {robot.odom.key}, commands on "
              f"{robot.cmd_key}", file=sys.stderr, flush=True)
        try:
            robot.run(threading.Event(), duration_s)
        finally:
            robot.close()
