"""The robot base of a ROS 2 robot, run on the agent's side (pure: readings in,
commands and events out).

A ROS 2 robot takes velocities (``cmd_vel``) and reports odometry (``odom``) and laser
scans (``scan``); it does not follow routes.  This class gives it the robot interface
(``docs/robot-interface.md``): the same route follower and safety
(``fleet.core.robot_base.RobotBase``) that simulated bases run, fed from ROS readings:

* the pose: odometry mapped into the map frame (``OdomPose``): the odom frame's origin
  is taken to be the robot's ``start`` pose (given on the command line,
  or the scenario's), and a pose estimate such as ``amcl_pose`` re-anchors it
  (T_map_odom = T_map_base * T_odom_base^-1);
* the proximity stop's bodies: per 15-degree sector of the latest scan (placed with the
  pose of the newest odometry), the nearest return that the static map does not
  explain (farther than ``WALL_MARGIN_M`` plus a pixel diagonal from every blocked
  pixel); walls the planner drives along are not bodies;
* the tick: the odometry stamp in control periods since the first reading, so that
  holds (``wake_ticks``) and timeouts count the robot's time (sim time under a
  simulator).

A contact sensor is not read (bumpers are robot-specific messages): a robot pressed
against something makes no progress and its route ends ``stuck``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from fleet.core.kinematics import wrap_angle
from fleet.core.maps import OccupancyMap
from fleet.core.robot_base import EventKind, RobotBase
from fleet.ros2.messages import Odom, Pose2D, Scan

NEAR_RANGE_M = 1.0  # scan returns farther than this are not a proximity reading [m]
WALL_MARGIN_M = 0.05  # a return this close to a mapped wall (plus a pixel) is the wall [m]
ODOM_STALE_S = 0.5  # no odometry for this long [wall s]: the robot is told to stop


@dataclass(frozen=True)
class Frame2D:
    """A planar transform (x [m], y [m], yaw [rad]): frame A from frame B."""

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

    def apply(self, x: float, y: float, yaw: float) -> tuple[float, float, float]:
        """A pose in B as a pose in A."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return self.x + c * x - s * y, self.y + s * x + c * y, wrap_angle(self.yaw + yaw)

    def inverse(self) -> Frame2D:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Frame2D(-(c * self.x + s * self.y), s * self.x - c * self.y, -self.yaw)

    def compose(self, other: Frame2D) -> Frame2D:
        """self * other (A from C, other being B from C)."""
        return Frame2D(*self.apply(other.x, other.y, other.yaw))

    @staticmethod
    def map_from_odom(map_pose: tuple[float, float, float],
                      odom_pose: tuple[float, float, float]) -> Frame2D:
        """The transform that puts ``odom_pose`` (the robot in odom) on ``map_pose``
        (the same robot in the map)."""
        return Frame2D(*map_pose).compose(Frame2D(*odom_pose).inverse())


class WallMask:
    """Which points [m] the static map explains: within a margin of a blocked pixel
    (outside the image counts as blocked)."""

    def __init__(self, occ: OccupancyMap, margin_m: float = WALL_MARGIN_M) -> None:
        self.occ = occ
        free = np.pad(occ.free, 1, constant_values=False)
        # Distance [m] from each pixel centre to the nearest blocked pixel centre.
        self.distance_m = ndimage.distance_transform_edt(free) * occ.resolution_m
        self.tolerance_m = margin_m + math.sqrt(2) * occ.resolution_m

    def explains(self, xy: np.ndarray) -> np.ndarray:
        """Bool per point of an (N, 2) array [m] in the map frame."""
        r, c = self.occ.world_to_pixel(xy[:, 0], xy[:, 1])
        i = np.floor(r).astype(np.int64) + 1
        j = np.floor(c).astype(np.int64) + 1
        h, w = self.distance_m.shape
        inside = (i >= 0) & (i < h) & (j >= 0) & (j < w)
        out = np.ones(len(xy), dtype=bool)
        out[inside] = self.distance_m[i[inside], j[inside]] <= self.tolerance_m
        return out


SECTOR_RAD = math.pi / 12  # one proximity reading per 15 degrees of the scan


def body_offsets(points_robot: np.ndarray, pose: tuple[float, float, float], walls: WallMask,
                 near_range_m: float = NEAR_RANGE_M) -> tuple[tuple[float, float], ...]:
    """The proximity readings of a scan: per 15-degree sector, the offset [m] (map
    frame) from the robot's centre to the nearest return the map does not explain,
    within ``near_range_m``; nearest first."""
    if len(points_robot) == 0:
        return ()
    d = np.hypot(points_robot[:, 0], points_robot[:, 1])
    close = d < near_range_m
    pts, d = points_robot[close], d[close]
    if len(pts) == 0:
        return ()
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    offsets = np.column_stack([c * pts[:, 0] - s * pts[:, 1], s * pts[:, 0] + c * pts[:, 1]])
    body = ~walls.explains(offsets + np.array([x, y]))
    offsets, pts, d = offsets[body], pts[body], d[body]
    sector = np.floor(np.arctan2(pts[:, 1], pts[:, 0]) / SECTOR_RAD).astype(np.int64)
    order = np.lexsort((d, sector))
    first = order[np.r_[True, np.diff(sector[order]) != 0]] if len(order) else order
    first = first[np.argsort(d[first])]
    return tuple((float(offsets[k, 0]), float(offsets[k, 1])) for k in first)


