"""A ROS 2 robot's driver in its agent (``robot-agent run --robot ros2``): the robot base
(``fleet.ros2.ros_base.RosBase``) wired to the robot's topics.

Recipe: (1) subscribe to ``odom``, ``scan`` and ``amcl_pose`` under the robot's
namespace (2) for each odometry reading, newest first (older ones waiting are
skipped): give the base the routes the brain has answered, run it, and hand an event
to the brain (``decide``) (3) publish one ``cmd_vel`` per reading (4) in wall-clock
mode, when odometry has not come for ODOM_STALE_S, publish a stop (once per lapse) and
say so.

Under a lockstep simulator's clock (``sim_time``) the simulator waits for each
command, so the brain decides at once and its route drives the robot in the same
reading; nothing goes stale, as the robot's time stands still with its odometry.  On
wall-clock time (a real robot, a paced simulator) the brain decides on a thread of its
own while the base keeps commanding the robot: a decision that takes a while must not
leave the robot driving on the last command unwatched.

Bad payloads (a wrong type on a topic, truncated CDR, NaN poses) are logged and
dropped.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fleet import bus
from fleet.core.fleet_scenario import Ros2Settings
from fleet.core.maps import OccupancyMap
from fleet.core.robot_base import BaseParams, EventKind, RobotBase
from fleet.ros2.messages import Odom, RosCodec, RosType, decoded
from fleet.ros2.ros_base import ODOM_STALE_S, OdomPose, RosBase, WallMask, odom_is_stale
from fleet.ros2.ros_bus import RosTopics

log = logging.getLogger("robot_agent")


@dataclass(frozen=True)
class RosRobot:
    """How an agent reaches its ROS 2 robot.

    Attributes:
        settings: key mapping, domain, distribution, Twist or TwistStamped.
        namespace: the robot's topic namespace, e.g. ``/robot_1``.
        start: the map pose of the robot's odometry origin (x [m], y [m], theta [rad]).
        sim_time: odometry stamps are a simulator's clock (no wall-clock staleness).
    """

    settings: Ros2Settings
    namespace: str
    start: tuple[float, float, float]
    sim_time: bool = False


class RosDriver:
    """The base of one ROS 2 robot, driven from its odometry callback thread."""

    def __init__(self, session, robot: str, ros: RosRobot, occ: OccupancyMap,
                 params: BaseParams, decide: Callable[[bus.EventMsg], bus.RouteMsg],
                 stop: threading.Event) -> None:
        self.robot = robot
        self.ros = ros
        self.codec = RosCodec()
        self.decide = decide
        self.stop = stop
        self.base = RosBase(RobotBase(params), WallMask(occ), OdomPose(ros.start),
                            params.controller.dt_s)
        self.lock = threading.Condition()
        self.pending: Odom | None = None
        self.last_odom_wall: float | None = None
        self.stopped_stale = False
        self.seq = 0
        self.readings = 0
        self.questions: queue.Queue[bus.EventMsg] = queue.Queue()  # wall-clock mode
        self.answers: deque[bus.RouteMsg] = deque()
        topics = RosTopics(session, ros.settings, ros.namespace)
        self.stamped = ros.settings.cmd_vel_stamped
        twist = RosType.TWIST_STAMPED if self.stamped else RosType.TWIST
        self.cmd_pub = topics.publisher("cmd_vel", twist)
        self.subs = [  # (1)
            topics.subscribe("odom", RosType.ODOMETRY, self._on_odom),
            topics.subscribe("scan", RosType.LASER_SCAN, self._on_scan),
            topics.subscribe("amcl_pose", RosType.POSE_WITH_COVARIANCE_STAMPED,
                             self._on_pose),
        ]
        self.threads = [threading.Thread(target=self._run, name=f"{robot}-ros-base",
                                         daemon=True)]
        if not ros.sim_time:
            self.threads.append(threading.Thread(target=self._think, name=f"{robot}-brain",
                                                 daemon=True))

    def start(self) -> None:
        for t in self.threads:
            t.start()

    def close(self) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(timeout=5.0)
        for s in self.subs:
            s.undeclare()

    def news(self) -> None:
        """The coordinator changed this robot's work: a robot standing still hears."""
        with self.lock:
            self.base.news = True

    # -- callbacks (zenoh threads): decode, check, hand over ------------------------------
    def _decoded(self, topic: str, decode, payload: bytes):
        return decoded(decode, payload, f"{self.ros.namespace}/{topic}", log)

    def _on_odom(self, payload: bytes) -> None:
        odom = self._decoded("odom", self.codec.decode_odometry, payload)
        if odom is not None:
            with self.lock:
                self.pending = odom
                self.last_odom_wall = time.monotonic()
                self.lock.notify_all()

    def _on_scan(self, payload: bytes) -> None:
        scan = self._decoded("scan", self.codec.decode_scan, payload)
        if scan is not None:
            with self.lock:
                self.base.on_scan(scan)

    def _on_pose(self, payload: bytes) -> None:
        pose = self._decoded("amcl_pose", self.codec.decode_pose, payload)
        if pose is not None:
            with self.lock:
                self.base.on_pose_estimate(pose)

    # -- the driver thread ---------------------------------------------------------------
    def _send(self, command: tuple[float, float], stamp_s: float) -> None:
        v, omega = command
        self.cmd_pub.put(self.codec.encode_twist(v, omega, self.stamped, stamp_s))

    def _run(self) -> None:
        while not self.stop.is_set():
            with self.lock:
                self.lock.wait_for(lambda: self.pending is not None or self.stop.is_set(),
                                   timeout=ODOM_STALE_S / 5)
                odom, self.pending = self.pending, None
                stale = (not self.ros.sim_time and self.readings > 0
                         and odom_is_stale(self.last_odom_wall, time.monotonic()))
            if odom is None:
                if stale and not self.stopped_stale:  # (4)
                    log.warning("%s: no odometry for %.1f s: stopping the robot",
                                self.robot, ODOM_STALE_S)
                    self._send((0.0, 0.0), time.time())
                    self.stopped_stale = True
                continue
            self.stopped_stale = False
            self._send(self._step(odom), odom.stamp_s)  # (2), (3)

    def _step(self, odom: Odom) -> tuple[float, float]:
        with self.lock:
            while self.answers:  # (2) answered since the last reading (wall-clock mode)
                self._follow(self.answers.popleft())
            command, kind = self.base.on_odom(odom)
            self.readings += 1
        if kind is None:
            return command
        event = self._event(kind)
        if not self.ros.sim_time:
            self.questions.put(event)
            return command
        route = self.decide(event)
        with self.lock:
            return self.base.take(route.route_id, waypoints_of(route), route.wake_ticks,
                                  route.append, route.lookahead_m, tuple(route.flow),
                                  route.tolerance_m)

    def _event(self, kind: EventKind) -> bus.EventMsg:
        base = self.base
        x, y, theta = base.pose
        self.seq += 1
        base.base.wake_tick = None  # asked now: its answer says when to ask again
        return bus.EventMsg(robot=self.robot, seq=self.seq, tick=base.tick,
                            t=base.tick * base.dt_s, kind=kind, route_id=base.base.route_id,
                            x=x, y=y, theta=theta)

    def _follow(self, route: bus.RouteMsg) -> None:
        self.base.base.follow(route.route_id, waypoints_of(route), self.base.tick,
                              route.wake_ticks, route.append, route.lookahead_m,
                              tuple(route.flow), route.tolerance_m)

    def _think(self) -> None:
        """The brain's thread (wall-clock mode): events in, routes out, in order."""
        while not self.stop.is_set():
            try:
                event = self.questions.get(timeout=0.1)
            except queue.Empty:
                continue
            route = self.decide(event)
            with self.lock:
                self.answers.append(route)


def waypoints_of(route: bus.RouteMsg) -> np.ndarray:
    return np.array(route.waypoints, dtype=float).reshape(-1, 2)
