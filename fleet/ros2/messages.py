"""ROS 2 messages as the fleet reads and writes them, encoded with rosbags (CDR with its
4-byte encapsulation header, as rmw_zenoh and zenoh-bridge-ros2dds carry them).

Conventions (REP 103, REP 105): metres, radians, seconds; x forward, z up, yaw
counter-clockwise from +x; a robot's pose in its ``odom`` frame, its velocity in its
``base_link`` frame (``linear.x`` forward, ``angular.z`` turn rate).  An OccupancyGrid's
``data`` is row-major from the cell at ``info.origin`` (the grid's lower-left corner),
so its first row is the bottom of a map image.

Every decoder checks what it reads: a payload that is not the type (truncated CDR, a
wrong type on the topic) or holds NaN or infinite poses raises ``RosMessageError`` with
one line, so a process can log and drop it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import TypeVar

import numpy as np
from rosbags.typesys import Stores, get_typestore

T = TypeVar("T")


class RosType(StrEnum):
    """The ROS 2 message types the fleet uses."""

    ODOMETRY = "nav_msgs/msg/Odometry"
    LASER_SCAN = "sensor_msgs/msg/LaserScan"
    TWIST = "geometry_msgs/msg/Twist"
    TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
    OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
    POSE_WITH_COVARIANCE_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"


class RosMessageError(ValueError):
    """A ROS 2 payload that cannot be used; the text says why."""


@dataclass(frozen=True)
class Odom:
    """A robot's odometry: pose in ``frame_id`` [m, m, rad], velocity in its body frame
    [m/s, rad/s], at ``stamp_s`` [s]."""

    stamp_s: float
    x: float
    y: float
    yaw: float
    v: float
    omega: float
    frame_id: str = "odom"
    child_frame_id: str = "base_link"


@dataclass(frozen=True)
class Scan:
    """A planar laser scan in the robot's frame: ``ranges`` [m] (NaN or inf: no return) of
    beams at ``angle_min + k * angle_increment`` [rad] from the robot's x axis."""

    stamp_s: float
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: np.ndarray

    def points(self) -> np.ndarray:
        """(N, 2) [m] the returns within [range_min, range_max], in the robot's frame."""
        r = self.ranges
        ok = np.isfinite(r) & (r >= self.range_min) & (r <= self.range_max)
        a = self.angle_min + self.angle_increment * np.nonzero(ok)[0]
        return np.column_stack([r[ok] * np.cos(a), r[ok] * np.sin(a)])


@dataclass(frozen=True)
class Pose2D:
    """A pose in a frame [m, m, rad] at ``stamp_s`` [s] (from PoseWithCovarianceStamped)."""

    stamp_s: float
    x: float
    y: float
    yaw: float
    frame_id: str = "map"


def decoded(decode: Callable[[bytes], T], payload: bytes, where: str, log) -> T | None:
    """``decode(payload)``, or None after one warning naming ``where`` (a topic) and
    what is wrong: a bad payload is logged and dropped."""
    try:
        return decode(payload)
    except RosMessageError as exc:
        log.warning("%s: dropped: %s", where, exc)
        return None


def yaw_of(qx: float, qy: float, qz: float, qw: float) -> float:
    """The rotation about z [rad] of a quaternion (x, y, z, w); RosMessageError when it
    is not a rotation (zero or not finite)."""
    n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if not math.isfinite(n) or n < 1e-6:
        raise RosMessageError("orientation is not a rotation (zero or NaN quaternion)")
    qx, qy, qz, qw = qx / n, qy / n, qz / n, qw / n
    return math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))


def _finite(what: str, *values: float) -> None:
    if not all(math.isfinite(v) for v in values):
        raise RosMessageError(f"{what} holds NaN or infinite values")


