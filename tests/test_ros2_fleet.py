"""`fleet up --ros2` end to end: every robot driven through ROS 2 messages over zenoh
(real processes), with what the fleet publishes read back by rosbags on the keys
rmw_zenoh and zenoh-bridge-ros2dds define."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading

import msgspec
import numpy as np
import pytest
import zenoh
from conftest import room, write_map
from rosbags.typesys import Stores, get_typestore
from test_fleet_runtime import check_record, client, no_process_left, run_to_end, scenario_for
from zenoh.ext import HistoryConfig, declare_advanced_subscriber

from fleet import bus
from fleet.core.choices import RosKeys
from fleet.core.fleet_scenario import Ros2Settings
from fleet.core.fleet_world import build_world
from fleet.core.maps import load_map
from fleet.ros2.grids import grid_frame
from fleet.ros2.keys import Attachment
from fleet.ros2.messages import RosType
from fleet.ros2.ros_bus import RosTopics
from fleet.run.up import launch, stop_all

STORE = get_typestore(Stores.ROS2_JAZZY)
TWIST_HASH = "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
GRID_HASH = "RIHS01_8d348150c12913a31ee0ec170fbf25089e4745d17035792a1ba94d6f0bc0cfc7"


class Listener:
    """A ROS 2 bystander on the fleet's router: keeps what comes on a few keys."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.samples: dict[str, list[tuple[str, bytes, bytes | None]]] = {}
        self.session = None
        self.subs = []

    def listen(self, endpoint: str, keys: dict[str, str]) -> None:
        self.session = client(endpoint)
        for name, key_expr in keys.items():
            self.samples[name] = []
            self.subs.append(self.session.declare_subscriber(key_expr, self._keep(name)))

    def _keep(self, name: str):
        def on_sample(sample) -> None:
            attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
            with self.lock:
                if len(self.samples[name]) < 5000:
                    self.samples[name].append((str(sample.key_expr), sample.payload.to_bytes(),
                                               attachment))
        return on_sample

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        if self.session is not None:
            self.session.close()


@pytest.mark.parametrize("keys", [RosKeys.RMW_ZENOH])  # ros2dds keys: test_ros_driver.py
def test_fleet_up_over_ros2_covers_the_floor_through_ros_messages(tmp_path, keys):
    out = tmp_path / "run"
    scenario = msgspec.structs.replace(scenario_for(out, k=2), ros2=Ros2Settings(keys=keys))
    if keys == RosKeys.RMW_ZENOH:
        watched = {"cmd_vel": "0/robot_1/cmd_vel/geometry_msgs::msg::dds_::Twist_/*",
                   "odom": "0/robot_2/odom/nav_msgs::msg::dds_::Odometry_/*",
                   "grid": "0/coverage_map/nav_msgs::msg::dds_::OccupancyGrid_/*"}
    else:
        watched = {"cmd_vel": "robot_1/cmd_vel", "odom": "robot_2/odom", "grid": "coverage_map"}
    listener = Listener()
    try:
        procs = run_to_end(scenario, out, during=lambda e: listener.listen(e, watched))
    finally:
        listener.close()
    assert no_process_left(str(out / "scenario.json"))
    result = check_record(out)  # no wall overlaps, centres never closer than two radii
    record = result["record"]
    assert record["completed"] is True and result["coverage"] >= 95.0
    sim_log = (out / "sim.log").read_text()
    assert re.search(r"\b0 contacts", sim_log) and "robots on ROS 2" in sim_log
    logs = "".join((out / f"{n}.log").read_text() for n in procs)
    assert "Traceback" not in logs and "dropped" not in logs

    s = listener.samples
    assert len(s["cmd_vel"]) > 100 and len(s["odom"]) > 100 and s["grid"]
    key, _, attachment = s["cmd_vel"][-1]
    grid_key = s["grid"][-1][0]
    if keys == RosKeys.RMW_ZENOH:
        assert key == f"0/robot_1/cmd_vel/geometry_msgs::msg::dds_::Twist_/{TWIST_HASH}"
        assert grid_key == f"0/coverage_map/nav_msgs::msg::dds_::OccupancyGrid_/{GRID_HASH}"
        seqs = [Attachment.decode(a).sequence_number for _, _, a in s["cmd_vel"]]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)  # one publisher's count
    else:
        assert (key, grid_key) == ("robot_1/cmd_vel", "coverage_map") and attachment is None
    twists = [STORE.deserialize_cdr(p, "geometry_msgs/msg/Twist") for _, p, _ in s["cmd_vel"]]
    v = np.array([t.linear.x for t in twists])
    w = np.array([t.angular.z for t in twists])
    # Forwards at up to the drive limit; backwards only up short legs, within it too.
    assert v.max() > 0.25 and np.abs(v).max() <= 0.3 + 1e-9 and (v < -1e-9).mean() < 0.2
    assert np.abs(w).max() > 0.5 and all(t.linear.y == 0 and t.angular.x == 0 for t in twists)
    odoms = [STORE.deserialize_cdr(p, "nav_msgs/msg/Odometry") for _, p, _ in s["odom"]]
    stamps = [o.header.stamp.sec + o.header.stamp.nanosec * 1e-9 for o in odoms]
    assert np.all(np.diff(stamps) > 0) and odoms[0].header.frame_id == "odom"

    grid = STORE.deserialize_cdr(s["grid"][-1][1], "nav_msgs/msg/OccupancyGrid")
    world = build_world(load_map(scenario.map), scenario.robot,
                        scenario.start(scenario.robot_ids[0])[:2])
    frame = grid_frame(world)
    assert grid.header.frame_id == "map"
    assert grid.info.resolution == pytest.approx(frame.resolution_m, rel=1e-6)
    assert (grid.info.origin.position.x, grid.info.origin.position.y) == pytest.approx(
        frame.origin[:2])
    data = np.asarray(grid.data).reshape(grid.info.height, grid.info.width)
    assert set(np.unique(data)) <= {-1, 0, 100}
    assert (data >= 0).sum() == world.n_cells
    # The last grid shows nearly all cells covered (the coordinator's own figure).
    assert (data == 100).sum() >= 0.95 * world.n_cells
    # Row 0 of the grid is the bottom of the map image: the cell of the lowest start.
    low = min(scenario.robot_ids, key=lambda r: scenario.start(r)[1])
    x, y = scenario.start(low)[:2]
    col = int((x - frame.origin[0]) / frame.resolution_m)
    row = int((y - frame.origin[1]) / frame.resolution_m)
    assert data[row, col] == 100  # where a robot started is covered
    assert json.loads((out / "scenario.json").read_text())["ros2"]["keys"] == keys


