"""A ROS 2 robot's base on the agent side, in the real simulator: odometry and scans
in as rosbags-serialised payloads, velocity commands out."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import write_map

from fleet.core.maps import load_map
from fleet.core.robot_base import EventKind, RobotBase
from fleet.ros2.messages import Pose2D, RosCodec
from fleet.ros2.ros_base import (
    Frame2D,
    OdomPose,
    RosBase,
    WallMask,
    body_offsets,
    odom_is_stale,
)
from fleet.sim.ros_view import ROS_LIDAR, robot_readings
from fleet.sim.simulator import MovingObstacle, SimConfig, SimRobot, Simulator


@pytest.fixture
def room(tmp_path):
    grey = np.zeros((84, 124), dtype=np.uint8)
    grey[2:82, 2:122] = 254  # a 6 x 4 m room, 5 cm pixels: walls at x 0.1, 6.1, y 0.1, 4.1
    return load_map(write_map(tmp_path, grey))


def drive(sim: Simulator, ros: RosBase, start, ticks: int, codec: RosCodec):
    """Run the ROS base on the simulator's readings for ``ticks``: (tick, event) list."""
    odom_from_map = Frame2D(*start).inverse()
    events = []
    states = sim.snapshot()
    for tick in range(ticks):
        scan, odom = robot_readings(codec, states["a"], odom_from_map, ROS_LIDAR)
        ros.on_scan(codec.decode_scan(scan))
        command, kind = ros.on_odom(codec.decode_odometry(odom))
        if kind is not None:
            events.append((tick, kind))
        states = sim.step({"a": command})
    return events, states


def ros_robot(room, start, obstacles=()):
    sim = Simulator(room, {"a": SimRobot()}, SimConfig(lidar=ROS_LIDAR,
                                                       obstacles=tuple(obstacles)))
    sim.reset(0, {"a": start})
    return sim, RosBase(RobotBase(), WallMask(room), OdomPose(start))


def test_a_route_along_walls_is_driven_to_its_end_as_a_simulated_base_drives_it(room):
    """Walls the route runs along (5 cm off) and ends at are the map's, not bodies: the
    ROS base never holds for them, and takes the ticks the simulator's own base takes."""
    start = (0.5, 0.3, 0.0)
    route = np.array([[5.8, 0.3], [5.8, 3.8], [0.5, 3.8]])
    codec = RosCodec()
    sim, ros = ros_robot(room, start)
    events, _ = drive(sim, ros, start, 40, codec)
    assert [k for _, k in events] == [EventKind.WAKE]  # asked once at start
    ros.take(1, route, 0, False, 0.0)
    events, states = drive(sim, ros, start, 1200, codec)
    assert [k for _, k in events] == [EventKind.DONE]
    assert math.hypot(states["a"].x - 0.5, states["a"].y - 3.8) <= 0.02
    assert not sim.collisions

    native = Simulator(room, {"a": SimRobot()}, SimConfig())
    st = native.reset(0, {"a": start})["a"]
    base = RobotBase()
    base.follow(1, route, 0)
    for tick in range(1200):
        command, kind = base.control(tick, st.x, st.y, st.theta, st.v, st.omega,
                                     st.collisions, st.nearest)
        if kind is not None:
            break
        st = native.step({"a": command})["a"]
    assert kind == EventKind.DONE and abs(tick - events[0][0]) <= 2


def test_a_body_on_the_route_holds_the_robot_short_of_it_then_blocks(room):
    start = (0.5, 2.0, 0.0)
    person = MovingObstacle(radius_m=0.2, waypoints=((3.0, 2.0),))  # stands in the way
    codec = RosCodec()
    sim, ros = ros_robot(room, start, [person])
    drive(sim, ros, start, 1, codec)
    ros.take(1, np.array([[5.5, 2.0]]), 0, False, 0.0)
    events, states = drive(sim, ros, start, 600, codec)
    assert [k for _, k in events] == [EventKind.BLOCKED]
    gap = 3.0 - states["a"].x - 0.2 - 0.15
    assert 0.0 < gap < 0.2 and not sim.collisions