class RosCodec:
    """Encodes and decodes the fleet's ROS 2 messages (one rosbags type store)."""

    def __init__(self) -> None:
        # The message definitions used here are the same from Humble to Rolling.
        self.store = get_typestore(Stores.ROS2_JAZZY)
        t = self.store.types
        self._time = t["builtin_interfaces/msg/Time"]
        self._header = t["std_msgs/msg/Header"]
        self._vector = t["geometry_msgs/msg/Vector3"]
        self._point = t["geometry_msgs/msg/Point"]
        self._quat = t["geometry_msgs/msg/Quaternion"]
        self._pose = t["geometry_msgs/msg/Pose"]
        self._twist = t["geometry_msgs/msg/Twist"]
        self._t = t

    # -- helpers ------------------------------------------------------------------------
    def _decode(self, raw: bytes, typename: RosType):
        try:
            return self.store.deserialize_cdr(bytes(raw), str(typename))
        except Exception as exc:  # rosbags raises struct, index and value errors alike
            raise RosMessageError(f"not a {typename} payload ({len(raw)} bytes: "
                                  f"{type(exc).__name__})") from None

    def _stamp(self, stamp_s: float):
        sec = math.floor(stamp_s)
        return self._time(sec=int(sec), nanosec=min(round((stamp_s - sec) * 1e9),
                                                    999_999_999))

    def _head(self, stamp_s: float, frame_id: str):
        return self._header(stamp=self._stamp(stamp_s), frame_id=frame_id)

    @staticmethod
    def _seconds(header) -> float:
        return header.stamp.sec + header.stamp.nanosec * 1e-9

    def _pose_of(self, x: float, y: float, yaw: float):
        return self._pose(position=self._point(x=x, y=y, z=0.0),
                          orientation=self._quat(x=0.0, y=0.0, z=math.sin(yaw / 2),
                                                 w=math.cos(yaw / 2)))

    # -- odometry -----------------------------------------------------------------------
    def encode_odometry(self, odom: Odom) -> bytes:
        t = self._t
        msg = t[RosType.ODOMETRY](
            header=self._head(odom.stamp_s, odom.frame_id),
            child_frame_id=odom.child_frame_id,
            pose=t["geometry_msgs/msg/PoseWithCovariance"](
                pose=self._pose_of(odom.x, odom.y, odom.yaw),
                covariance=np.zeros(36, dtype=np.float64)),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=self._twist(linear=self._vector(x=odom.v, y=0.0, z=0.0),
                                  angular=self._vector(x=0.0, y=0.0, z=odom.omega)),
                covariance=np.zeros(36, dtype=np.float64)))
        return bytes(self.store.serialize_cdr(msg, RosType.ODOMETRY))

    def decode_odometry(self, raw: bytes) -> Odom:
        msg = self._decode(raw, RosType.ODOMETRY)
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
        _finite("odometry", p.x, p.y, lin.x, ang.z)
        return Odom(self._seconds(msg.header), p.x, p.y, yaw_of(q.x, q.y, q.z, q.w), lin.x,
                    ang.z, msg.header.frame_id, msg.child_frame_id)

    # -- laser scan ---------------------------------------------------------------------
    def encode_scan(self, scan: Scan, frame_id: str = "base_scan") -> bytes:
        n = len(scan.ranges)
        msg = self._t[RosType.LASER_SCAN](
            header=self._head(scan.stamp_s, frame_id), angle_min=scan.angle_min,
            angle_max=scan.angle_min + scan.angle_increment * max(n - 1, 0),
            angle_increment=scan.angle_increment, time_increment=0.0, scan_time=0.0,
            range_min=scan.range_min, range_max=scan.range_max,
            ranges=np.asarray(scan.ranges, dtype=np.float32),
            intensities=np.zeros(0, dtype=np.float32))
        return bytes(self.store.serialize_cdr(msg, RosType.LASER_SCAN))

    def decode_scan(self, raw: bytes) -> Scan:
        msg = self._decode(raw, RosType.LASER_SCAN)
        _finite("scan angles and limits", msg.angle_min, msg.angle_increment, msg.range_min,
                msg.range_max)
        ranges = np.asarray(msg.ranges, dtype=np.float64)
        if len(ranges) > 1 and msg.angle_increment == 0:
            raise RosMessageError("scan has several beams and angle_increment 0")
        return Scan(self._seconds(msg.header), msg.angle_min, msg.angle_increment,
                    msg.range_min, msg.range_max, ranges)

    # -- velocity commands --------------------------------------------------------------
    def encode_twist(self, v: float, omega: float, stamped: bool = False,
                     stamp_s: float = 0.0, frame_id: str = "base_link") -> bytes:
        twist = self._twist(linear=self._vector(x=v, y=0.0, z=0.0),
                            angular=self._vector(x=0.0, y=0.0, z=omega))
        if not stamped:
            return bytes(self.store.serialize_cdr(twist, RosType.TWIST))
        msg = self._t[RosType.TWIST_STAMPED](header=self._head(stamp_s, frame_id), twist=twist)
        return bytes(self.store.serialize_cdr(msg, RosType.TWIST_STAMPED))

    def decode_twist(self, raw: bytes, stamped: bool = False) -> tuple[float, float]:
        """(v [m/s], omega [rad/s]) of a Twist or TwistStamped."""
        if stamped:
            twist = self._decode(raw, RosType.TWIST_STAMPED).twist
        else:
            twist = self._decode(raw, RosType.TWIST)
        _finite("velocity command", twist.linear.x, twist.angular.z)
        return float(twist.linear.x), float(twist.angular.z)

    # -- pose estimates -----------------------------------------------------------------
    def encode_pose(self, pose: Pose2D) -> bytes:
        t = self._t
        msg = t[RosType.POSE_WITH_COVARIANCE_STAMPED](
            header=self._head(pose.stamp_s, pose.frame_id),
            pose=t["geometry_msgs/msg/PoseWithCovariance"](
                pose=self._pose_of(pose.x, pose.y, pose.yaw),
                covariance=np.zeros(36, dtype=np.float64)))
        return bytes(self.store.serialize_cdr(msg, RosType.POSE_WITH_COVARIANCE_STAMPED))

    def decode_pose(self, raw: bytes) -> Pose2D:
        msg = self._decode(raw, RosType.POSE_WITH_COVARIANCE_STAMPED)
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        _finite("pose", p.x, p.y)
        return Pose2D(self._seconds(msg.header), p.x, p.y, yaw_of(q.x, q.y, q.z, q.w),
                      msg.header.frame_id)

    # -- grids --------------------------------------------------------------------------
    def encode_grid(self, stamp_s: float, values_top_down: np.ndarray, resolution_m: float,
                    origin: tuple[float, float, float], frame_id: str = "map") -> bytes:
        """An OccupancyGrid of ``values_top_down`` (rows from the top, as in a map image;
        int8: -1 unknown, 0..100) whose lower-left corner lies at ``origin`` (x [m],
        y [m], yaw [rad]) in ``frame_id``."""
        grid = np.asarray(values_top_down, dtype=np.int8)
        height, width = grid.shape
        t = self._t
        msg = t[RosType.OCCUPANCY_GRID](
            header=self._head(stamp_s, frame_id),
            info=t["nav_msgs/msg/MapMetaData"](
                map_load_time=self._stamp(stamp_s), resolution=resolution_m, width=width,
                height=height, origin=self._pose_of(*origin)),
            data=np.ascontiguousarray(grid[::-1]).reshape(-1))
        return bytes(self.store.serialize_cdr(msg, RosType.OCCUPANCY_GRID))

    def decode_grid(self, raw: bytes):
        """The rosbags OccupancyGrid message (for checks and tools)."""
        return self._decode(raw, RosType.OCCUPANCY_GRID)
