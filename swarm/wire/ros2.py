"""The ROS 2 side of the wire, as rmw_zenoh (ROS 2 Jazzy and later) puts it on zenoh: keys, liveliness tokens,
the attachment, and CDR payloads of the three messages the swarm uses. Bytes and strings only: no zenoh, no ROS.

Sources (ros2/rmw_zenoh): `docs/design.md`; `rmw_zenoh_cpp/src/detail/liveliness_utils.cpp` (tokens, name
mangling, the QoS chunk); `attachment_helpers.cpp` (the attachment); the message definitions of
`geometry_msgs` and `nav_msgs`, serialized as plain (XCDR1) CDR the way Fast-CDR writes them.

* Data key: `<domain>/<fully qualified topic, one leading slash stripped>/<DDS type name>/<type hash>`, e.g.
  `0/robot1/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45...`.
* Liveliness tokens: `@ros2_lv/<domain>/<session zid>/<node id>/<entity id>/<NN|MP|MS>/<enclave>/<namespace>/
  <node name>` and, for a publisher or subscription, `/<topic>/<type>/<hash>/<qos>`; every `/` inside a name is
  replaced by `%`, and an empty enclave or the root namespace is `%`.
* Attachment of every publication (zenoh-ext serialization): sequence number (int64 LE, from 1), source
  timestamp (int64 LE, ns since the epoch), the publisher's GID as a 16-byte sequence (length 0x10, then 16 bytes).
* Payload: the CDR encapsulation header `00 01 00 00` (little-endian CDR), then the fields, each aligned to its
  own size counted from the end of the header; strings are a uint32 length that counts the NUL, the bytes, NUL.
"""

from __future__ import annotations

import hashlib
import math
import re
import struct
from dataclasses import dataclass

ADMIN_SPACE = "@ros2_lv"
DEFAULT_QOS = "::,10:,:,:,,"  # reliable, volatile, keep last 10: rmw_zenoh writes only what differs from its default
CDR_LE = b"\x00\x01\x00\x00"
CDR_BE = b"\x00\x00\x00\x00"
GID_SIZE = 16
MAX_DOMAIN = 232  # ROS 2 domain ids 0-232 (rmw_zenoh takes any, but ROS tools do not)


class RosWireError(ValueError):
    """A name, a payload or an attachment that does not follow the format; the message says what."""


@dataclass(frozen=True)
class MessageType:
    ros_name: str  # geometry_msgs/msg/Twist
    type_hash: str  # RIHS01_<sha256 of the type description>, as `ros2 topic info -v` prints it (Jazzy)

    @property
    def dds_name(self) -> str:
        """`geometry_msgs::msg::dds_::Twist_`: how rmw_zenoh names the type in keys and tokens."""
        package, kind, name = self.ros_name.split("/")
        return f"{package}::{kind}::dds_::{name}_"


TWIST = MessageType("geometry_msgs/msg/Twist",
                    "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a")
ODOMETRY = MessageType("nav_msgs/msg/Odometry",
                       "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0")
POSE_STAMPED = MessageType("geometry_msgs/msg/PoseStamped",
                           "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8")

# ---- names --------------------------------------------------------------------------------------------------

_TOKEN = r"[A-Za-z_][A-Za-z0-9_]*"
_NAMESPACE = re.compile(rf"^/$|^(/{_TOKEN})+$")
_TOPIC = re.compile(rf"^/?{_TOKEN}(/{_TOKEN})*$")


def check_namespace(ns: str) -> str:
    """A ROS 2 node namespace: `/` or `/name[/name...]`, names of letters, digits and `_`, not starting with a
    digit. Raises RosWireError naming the problem."""
    if not _NAMESPACE.match(ns):
        raise RosWireError(f"{ns!r} is not a ROS 2 namespace (expected / or /name[/name...], names of letters, "
                           f"digits and _ not starting with a digit, e.g. /robot1)")
    return ns


def check_topic(topic: str) -> str:
    """A topic name, relative (`odom`, resolved in the node's namespace) or absolute (`/mocap/robot1/pose`)."""
    if not _TOPIC.match(topic):
        raise RosWireError(f"{topic!r} is not a ROS 2 topic name (expected e.g. odom or /mocap/robot1/pose: names "
                           f"of letters, digits and _ separated by /)")
    return topic


