"""A ROS 2 node as rmw_zenoh makes one, on a zenoh session the process already has (no ROS installed).

`RosNode` declares the node's liveliness token, and for each publisher and subscription its own token and its
zenoh publisher or subscriber on the topic's data key (`swarm.wire.ros2` has the formats). So `ros2 node list` and
`ros2 topic list` on the robots' network show the swarm's nodes, and a ROS 2 robot's `cmd_vel` subscription and
`odom` publisher talk to them directly.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import zenoh

from swarm.wire import ros2


class RosPublisher:
    """A zenoh publisher on a topic's data key that adds rmw_zenoh's attachment to every message."""

    def __init__(self, session: zenoh.Session, key: str, token: str):
        self.key, self.token_key, self._session = key, token, session
        self._pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP)
        self._token = session.liveliness().declare_token(token)
        self._gid = ros2.gid_of(token)
        self._seq = 0
        self._lock = threading.Lock()

    def put(self, payload: bytes, block: bool = False) -> None:
        """Publish one message; `block` waits for room instead of dropping it when the link is congested (for a
        message that must get through, like the last zero Twist)."""
        with self._lock:
            self._seq += 1
            seq = self._seq
        attachment = ros2.encode_attachment(seq, time.time_ns(), self._gid)
        if block:
            self._session.put(self.key, payload, attachment=attachment,
                              congestion_control=zenoh.CongestionControl.BLOCK)
        else:
            self._pub.put(payload, attachment=attachment)

    def undeclare(self) -> None:
        self._token.undeclare()
        self._pub.undeclare()


class RosNode:
    """One ROS 2 node: `/<namespace>/<name>` in ROS 2 domain `domain`."""

    def __init__(self, session: zenoh.Session, *, namespace: str, name: str, domain: int = 0):
        self.session, self.domain = session, ros2.check_domain(domain)
        self.namespace, self.name = ros2.check_namespace(namespace), name
        self.zid = str(session.zid())
        self.node_id = 0
        self._next_entity = 1
        self._entities: list = []
        self.token_key = ros2.node_token(domain, self.zid, self.node_id, namespace, name)
        self._node_token = session.liveliness().declare_token(self.token_key)

    def _entity_token(self, kind: str, fq: str, mtype: ros2.MessageType) -> str:
        eid = self._next_entity
        self._next_entity += 1
        return ros2.endpoint_token(kind, self.domain, self.zid, self.node_id, eid, self.namespace, self.name, fq,
                                   mtype)

    def key(self, topic: str, mtype: ros2.MessageType) -> str:
        """The data key of `topic` (relative to this node's namespace, or absolute)."""
        return ros2.data_key(self.domain, ros2.qualified(self.namespace, ros2.check_topic(topic)), mtype)

    def publisher(self, topic: str, mtype: ros2.MessageType) -> RosPublisher:
        fq = ros2.qualified(self.namespace, ros2.check_topic(topic))
        pub = RosPublisher(self.session, ros2.data_key(self.domain, fq, mtype), self._entity_token("MP", fq, mtype))
        self._entities.append(pub)
        return pub

    def subscribe(self, topic: str, mtype: ros2.MessageType, on_payload: Callable[[bytes], None]) -> str:
        """Call on_payload(bytes) for every message on `topic`; returns its data key."""
        fq = ros2.qualified(self.namespace, ros2.check_topic(topic))
        key = ros2.data_key(self.domain, fq, mtype)

        def on_sample(sample: zenoh.Sample) -> None:
            on_payload(sample.payload.to_bytes())

        sub = self.session.declare_subscriber(key, on_sample)
        token = self.session.liveliness().declare_token(self._entity_token("MS", fq, mtype))
        self._entities += [sub, token]
        return key

    def close(self) -> None:
        for e in reversed(self._entities):
            e.undeclare()
        self._entities.clear()
        self._node_token.undeclare()
