"""ROS 2 topics on a zenoh session: publishers that write where ROS 2 reads (with
rmw_zenoh's attachment) and subscribers that hear any publisher of a topic.

Only the data path is served: rmw_zenoh's graph liveliness tokens (what ``ros2 topic
list`` shows) are not declared, so a ROS 2 node sees the fleet's messages but its
tools do not list the fleet's publishers.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from fleet.core.choices import RosKeys
from fleet.core.fleet_scenario import Ros2Settings
from fleet.ros2.keys import Attachment, data_key, publisher_gid, subscription_key, topic_name
from fleet.ros2.messages import RosType


@dataclass
class RosPublisher:
    """Puts CDR payloads on one topic; rmw_zenoh keys get the attachment."""

    publisher: object
    gid: bytes | None  # None: no attachment (zenoh-bridge-ros2dds)
    counter: itertools.count

    def put(self, payload: bytes) -> None:
        if self.gid is None:
            self.publisher.put(payload)
            return
        attachment = Attachment(next(self.counter), time.time_ns(), self.gid)
        self.publisher.put(payload, attachment=attachment.encode())


class RosTopics:
    """The ROS 2 topics of one robot namespace (or the global one) on a session."""

    def __init__(self, session, settings: Ros2Settings, namespace: str = "") -> None:
        self.session = session
        self.settings = settings
        self.namespace = namespace
        self._zid = bytes(str(session.info.zid()), "ascii")

    def name(self, topic: str) -> str:
        return topic_name(self.namespace, topic)

    def key(self, topic: str, typename: RosType) -> str:
        """The data key of ``topic`` as this fleet publishes it."""
        s = self.settings
        return data_key(s.keys, s.domain, self.name(topic), str(typename), s.distro)

    def publisher(self, topic: str, typename: RosType, latched: bool = False) -> RosPublisher:
        """Congestion blocks rather than drops (commands and odometry in lockstep must
        arrive).  ``latched``: a late subscriber gets the last sample (ROS 2's
        transient-local durability, as rmw_zenoh serves it: a zenoh advanced publisher
        with a cache of one; the session needs timestamping on)."""
        key_expr = self.key(topic, typename)
        if latched:
            from zenoh.ext import CacheConfig, declare_advanced_publisher

            pub = declare_advanced_publisher(self.session, key_expr,
                                             cache=CacheConfig(max_samples=1),
                                             publisher_detection=True)
        else:
            pub = self.session.declare_publisher(
                key_expr, congestion_control=zenoh.CongestionControl.BLOCK, express=True)
        gid = None
        if self.settings.keys == RosKeys.RMW_ZENOH:
            gid = publisher_gid(self._zid, self.name(topic))
        return RosPublisher(pub, gid, itertools.count(1))

    def subscribe(self, topic: str, typename: RosType, on_payload: Callable[[bytes], None]):
        """Call ``on_payload`` with every sample's payload on ``topic`` (any type hash)."""
        s = self.settings
        key_expr = subscription_key(s.keys, s.domain, self.name(topic), str(typename))
        return self.session.declare_subscriber(
            key_expr, lambda sample: on_payload(sample.payload.to_bytes()))