def test_a_late_subscriber_gets_the_last_grid():
    """Latched (transient-local) topics: a subscriber that comes after the last
    publication still gets it, as an RViz 2 started late would."""
    endpoint = f"tcp/127.0.0.1:{bus.free_port()}"
    router = zenoh.open(bus.session_config("router", listen=[endpoint], timestamping=True))
    late = zenoh.open(bus.session_config("client", connect=[endpoint]))
    try:
        pub = RosTopics(router, Ros2Settings()).publisher("/coverage_map",
                                                         RosType.OCCUPANCY_GRID, latched=True)
        pub.put(b"first")
        pub.put(b"last")
        got = threading.Event()
        heard: list[bytes] = []

        def on_sample(sample) -> None:
            heard.append(sample.payload.to_bytes())
            got.set()

        sub = declare_advanced_subscriber(
            late, "0/coverage_map/nav_msgs::msg::dds_::OccupancyGrid_/*", on_sample,
            history=HistoryConfig(detect_late_publishers=True))
        assert got.wait(10.0)
        assert heard == [b"last"]
        sub.undeclare()
    finally:
        late.close()
        router.close()


def test_real_robots_are_followed_from_their_odometry(tmp_path):
    """`fleet up --real-robots`: no simulator in the fleet; the robots are ROS 2 robots
    out on the network (here `fleet sim --robots-only`, paced at 10x, which knows no
    fleet keys), `fleet track` follows their odometry for the coordinator and each agent
    drives its robot on the wall clock.  The run completes as a simulated one does."""
    out = tmp_path / "run"
    # A 3 m x 2.5 m room: paced at 10x, the small map's run took 50 s of the suite.
    room_map = write_map(tmp_path, room(54, 64))
    scenario = msgspec.structs.replace(scenario_for(out, k=2, map_path=room_map),
                                       ros2=Ros2Settings(), speed=10.0)
    endpoint = f"tcp/127.0.0.1:{bus.free_port()}"
    procs, _ = launch(scenario, out, real_robots=True, endpoint=endpoint)
    assert "sim" not in procs and "track" in procs
    with (tmp_path / "robots.log").open("w") as log:
        robots = subprocess.Popen(
            [sys.executable, "-m", "fleet.cli", "sim", "--robots-only", "--scenario",
             str(out / "scenario.json"), "--connect", endpoint],
            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        assert procs["coordinator"].wait(timeout=300) == 0
        for name, p in procs.items():
            assert p.wait(timeout=30) == 0, f"{name} exited with {p.returncode}"
    finally:
        stop_all(procs)
        os.killpg(robots.pid, signal.SIGTERM)
        assert robots.wait(timeout=30) == 0
    result = check_record(out, simulated=False)  # the robots' own simulator is not the fleet's
    record = result["record"]
    assert record["completed"] is True and result["coverage"] >= 95.0
    robots_log = (tmp_path / "robots.log").read_text()
    assert re.search(r"robots stopped at t=\S+ s \(stopped\); 0 contacts", robots_log)
    logs = "".join((out / f"{n}.log").read_text() for n in procs)
    assert "tracking 2 ROS 2 robots" in logs and "Traceback" not in logs
    assert "dropped" not in logs
    assert no_process_left(str(out / "scenario.json"))