@dataclass
class OdomPose:
    """A robot's odometry placed in the map: its odom frame's origin (where odometry
    reads (0, 0, 0): where the robot was booted or had its odometry reset) is taken to
    be ``start``; a pose estimate re-anchors it.  Not the robot's first reading heard:
    a process that starts listening after the robot has moved (the tracker behind an
    agent that already drives it) would place the robot wrongly."""

    start: tuple[float, float, float]  # the map pose of the odom frame's origin
    map_from_odom: Frame2D | None = None
    odom: Odom | None = None
    pose: tuple[float, float, float] | None = None  # map frame [m, m, rad]

    def on_odom(self, odom: Odom) -> tuple[float, float, float]:
        """The robot's map pose at this reading."""
        if self.map_from_odom is None:
            self.map_from_odom = Frame2D(*self.start)
        self.odom = odom
        self.pose = self.map_from_odom.apply(odom.x, odom.y, odom.yaw)
        return self.pose

    def on_pose_estimate(self, estimate: Pose2D) -> None:
        """A map-frame pose estimate (``amcl_pose``): re-anchor odometry on it, taking
        the latest odometry as the robot's pose in odom at that moment."""
        if self.odom is not None:
            o = self.odom
            self.map_from_odom = Frame2D.map_from_odom((estimate.x, estimate.y, estimate.yaw),
                                                       (o.x, o.y, o.yaw))
            self.pose = self.map_from_odom.apply(o.x, o.y, o.yaw)


@dataclass
class RosBase:
    """A ROS 2 robot behind the robot interface: a RobotBase on odometry and scans."""

    base: RobotBase
    walls: WallMask
    placed: OdomPose
    dt_s: float = 0.05
    scan: Scan | None = None
    first_stamp_s: float | None = None
    bodies: tuple[tuple[float, float], ...] = ()
    tick: int = 0
    news: bool = False  # the coordinator changed this robot's work
    carry: EventKind | None = None  # found right after an answer: reported next

    @property
    def pose(self) -> tuple[float, float, float] | None:
        """The robot's pose in the map [m, m, rad] (None before its first reading)."""
        return self.placed.pose

    @property
    def odom(self) -> Odom | None:
        return self.placed.odom

    def on_pose_estimate(self, estimate: Pose2D) -> None:
        self.placed.on_pose_estimate(estimate)

    def on_scan(self, scan: Scan) -> None:
        self.scan = scan

    def on_odom(self, odom: Odom) -> tuple[tuple[float, float], EventKind | None]:
        """The command (v [m/s], omega [rad/s]) for this reading and the event due."""
        if self.first_stamp_s is None:
            self.first_stamp_s = odom.stamp_s
        self.tick = max(self.tick, round((odom.stamp_s - self.first_stamp_s) / self.dt_s))
        x, y, theta = self.placed.on_odom(odom)
        points = self.scan.points() if self.scan is not None else np.zeros((0, 2))
        self.bodies = body_offsets(points, self.placed.pose, self.walls)
        command, kind = self.base.control(self.tick, x, y, theta, odom.v, odom.omega, 0,
                                          None, self.bodies)
        if self.carry is not None:
            kind, self.carry = self.carry, None
        if kind is None and self.news and self.base.follower is None:
            kind = EventKind.NEWS
        self.news = False
        return command, kind

    def take(self, route_id: int, waypoints: np.ndarray, wake_ticks: int, append: bool,
             lookahead_m: float, flow: tuple[int, ...] = (),
             tolerance_m: float = 0.0) -> tuple[float, float]:
        """The agent's answer to the event just reported: the base follows it from this
        reading on; the command to send now."""
        self.base.follow(route_id, waypoints, self.tick, wake_ticks, append, lookahead_m,
                         flow, tolerance_m)
        if self.odom is None or self.pose is None:
            return 0.0, 0.0
        x, y, theta = self.pose
        command, kind = self.base.control(self.tick, x, y, theta, self.odom.v,
                                          self.odom.omega, 0, None, self.bodies)
        if kind is not None:
            self.carry = kind
        return command


def odom_is_stale(last_odom_wall_s: float | None, now_wall_s: float,
                  stale_s: float = ODOM_STALE_S) -> bool:
    """No odometry for ``stale_s`` [s] (or none yet): the robot must not move."""
    return last_odom_wall_s is None or now_wall_s - last_odom_wall_s > stale_s