def test_the_bodies_are_what_the_map_does_not_explain(room):
    walls = WallMask(room)
    pose = (1.0, 0.3, 0.0)  # 5 cm of air between the robot and the wall at y = 0.1
    wall_points = np.array([[0.0, -0.2], [0.5, -0.2], [-0.5, -0.2]])  # the wall below
    assert body_offsets(wall_points, pose, walls) == ()
    body_ahead = np.array([[0.6, 0.1], [0.62, 0.1]])  # two returns, one sector
    body_beside = np.array([[0.0, 0.35]])
    found = body_offsets(np.vstack([wall_points, body_beside, body_ahead]), pose, walls)
    # One per sector, nearest first.
    assert np.allclose(found, [(0.0, 0.35), (0.6, 0.1)]) and len(found) == 2
    turned = body_offsets(body_beside, (1.0, 0.3, math.pi / 2), walls)
    assert np.allclose(turned, [(-0.35, 0.0)])  # robot frame turned to the map frame
    assert body_offsets(np.array([[1.5, 0.0]]), pose, walls) == ()  # out of range


def test_odometry_is_anchored_on_the_start_and_re_anchored_on_a_pose_estimate(room):
    start = (2.0, 1.0, math.pi / 2)
    frame = Frame2D.map_from_odom(start, (0.0, 0.0, 0.0))
    assert frame.apply(1.0, 0.0, 0.0) == pytest.approx((2.0, 2.0, math.pi / 2))
    assert frame.compose(frame.inverse()).apply(0.3, 0.4, 0.5) == pytest.approx((0.3, 0.4, 0.5))

    codec = RosCodec()
    sim, ros = ros_robot(room, start)
    drive(sim, ros, start, 1, codec)
    assert ros.pose == pytest.approx(start)
    ros.on_pose_estimate(Pose2D(0.0, 2.1, 1.05, math.pi / 2 + 0.1))  # amcl says: elsewhere
    assert ros.pose == pytest.approx((2.1, 1.05, math.pi / 2 + 0.1))
    drive(sim, ros, start, 1, codec)  # the next reading keeps the correction
    assert ros.pose == pytest.approx((2.1, 1.05, math.pi / 2 + 0.1))


def test_odometry_goes_stale():
    assert odom_is_stale(None, 5.0)
    assert not odom_is_stale(5.0, 5.4) and odom_is_stale(5.0, 5.6)


def test_the_tracker_writes_rows_on_the_fleets_clock():
    from fleet.track.odom_tracker import OdomTracker

    tracker = OdomTracker({"a": (1.0, 1.0, 0.0), "b": (2.0, 2.0, 0.0)}, dt_s=0.05,
                          batch_ticks=4)
    assert tracker.advance([]) == []  # nothing heard: no clock yet
    tracker.on_pose("a", 100.0, (1.0, 1.0, 0.0))  # the fleet's clock starts here
    tracker.on_pose("a", 100.17, (1.1, 1.0, 0.0))
    batches = tracker.advance(["b"])  # rows at 0, .05, .10, .15: one batch of four
    assert len(batches) == 1 and batches[0].tick == 4 and batches[0].seen == {}
    assert batches[0].lost == ["b"]
    assert [row[0] for row in batches[0].rows["a"]] == pytest.approx([0.0, 0.05, 0.1, 0.15])
    assert batches[0].rows["b"][-1] == (pytest.approx(0.15), 2.0, 2.0, 0.0)  # unheard: start
    assert batches[0].rows["a"][-1][1] == 1.1  # the newest pose heard
    tracker.on_pose("zz", 101.0, (0.0, 0.0, 0.0))  # not a robot of the fleet: ignored
    tracker.on_pose("b", 100.21, (2.5, 2.0, 0.0))
    assert tracker.advance([]) == [] and tracker.tick == 5  # the row at 0.20 s
    final = tracker.take_batch([], final=True)
    assert final.final and final.rows["b"] == [(pytest.approx(0.2), 2.5, 2.0, 0.0)]


def test_odometry_heard_late_is_placed_from_the_odom_origin():
    """The tracker may start listening after an agent has driven its robot: the first
    reading it hears is not the robot standing on its start, and must not be taken for
    it (CI once saw every intent of that robot refused as far from its track)."""
    from fleet.ros2.messages import Odom
    from fleet.ros2.ros_base import OdomPose

    start = (2.0, 1.0, math.pi / 2)
    late = OdomPose(start)
    assert late.on_odom(Odom(30.0, 1.0, 0.0, 0.0, 0.3, 0.0)) == pytest.approx(
        (2.0, 2.0, math.pi / 2))  # 1 m along odom x: 1 m north of the start
    early = OdomPose(start)
    early.on_odom(Odom(0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert early.on_odom(Odom(30.0, 1.0, 0.0, 0.0, 0.3, 0.0)) == late.pose