def check_domain(domain: int) -> int:
    if not isinstance(domain, int) or isinstance(domain, bool) or not 0 <= domain <= MAX_DOMAIN:
        raise RosWireError(f"{domain!r} is not a ROS 2 domain id (expected an integer 0-{MAX_DOMAIN}, "
                           f"ROS_DOMAIN_ID; 0 by default)")
    return domain


def qualified(namespace: str, topic: str) -> str:
    """The fully qualified name of `topic` in `namespace`: /robot1 + odom -> /robot1/odom."""
    if topic.startswith("/"):
        return topic
    return ("" if namespace == "/" else namespace) + "/" + topic


def mangle(name: str) -> str:
    """A name as one key chunk: every / becomes %, and an empty name or the root namespace is %."""
    return "%" if name in ("", "/") else name.replace("/", "%")


def data_key(domain: int, fq_topic: str, mtype: MessageType) -> str:
    """The zenoh key rmw_zenoh publishes a topic's messages on."""
    return f"{domain}/{fq_topic.strip('/')}/{mtype.dds_name}/{mtype.type_hash}"


def node_token(domain: int, zid: str, node_id: int, namespace: str, node: str, enclave: str = "") -> str:
    """The liveliness token of a node (its id appears twice: the node's and the entity's)."""
    return f"{ADMIN_SPACE}/{domain}/{zid}/{node_id}/{node_id}/NN/{mangle(enclave)}/{mangle(namespace)}/{mangle(node)}"


def endpoint_token(kind: str, domain: int, zid: str, node_id: int, entity_id: int, namespace: str, node: str,
                   fq_topic: str, mtype: MessageType, qos: str = DEFAULT_QOS, enclave: str = "") -> str:
    """The liveliness token of a publisher (kind MP) or a subscription (MS) of a node."""
    if kind not in ("MP", "MS"):
        raise RosWireError(f"entity kind {kind!r}: expected MP (publisher) or MS (subscription)")
    return (f"{ADMIN_SPACE}/{domain}/{zid}/{node_id}/{entity_id}/{kind}/{mangle(enclave)}/{mangle(namespace)}/"
            f"{mangle(node)}/{mangle(fq_topic)}/{mtype.dds_name}/{mtype.type_hash}/{qos}")


def gid_of(token: str) -> bytes:
    """A publisher's 16-byte GID, derived from its liveliness token. rmw_zenoh hashes the token with XXH3-128;
    a GID only has to be unique and stable per publisher, so BLAKE2b-128 (in the standard library) does."""
    return hashlib.blake2b(token.encode("utf-8"), digest_size=GID_SIZE).digest()


# ---- the attachment -------------------------------------------------------------------------------------------


