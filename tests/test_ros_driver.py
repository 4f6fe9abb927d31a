"""The ROS 2 driver of an agent on real zenoh sessions: one command per odometry
reading, bad payloads logged and dropped, a stop when odometry goes stale."""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
import pytest
from conftest import write_map
from rosbags.typesys import Stores, get_typestore

from fleet import bus
from fleet.core.choices import RosKeys
from fleet.core.fleet_scenario import Ros2Settings
from fleet.core.maps import load_map
from fleet.core.robot_base import BaseParams, EventKind
from fleet.ros2.messages import Odom, RosCodec, RosType
from fleet.ros2.ros_bus import RosTopics
from robot_agent.ros_driver import RosDriver, RosRobot

STORE = get_typestore(Stores.ROS2_JAZZY)


@pytest.fixture
def room(tmp_path):
    grey = np.zeros((84, 124), dtype=np.uint8)
    grey[2:82, 2:122] = 254
    return load_map(write_map(tmp_path, grey))


class Robot:
    """The test plays the ROS 2 robot: publishes odometry, hears cmd_vel."""

    def __init__(self, session, settings: Ros2Settings) -> None:
        self.topics = RosTopics(session, settings, "/robot_1")
        self.odom = self.topics.publisher("odom", RosType.ODOMETRY)
        self.lock = threading.Condition()
        self.commands: list[tuple[float, float]] = []
        self.sub = self.topics.subscribe("cmd_vel", RosType.TWIST, self._on_cmd)

    def _on_cmd(self, payload: bytes) -> None:
        msg = STORE.deserialize_cdr(payload, "geometry_msgs/msg/Twist")  # rosbags' own reader
        with self.lock:
            self.commands.append((msg.linear.x, msg.angular.z))
            self.lock.notify_all()

    def wait_commands(self, n: int, deadline_s: float = 10.0) -> list[tuple[float, float]]:
        with self.lock:
            assert self.lock.wait_for(lambda: len(self.commands) >= n, timeout=deadline_s), \
                f"{len(self.commands)} commands, expected {n}"
            return list(self.commands)


@pytest.fixture
def link(loopback_clients):
    """A router, the driver on a client session, the robot on another."""
    return loopback_clients


def wait_matched(*publishers, deadline_s: float = 10.0) -> None:
    """Until every publisher has a subscriber (the subscriptions reached the router)."""
    end = time.monotonic() + deadline_s
    while not all(p.publisher.matching_status.matching for p in publishers):
        assert time.monotonic() < end, "subscribers never matched"
        threading.Event().wait(0.01)


def make_driver(session, room, sim_time: bool, events: list,
                settings: Ros2Settings | None = None):
    def decide(event: bus.EventMsg) -> bus.RouteMsg:
        events.append(event)
        if event.kind == EventKind.WAKE:  # drive 1 m along x
            return bus.RouteMsg(robot="robot_1", seq=event.seq, route_id=1,
                                waypoints=[(2.0, 1.0)])
        return bus.RouteMsg(robot="robot_1", seq=event.seq, route_id=event.route_id)

    ros = RosRobot(settings or Ros2Settings(), "/robot_1", (1.0, 1.0, 0.0), sim_time)
    return RosDriver(session, "robot_1", ros, room, BaseParams(), decide, threading.Event())


@pytest.mark.parametrize("keys", list(RosKeys))
def test_one_command_per_reading_and_bad_payloads_are_dropped(link, room, caplog, keys):
    """For either key mapping (the robot plays rmw_zenoh or zenoh-bridge-ros2dds)."""
    events: list[bus.EventMsg] = []
    settings = Ros2Settings(keys=keys)
    driver = make_driver(link[0], room, True, events, settings)
    robot = Robot(link[1], settings)
    codec = RosCodec()
    driver.start()
    try:
        wait_matched(robot.odom, driver.cmd_pub)
        with caplog.at_level(logging.WARNING, logger="robot_agent"):
            robot.odom.put(codec.encode_odometry(Odom(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)))
            first = robot.wait_commands(1)
            assert events[0].kind == EventKind.WAKE and first[0][0] > 0  # off it goes
            good = codec.encode_odometry(Odom(0.05, 0.0, 0.0, 0.0, 0.0, 0.0))
            for bad in (good[:40], codec.encode_twist(0.1, 0.1),
                        codec.encode_odometry(Odom(0.05, float("nan"), 0.0, 0.0, 0.0, 0.0))):
                robot.odom.put(bad)
            robot.odom.put(good)
            commands = robot.wait_commands(2)
        assert len(commands) == 2 and commands[1][0] > 0  # driving off towards (2, 1)
        assert caplog.text.count("/robot_1/odom: dropped") == 3
        # The pose is the odometry put on the start: x 1 m in the map.
        assert driver.base.pose == pytest.approx((1.0, 1.0, 0.0))
    finally:
        driver.close()


def test_the_robot_is_stopped_when_odometry_goes_stale(link, room, caplog):
    events: list[bus.EventMsg] = []
    driver = make_driver(link[0], room, False, events)
    robot = Robot(link[1], Ros2Settings())
    codec = RosCodec()
    driver.start()
    try:
        wait_matched(robot.odom, driver.cmd_pub)
        with caplog.at_level(logging.WARNING, logger="robot_agent"):
            for k in range(3):
                robot.odom.put(codec.encode_odometry(Odom(k * 0.05, 0.0, 0.0, 0.0, 0.0, 0.0)))
                robot.wait_commands(k + 1)
            t0 = time.monotonic()
            commands = robot.wait_commands(4, deadline_s=5.0)  # nothing more comes in
            waited = time.monotonic() - t0
        assert commands[3] == (0.0, 0.0) and "no odometry" in caplog.text
        assert waited < 2.0
    finally:
        driver.close()
