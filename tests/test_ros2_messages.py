"""ROS 2 messages and keys as the fleet writes them, checked with rosbags' own
(de)serialiser and against rmw_zenoh's and zenoh-bridge-ros2dds's key layouts."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore
from zenoh.ext import Int64, z_serialize

from fleet.core.choices import RosDistro, RosKeys
from fleet.ros2.keys import (
    HASH_NOT_SUPPORTED,
    Attachment,
    RosKeyError,
    data_key,
    dds_type_name,
    subscription_key,
    topic_name,
)
from fleet.ros2.messages import Odom, Pose2D, RosCodec, RosMessageError, RosType, Scan, yaw_of

STORE = get_typestore(Stores.ROS2_JAZZY)
TWIST_HASH = "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"


@pytest.fixture(scope="module")
def codec() -> RosCodec:
    return RosCodec()


def test_rmw_zenoh_keys_carry_domain_topic_dds_type_and_hash():
    topic = topic_name("/robot_1", "cmd_vel")
    assert topic == "/robot_1/cmd_vel"
    assert topic_name("robot_1/", "/coverage_map") == "/coverage_map"  # absolute topic
    assert dds_type_name("nav_msgs/msg/Odometry") == "nav_msgs::msg::dds_::Odometry_"
    assert data_key(RosKeys.RMW_ZENOH, 7, topic, "geometry_msgs/msg/Twist") == \
        f"7/robot_1/cmd_vel/geometry_msgs::msg::dds_::Twist_/{TWIST_HASH}"
    assert data_key(RosKeys.RMW_ZENOH, 0, topic, "geometry_msgs/msg/Twist",
                    RosDistro.HUMBLE).endswith("/" + HASH_NOT_SUPPORTED)
    # A subscriber hears a publisher of any distribution.
    assert subscription_key(RosKeys.RMW_ZENOH, 0, "/robot_1/odom", "nav_msgs/msg/Odometry") \
        == "0/robot_1/odom/nav_msgs::msg::dds_::Odometry_/*"


def test_bridge_keys_are_the_topic_name():
    for make in (data_key, subscription_key):
        assert make(RosKeys.ROS2DDS, 3, "/robot_2/odom", "nav_msgs/msg/Odometry") == "robot_2/odom"


@pytest.mark.parametrize("bad", ["/robot 1", "/1robot", "/a//b", "/a/b-c"])
def test_a_bad_topic_name_is_refused_with_one_line(bad):
    with pytest.raises(RosKeyError, match="not a ROS 2 topic name"):
        topic_name(bad, "odom")


def test_the_attachment_is_rmw_zenohs_current_layout_and_the_legacy_one_is_read():
    gid = bytes(range(16))
    raw = Attachment(0x0102030405060708, 42, gid).encode()
    assert len(raw) == 33
    assert raw[:8] == bytes([8, 7, 6, 5, 4, 3, 2, 1])  # int64 little-endian
    assert raw[8:16] == (42).to_bytes(8, "little")
    assert raw[16] == 16 and raw[17:] == gid  # the gid as a sized byte sequence
    assert Attachment.decode(raw) == Attachment(0x0102030405060708, 42, gid)
    legacy = z_serialize(("sequence_number", Int64(5), "source_timestamp", Int64(9),
                          "source_gid", gid)).to_bytes()
    assert len(legacy) == 77
    assert Attachment.decode(legacy) == Attachment(5, 9, gid)
    for bad in (b"", raw[:-1], legacy[:-3], b"\xff" * 77, bytes(33)):
        with pytest.raises(RosKeyError):
            Attachment.decode(bad)


def test_odometry_is_what_rosbags_reads_and_reads_what_rosbags_writes(codec):
    raw = codec.encode_odometry(Odom(12.25, 1.5, -2.0, 2.5, 0.2, -0.4))
    msg = STORE.deserialize_cdr(raw, "nav_msgs/msg/Odometry")
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 250_000_000)
    assert (msg.header.frame_id, msg.child_frame_id) == ("odom", "base_link")
    q = msg.pose.pose.orientation  # yaw about z (z up): (0, 0, sin(yaw/2), cos(yaw/2))
    assert (q.x, q.y) == (0, 0) and q.z == pytest.approx(math.sin(1.25))
    assert q.w == pytest.approx(math.cos(1.25))
    assert (msg.pose.pose.position.x, msg.pose.pose.position.y) == (1.5, -2.0)
    assert msg.twist.twist.linear.x == 0.2 and msg.twist.twist.angular.z == -0.4

    t = STORE.types
    written = t["nav_msgs/msg/Odometry"](
        header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=3,
                                                                               nanosec=5),
                                        frame_id="odom"),
        child_frame_id="base_footprint",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](
            pose=t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=4.0, y=5.0, z=0.0),
                orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=-1.0, w=0.0)),
            covariance=np.zeros(36)),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](
                linear=t["geometry_msgs/msg/Vector3"](x=0.1, y=0.0, z=0.0),
                angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.3)),
            covariance=np.zeros(36)))
    odom = codec.decode_odometry(STORE.serialize_cdr(written, "nav_msgs/msg/Odometry"))
    assert odom.stamp_s == pytest.approx(3 + 5e-9)
    assert (odom.x, odom.y, odom.v, odom.omega) == (4.0, 5.0, 0.1, 0.3)
    assert abs(abs(odom.yaw) - math.pi) < 1e-12 and odom.child_frame_id == "base_footprint"


def test_bad_payloads_are_refused_with_one_line(codec):
    raw = codec.encode_odometry(Odom(1.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    twist = codec.encode_twist(0.1, 0.2)
    nan_pose = codec.encode_odometry(Odom(1.0, math.nan, 0.0, 0.0, 0.0, 0.0))
    for bad, why in ((raw[:60], "not a nav_msgs/msg/Odometry"), (b"", "not a"),
                     (twist, "not a nav_msgs/msg/Odometry"), (nan_pose, "NaN")):
        with pytest.raises(RosMessageError, match=why):
            codec.decode_odometry(bad)
    with pytest.raises(RosMessageError):
        yaw_of(0.0, 0.0, 0.0, 0.0)
    with pytest.raises(RosMessageError, match="NaN"):
        codec.decode_twist(codec.encode_twist(math.inf, 0.0))


def test_commands_are_twists_or_stamped_twists(codec):
    msg = STORE.deserialize_cdr(codec.encode_twist(0.25, -0.5), "geometry_msgs/msg/Twist")
    assert (msg.linear.x, msg.linear.y, msg.angular.z) == (0.25, 0.0, -0.5)
    raw = codec.encode_twist(0.25, -0.5, stamped=True, stamp_s=7.5)
    msg = STORE.deserialize_cdr(raw, "geometry_msgs/msg/TwistStamped")
    assert msg.header.stamp.sec == 7 and msg.header.frame_id == "base_link"
    assert codec.decode_twist(raw, stamped=True) == (0.25, -0.5)


def test_scan_returns_are_placed_in_the_robot_frame(codec):
    ranges = np.array([1.0, np.inf, np.nan, 0.01, 2.0, 9.0])
    raw = codec.encode_scan(Scan(2.0, -math.pi / 2, math.pi / 4, 0.05, 3.5, ranges))
    msg = STORE.deserialize_cdr(raw, "sensor_msgs/msg/LaserScan")
    assert msg.angle_max == pytest.approx(-math.pi / 2 + 5 * math.pi / 4)
    scan = codec.decode_scan(raw)
    # Beam 0 at -90 degrees (to the right: y < 0), beam 4 at +90 (to the left); inf,
    # NaN, below range_min and beyond range_max are no returns.
    assert scan.points() == pytest.approx(np.array([[0.0, -1.0], [0.0, 2.0]]), abs=1e-6)


def test_an_occupancy_grid_starts_at_its_bottom_row(codec):
    values = np.full((3, 4), -1, dtype=np.int8)
    values[0, 0] = 100  # the top-left cell of the image
    values[2, 3] = 0  # its bottom-right cell
    raw = codec.encode_grid(5.0, values, 0.3, (1.0, 2.0, 0.0))
    msg = STORE.deserialize_cdr(raw, "nav_msgs/msg/OccupancyGrid")
    assert (msg.info.width, msg.info.height) == (4, 3)
    assert msg.info.resolution == pytest.approx(0.3) and msg.header.frame_id == "map"
    assert (msg.info.origin.position.x, msg.info.origin.position.y) == (1.0, 2.0)
    data = np.asarray(msg.data).reshape(3, 4)  # row 0 is y = origin (the bottom)
    assert data[2, 0] == 100 and data[0, 3] == 0 and (data == -1).sum() == 10


def test_pose_estimates_round_trip(codec):
    pose = codec.decode_pose(codec.encode_pose(Pose2D(1.0, 3.0, 4.0, -0.5)))
    assert (pose.x, pose.y, pose.frame_id) == (3.0, 4.0, "map")
    assert pose.yaw == pytest.approx(-0.5)
    assert RosType.POSE_WITH_COVARIANCE_STAMPED == "geometry_msgs/msg/PoseWithCovarianceStamped"


def test_the_grids_put_every_coverage_cell_where_its_anchor_is(codec):
    from conftest import SMALL_MAP

    from fleet.core.fleet_world import build_world
    from fleet.core.footprint import RobotSpec
    from fleet.core.maps import load_map
    from fleet.ros2.grids import coverage_values, grid_frame, region_values

    world = build_world(load_map(SMALL_MAP), RobotSpec(0.15), "center")
    covered = np.zeros(world.n_cells, dtype=bool)
    covered[::3] = True
    frame = grid_frame(world)
    raw = codec.encode_grid(1.0, coverage_values(world, covered), frame.resolution_m,
                            frame.origin)
    msg = STORE.deserialize_cdr(raw, "nav_msgs/msg/OccupancyGrid")
    data = np.asarray(msg.data).reshape(msg.info.height, msg.info.width)
    assert (data >= 0).sum() == world.n_cells and (data == 100).sum() == covered.sum()
    for cell in range(0, world.n_cells, 17):  # ROS's (row from the bottom, col) of the anchor
        x, y = world.anchor_xy(cell)
        row = int((y - msg.info.origin.position.y) / msg.info.resolution)
        col = int((x - msg.info.origin.position.x) / msg.info.resolution)
        assert data[row, col] == (100 if covered[cell] else 0)
    owner = np.arange(world.n_cells) % 3 - 1  # -1: nobody's
    regions = region_values(world, owner, 3)
    assert set(np.unique(regions)) == {-1, 33, 66}
    assert (regions == -1).sum() == (world.grid.index < 0).sum() + (owner == -1).sum()