def encode_attachment(sequence_number: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    if len(gid) != GID_SIZE:
        raise RosWireError(f"gid: expected {GID_SIZE} bytes, got {len(gid)}")
    return struct.pack("<qqB", sequence_number, source_timestamp_ns, GID_SIZE) + gid


def decode_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(sequence number, source timestamp [ns], gid) of an rmw_zenoh attachment."""
    if len(data) != 17 + GID_SIZE or data[16] != GID_SIZE:
        raise RosWireError(f"attachment: expected 33 bytes (int64, int64, 0x10 and a 16-byte gid), got "
                           f"{len(data)} bytes")
    seq, ts = struct.unpack_from("<qq", data)
    return seq, ts, bytes(data[17:])


# ---- CDR ------------------------------------------------------------------------------------------------------


class _Writer:
    def __init__(self):
        self.body = bytearray()

    def _align(self, n: int) -> None:
        self.body += b"\x00" * (-len(self.body) % n)

    def f64(self, *values: float) -> None:
        self._align(8)
        self.body += struct.pack(f"<{len(values)}d", *values)

    def i32(self, value: int) -> None:
        self._align(4)
        self.body += struct.pack("<i", value)

    def u32(self, value: int) -> None:
        self._align(4)
        self.body += struct.pack("<I", value)

    def string(self, text: str) -> None:
        raw = text.encode("utf-8") + b"\x00"
        self.u32(len(raw))
        self.body += raw

    def payload(self) -> bytes:
        return CDR_LE + bytes(self.body)


class _Reader:
    def __init__(self, payload: bytes, what: str):
        self.what = what
        head = bytes(payload[:4])
        if head[:2] == CDR_LE[:2]:
            self.order = "<"
        elif head[:2] == CDR_BE[:2]:
            self.order = ">"
        else:
            raise RosWireError(f"{what}: not a CDR payload (encapsulation {head.hex() or 'missing'}, expected "
                               f"0001 little-endian or 0000 big-endian CDR)")
        self.body = memoryview(payload)[4:]
        self.pos = 0

    def _take(self, fmt: str, size: int, align: int):
        self.pos += -self.pos % align
        end = self.pos + size
        if end > len(self.body):
            raise RosWireError(f"{self.what}: payload too short ({len(self.body) + 4} bytes)")
        out = struct.unpack_from(self.order + fmt, self.body, self.pos)
        self.pos = end
        return out

    def f64(self, n: int) -> tuple[float, ...]:
        return self._take(f"{n}d", 8 * n, 8)

    def i32(self) -> int:
        return self._take("i", 4, 4)[0]

    def u32(self) -> int:
        return self._take("I", 4, 4)[0]

    def string(self) -> str:
        n = self.u32()
        if n == 0 or self.pos + n > len(self.body):
            raise RosWireError(f"{self.what}: bad string length {n}")
        raw = bytes(self.body[self.pos:self.pos + n - 1])
        self.pos += n
        return raw.decode("utf-8", errors="replace")


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by `yaw` about z."""
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


def quaternion_yaw(x: float, y: float, z: float, w: float) -> float:
    """The rotation about z of a quaternion (its yaw, in (-pi, pi])."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _stamp(w: _Writer, stamp_ns: int, frame_id: str) -> None:
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    w.i32(sec)
    w.u32(nsec)
    w.string(frame_id)


def _read_stamp(r: _Reader) -> int:
    sec, nsec = r.i32(), r.u32()
    r.string()  # frame_id
    return sec * 1_000_000_000 + nsec


def encode_twist(v: float, omega: float) -> bytes:
    """geometry_msgs/msg/Twist with linear.x = v [m/s] and angular.z = omega [rad/s], the rest 0."""
    w = _Writer()
    w.f64(v, 0.0, 0.0, 0.0, 0.0, omega)
    return w.payload()


def decode_twist(payload: bytes) -> tuple[float, float]:
    """(linear.x, angular.z) of a Twist."""
    lx, _, _, _, _, az = _Reader(payload, "Twist").f64(6)
    return lx, az


@dataclass(frozen=True)
class Pose2D:
    """What the swarm reads from odometry or a motion-capture pose: a planar pose and when it was measured."""

    stamp_ns: int
    x: float
    y: float
    yaw: float


def encode_odometry(stamp_ns: int, x: float, y: float, yaw: float, v: float = 0.0, omega: float = 0.0,
                    frame_id: str = "odom", child_frame_id: str = "base_footprint") -> bytes:
    """nav_msgs/msg/Odometry of a planar robot: pose (x, y, yaw) in `frame_id`, twist (v, omega) in the
    robot's frame, covariances 0."""
    w = _Writer()
    _stamp(w, stamp_ns, frame_id)
    w.string(child_frame_id)
    w.f64(x, y, 0.0, *yaw_quaternion(yaw))
    w.f64(*([0.0] * 36))
    w.f64(v, 0.0, 0.0, 0.0, 0.0, omega)
    w.f64(*([0.0] * 36))
    return w.payload()


def decode_odometry(payload: bytes) -> Pose2D:
    r = _Reader(payload, "Odometry")
    stamp = _read_stamp(r)
    r.string()  # child_frame_id
    x, y, _, qx, qy, qz, qw = r.f64(7)
    return Pose2D(stamp, x, y, quaternion_yaw(qx, qy, qz, qw))


def encode_pose_stamped(stamp_ns: int, x: float, y: float, yaw: float, frame_id: str = "world") -> bytes:
    """geometry_msgs/msg/PoseStamped of a planar pose."""
    w = _Writer()
    _stamp(w, stamp_ns, frame_id)
    w.f64(x, y, 0.0, *yaw_quaternion(yaw))
    return w.payload()


def decode_pose_stamped(payload: bytes) -> Pose2D:
    r = _Reader(payload, "PoseStamped")
    stamp = _read_stamp(r)
    x, y, _, qx, qy, qz, qw = r.f64(7)
    return Pose2D(stamp, x, y, quaternion_yaw(qx, qy, qz, qw))
