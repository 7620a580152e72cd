"""What a robot process drives: its own simulated unicycle (`sim`), or a ROS 2 robot over rmw_zenoh (`ros2`).

The law is the same for both (`swarm.law.law_step_one`, with the scenario's actuator limits). A plant only says
where the robot is before each step (`measure`) and takes the law's command after it (`command`):

* `SimPlant`: the law's own integration of the unicycle is the robot (today's behaviour, bit for bit).
* `RosPlant`: the pose comes from the newest `nav_msgs/msg/Odometry` on `odom` (or a world-frame
  `geometry_msgs/msg/PoseStamped`, `--pose-topic`), and the command goes out as a `geometry_msgs/msg/Twist` on
  `cmd_vel` (linear.x = v, angular.z = omega).

Frames. Odometry starts at the robot's own origin, wherever it was switched on. The plant places the odometry
frame at the robot's scenario `initial` pose (x_i, y_i, theta_i): an odometry pose (x_o, y_o, yaw_o) is the world
pose  x = x_i + cos(theta_i) x_o - sin(theta_i) y_o,  y = y_i + sin(theta_i) x_o + cos(theta_i) y_o,
theta = theta_i + yaw_o. So a robot must be put down at its scenario pose, facing its scenario heading, before its
driver starts. A world-frame pose (motion capture) is used as it is. Headings are unwrapped against the previous
one: the law compares theta with an estimate that ramps with theta0 = omega0 t and never wraps.

Safety. The robot is sent a zero Twist when the run ends, is aborted or interrupted and when the process is
stopped (`stop`, called from the skeleton's close), and at every step while its pose is older than
STALE_PERIODS control periods; the plant reports that (and when the pose is back) as a robot event. The age is
how long ago this process received the pose, on its own clock: robots' clocks need not agree with it.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from agents.defaults import STALE_PERIODS
from swarm.law import THETA, X, Y


@dataclass(frozen=True)
class PlantSpec:
    """How a robot process drives its robot (from `swarm agent --plant ...`)."""

    kind: str = "sim"  # "sim" or "ros2"
    namespace: str = "/"  # ROS 2 namespace of the robot (its topics are <namespace>/odom, <namespace>/cmd_vel)
    domain: int = 0  # ROS_DOMAIN_ID
    pose_topic: str | None = None  # a world-frame PoseStamped topic instead of odometry


class SimPlant:
    """The law integrates the unicycle: the state's pose rows are the robot."""

    kind = "sim"
    stale_steps = 0
    dropped = 0

    def wait_ready(self, timeout_s: float) -> None:
        pass

    def measure(self, state: list[float], step: int) -> bool:
        return True

    def command(self, v: float, omega: float) -> None:
        pass

    def hold(self) -> None:
        pass

    def stop(self) -> None:
        pass

    def close(self) -> None:
        pass


class RosPlant:
    """A ROS 2 robot: poses in from odometry (or a world pose), Twists out."""

    kind = "ros2"

    def __init__(self, session, spec: PlantSpec, *, robot_id: int, initial: tuple[float, float, float], dt: float,
                 say: Callable[[int, str], None]):
        from agents.robot.ros_node import RosNode
        from swarm.wire import ros2  # here, not at the top: a simulated robot's process stays under 50 MB

        self.ros2 = ros2
        self.zero_twist = ros2.encode_twist(0.0, 0.0)
        self.spec, self.dt, self.say = spec, dt, say
        self.xi, self.yi, self.thi = initial
        self.stale_s = STALE_PERIODS * dt
        self.node = RosNode(session, namespace=spec.namespace, name=f"swarm_robot_{robot_id}", domain=spec.domain)
        self.cmd = self.node.publisher("cmd_vel", ros2.TWIST)
        self.cond = threading.Condition()
        self.latest: tuple[float, float, float, float] | None = None  # (received, x, y, yaw) in the world frame
        self.dropped = 0
        if spec.pose_topic is None:  # odometry, in the frame placed at the robot's scenario pose
            c, s = math.cos(self.thi), math.sin(self.thi)
            self._decode = ros2.decode_odometry
            self._to_world = lambda p: (self.xi + c * p.x - s * p.y, self.yi + s * p.x + c * p.y, self.thi + p.yaw)
            self.source = self.node.subscribe("odom", ros2.ODOMETRY, self._on_pose)
        else:  # a world-frame pose, as it is
            self._decode = ros2.decode_pose_stamped
            self._to_world = lambda p: (p.x, p.y, p.yaw)
            self.source = self.node.subscribe(spec.pose_topic, ros2.POSE_STAMPED, self._on_pose)
        self.stale_since: float | None = None
        self.stale_steps = 0
        self.stopped = False

    # ---- poses in (the subscriber's callback thread) ---------------------------------------------------------
    def _on_pose(self, payload: bytes) -> None:
        """Keep the newest pose, in the world frame, with when it came; a malformed one is counted and dropped."""
        try:
            x, y, yaw = self._to_world(self._decode(payload))
        except self.ros2.RosWireError:
            self.dropped += 1
            return
        with self.cond:
            self.latest = (time.monotonic(), x, y, yaw)
            self.cond.notify_all()

    # ---- the robot process's side ----------------------------------------------------------------------------
    def wait_ready(self, timeout_s: float) -> None:
        """Until the first pose is in (called before the robot declares itself present)."""
        from agents.runtime.errors import RunAborted

        deadline = time.monotonic() + timeout_s
        with self.cond:
            while self.latest is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    what = "odometry" if self.spec.pose_topic is None else "pose"
                    raise RunAborted(f"no {what} on {self.source} within {timeout_s:g} s (is the robot on, its "
                                     f"rmw_zenoh router connected to this zenoh network, and --ros-namespace "
                                     f"{self.spec.namespace} and --ros-domain {self.spec.domain} its own?)")
                self.cond.wait(left)

    def measure(self, state: list[float], step: int) -> bool:
        """Put the newest pose into the state's pose rows; False (the pose is held) when it is stale."""
        with self.cond:
            received, x, y, yaw = self.latest
        age = time.monotonic() - received
        if age > self.stale_s:
            self.stale_steps += 1
            if self.stale_since is None:
                self.stale_since = time.monotonic() - age
                self.say(step, f"pose on {self.source} is {age:.3f} s old (> {STALE_PERIODS} control periods of "
                               f"{self.dt:g} s): robot stopped until it comes back")
            return False
        if self.stale_since is not None:
            self.say(step, f"pose on {self.source} back after {time.monotonic() - self.stale_since:.2f} s: resumed")
            self.stale_since = None
        prev = state[THETA]
        state[X], state[Y] = x, y
        state[THETA] = prev + math.remainder(yaw - prev, 2.0 * math.pi)
        return True

    def command(self, v: float, omega: float) -> None:
        self.cmd.put(self.ros2.encode_twist(v, omega))

    def hold(self) -> None:
        """A zero Twist for this step (its pose is stale, or it is out of the team)."""
        self.cmd.put(self.zero_twist)

    def stop(self) -> None:
        """A zero Twist: the run is over for this robot."""
        if not self.stopped:
            self.stopped = True
            self.cmd.put(self.zero_twist, block=True)

    def close(self) -> None:
        self.stop()
        self.node.close()


def make_plant(session, spec: PlantSpec, **kwargs):
    return SimPlant() if spec.kind == "sim" else RosPlant(session, spec, **kwargs)
