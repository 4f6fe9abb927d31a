"""Where ROS 2 topics live on zenoh (pure: names in, key expressions out).

Two mappings are supported (``fleet.core.choices.RosKeys``):

* **rmw_zenoh** (the ROS 2 middleware on zenoh, design document of ros2/rmw_zenoh): a
  topic's data key is ``<domain>/<topic without its leading slash>/<type>/<hash>``,
  the type spelled as DDS spells it (``nav_msgs::msg::dds_::Odometry_``) and the hash the
  distribution computes for the type (``RIHS01_<sha256>`` from Jazzy on,
  ``TypeHashNotSupported`` on Humble).  Every sample carries an attachment: sequence
  number, source timestamp [ns since the epoch], source gid (16 bytes), serialised
  with zenoh-ext (``Attachment``).
* **ros2dds** (zenoh-bridge-ros2dds): the key is the topic name without its leading
  slash; no attachment.

Subscriptions match any type hash (``*``), so a robot on another distribution is still
heard; publications use the hash of the distribution chosen.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cache

from fleet.core.choices import RosDistro, RosKeys

GID_BYTES = 16  # RMW_GID_STORAGE_SIZE
CURRENT_BYTES = 8 + 8 + 1 + GID_BYTES  # an attachment in the current format
HASH_NOT_SUPPORTED = "TypeHashNotSupported"  # what rmw_zenoh on Humble puts in keys


class RosKeyError(ValueError):
    """A topic, namespace or type name that cannot be mapped; the text says why."""


def topic_name(namespace: str, topic: str) -> str:
    """The fully qualified topic: ``/robot_1`` + ``odom`` -> ``/robot_1/odom``; a topic
    starting with ``/`` is absolute and ignores the namespace."""
    if topic.startswith("/"):
        name = topic
    else:
        ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
        name = f"{ns}/{topic}"
    parts = name.strip("/").split("/")
    if not all(p and (p[0].isalpha() or p[0] == "_") and p.replace("_", "a").isalnum()
               for p in parts):
        raise RosKeyError(f"{name!r} is not a ROS 2 topic name: use letters, digits and _, "
                          "segments not starting with a digit, e.g. /robot_1/odom")
    return name


def dds_type_name(typename: str) -> str:
    """``nav_msgs/msg/Odometry`` -> ``nav_msgs::msg::dds_::Odometry_``."""
    try:
        package, kind, name = typename.split("/")
    except ValueError:
        raise RosKeyError(f"{typename!r} is not a ROS 2 type name (package/msg/Name)") from None
    return f"{package}::{kind}::dds_::{name}_"


@cache
def type_hash(typename: str, distro: RosDistro) -> str:
    """The type hash rmw_zenoh of ``distro`` puts in the key of ``typename``."""
    if distro == RosDistro.HUMBLE:
        return HASH_NOT_SUPPORTED
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY).hash_rihs01(typename)


def data_key(style: RosKeys, domain: int, topic: str, typename: str,
             distro: RosDistro = RosDistro.JAZZY) -> str:
    """The key a publisher of ``topic`` (fully qualified) with ``typename`` writes to."""
    name = topic.strip("/")
    if style == RosKeys.ROS2DDS:
        return name
    return f"{domain}/{name}/{dds_type_name(typename)}/{type_hash(typename, distro)}"


def subscription_key(style: RosKeys, domain: int, topic: str, typename: str) -> str:
    """The key expression a subscriber of ``topic`` listens on: any type hash."""
    name = topic.strip("/")
    if style == RosKeys.ROS2DDS:
        return name
    return f"{domain}/{name}/{dds_type_name(typename)}/*"


def publisher_gid(session_id: bytes, topic: str) -> bytes:
    """A publisher's 16-byte gid: unique per session and topic."""
    return hashlib.blake2b(session_id + topic.encode(), digest_size=GID_BYTES).digest()


@dataclass(frozen=True)
class Attachment:
    """rmw_zenoh's per-sample attachment."""

    sequence_number: int
    source_timestamp_ns: int
    source_gid: bytes

    def encode(self) -> bytes:
        """The current format (rmw_zenoh 0.2.4 on, every Humble, Kilted and Rolling
        release): int64 LE, int64 LE, then the gid as a byte sequence (33 bytes)."""
        from zenoh.ext import Int64, z_serialize

        if len(self.source_gid) != GID_BYTES:
            raise RosKeyError(f"a gid has {GID_BYTES} bytes, got {len(self.source_gid)}")
        return z_serialize((Int64(self.sequence_number), Int64(self.source_timestamp_ns),
                            bytes(self.source_gid))).to_bytes()

    @staticmethod
    def decode(raw: bytes) -> Attachment:
        """Either format: the current one, or Jazzy 0.2.0-0.2.3's with each field's name
        before it; RosKeyError for anything else."""
        import zenoh
        from zenoh.ext import Int64, ZDeserializeError, z_deserialize

        data = zenoh.ZBytes(raw)
        try:
            if len(raw) == CURRENT_BYTES:
                seq, stamp, gid = z_deserialize(tuple[Int64, Int64, bytes], data)
                names = ("sequence_number", "source_timestamp", "source_gid")
            else:
                k1, seq, k2, stamp, k3, gid = z_deserialize(
                    tuple[str, Int64, str, Int64, str, bytes], data)
                names = (k1, k2, k3)
        except (zenoh.ZError, ZDeserializeError, ValueError, TypeError):
            raise RosKeyError(f"not an rmw_zenoh attachment ({len(raw)} bytes)") from None
        if names != ("sequence_number", "source_timestamp", "source_gid"):
            raise RosKeyError("not an rmw_zenoh attachment (unknown field names)")
        if len(gid) != GID_BYTES:
            raise RosKeyError(f"attachment gid has {len(gid)} bytes, not {GID_BYTES}")
        return Attachment(int(seq), int(stamp), bytes(gid))
