"""Turns driven through: corner speeds, the cut the robot makes, the chord check, and the
offline timing against the simulated robot base."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from conftest import write_map

from fleet.core.cornering import (
    CORNER_CUT_M,
    FLOW_MAX_RAD,
    corner_speed,
    flow_vertices,
    turn_angles,
)
from fleet.core.footprint import blocked_with_border
from fleet.core.geometry import _point_segment_dist2, segment_is_clear
from fleet.core.kinematics import DriveLimits
from fleet.core.maps import FREE, OCCUPIED, load_map
from fleet.core.robot_base import EventKind, RobotBase
from fleet.core.trajectory import STRAIGHT_RAD, timed_trajectory
from fleet.sim.simulator import SimConfig, SimRobot, Simulator


@pytest.fixture
def room(tmp_path):
    grey = np.zeros((84, 124), dtype=np.uint8)
    grey[2:82, 2:122] = 254  # a 6 x 4 m room, 5 cm pixels
    return load_map(write_map(tmp_path, grey))


def arc(n: int, turn: float, step_m: float, start=(1.0, 1.0)) -> np.ndarray:
    """A polyline of ``n`` segments of ``step_m``, turning left by ``turn`` at each vertex."""
    pts = [np.array(start)]
    heading = 0.0
    for _ in range(n):
        pts.append(pts[-1] + step_m * np.array([math.cos(heading), math.sin(heading)]))
        heading += turn
    return np.array(pts)


def drive(room, route: np.ndarray, flow: tuple[int, ...]):
    """Rows (t, x, y, theta, v) of one robot base driving ``route`` from its start."""
    sim = Simulator(room, {"a": SimRobot()}, SimConfig())
    d = route[1] - route[0]
    states = sim.reset(0, {"a": (route[0, 0], route[0, 1], math.atan2(d[1], d[0]))})
    base = RobotBase()
    base.follow(1, route[1:], 0, flow=tuple(k - 1 for k in flow))
    rows = []
    for tick in range(20_000):
        st = states["a"]
        rows.append((st.t, st.x, st.y, st.theta, st.v))
        command, kind = base.control(tick, st.x, st.y, st.theta, st.v, st.omega,
                                     st.collisions, st.nearest)
        if kind is not None:
            assert kind == EventKind.DONE
            break
        states = sim.step({"a": command})
    assert not sim.collisions
    return np.array(rows)


def deviation(rows: np.ndarray, route: np.ndarray) -> np.ndarray:
    """Each row's distance [m] from the route polyline."""
    return np.array([min(math.sqrt(_point_segment_dist2(x, y, *route[k], *route[k + 1]))
                         for k in range(len(route) - 1)) for x, y in rows[:, 1:3]])


def test_corner_speeds_fall_with_the_turn_and_stop_beyond_the_flow_limit():
    lim = DriveLimits()
    speeds = [corner_speed(t, 1.0, 1.0, lim) for t in (0.05, 0.1, 0.2, 0.4, 0.6)]
    assert speeds[0] == lim.max_speed_mps
    assert all(a >= b for a, b in itertools.pairwise(speeds)) and speeds[-1] > 0
    assert corner_speed(FLOW_MAX_RAD + 0.01, 1.0, 1.0, lim) == 0.0
    assert corner_speed(math.pi / 2, 1.0, 1.0, lim) == 0.0  # a lane's quarter turn stops
    # Short segments: the turn window fits in a quarter of each; a few centimetres stop.
    lag = math.sqrt(0.2 / lim.max_angular_accel_rps2)
    assert corner_speed(0.2, 0.12, 1.0, lim) == pytest.approx(0.03 / lag)
    assert corner_speed(0.2, 0.04, 1.0, lim) == 0.0


@pytest.mark.parametrize("turn", [0.1, 0.3, 0.5])
def test_a_robot_drives_through_marked_turns_within_the_corner_cut(room, turn):
    route = arc(8, turn, 0.3)
    inner = tuple(range(1, len(route) - 1))
    flowing = drive(room, route, inner)
    stopping = drive(room, route, ())
    # Never stops between its first waypoint (the route's first leg starts wherever the
    # robot stands: a stop) and its end, and is faster than stopping.
    first = np.argmax(np.hypot(*(flowing[:, 1:3] - route[1]).T) < 0.03)
    t0 = flowing[first, 0] + 1.0
    moving = flowing[(flowing[:, 0] > t0) & (flowing[:, 0] < flowing[-1, 0] - 1.0)]
    assert moving[:, 4].min() > 0.02
    assert flowing[-1, 0] < stopping[-1, 0]
    # Off the path by at most the cut (the controller's few mm of heading error besides).
    assert deviation(flowing, route).max() <= CORNER_CUT_M + 0.003
    # The timing `fleet plan` uses agrees with the drive within 8 % (measured: 6, 0.2 and
    # 7 % for turns of 0.1, 0.3 and 0.5 rad; over whole plans 1-4 %).
    flow = np.zeros(len(route), dtype=bool)
    flow[2:-1] = True  # the base stops at its first waypoint
    timed = timed_trajectory(route, DriveLimits(), flow=flow)
    assert timed[-1, 0] == pytest.approx(flowing[-1, 0], rel=0.08)


def test_a_turn_whose_corner_cut_would_touch_a_wall_is_not_driven_through(room):
    """A route that bends round a wall corner with the footprint just clear of it: the
    cut of the corner would touch the wall, so the bend is a stop; in the open the same
    bend may be driven through."""
    res = room.resolution_m
    blocked = blocked_with_border(room.free)
    r_px = 0.15 / res + 0.02
    # In the open: a bend of 0.3 rad.
    open_route = np.array([[40.0, 20.0], [40.0, 40.0], [40.0 - 20 * math.tan(0.3), 60.0]])
    marks = flow_vertices(open_route, blocked, r_px, res, DriveLimits(), STRAIGHT_RAD)
    assert marks.tolist() == [False, True, False]
    # Round a wall corner: a block above the route; the route comes down from the left,
    # bends 2 px before the block's lower-left corner and runs on under it 2.5 mm clear,
    # turning towards the block by 0.3 rad.
    walled = room.classes.copy()
    walled[2:36, 60:122] = OCCUPIED
    blocked = blocked_with_border(walled == FREE)
    vertex = np.array([36.0 + r_px + 0.05, 58.0])
    bend = np.array([vertex - 20 * np.array([math.sin(0.3), math.cos(0.3)]), vertex,
                     vertex + np.array([0.0, 20.0])])
    assert turn_angles(bend)[1] == pytest.approx(0.3)
    for a, b in itertools.pairwise(bend):  # a valid route: each leg clear
        assert segment_is_clear(blocked, a[0], a[1], b[0], b[1], r_px)
    marks = flow_vertices(bend, blocked, r_px, res, DriveLimits(), STRAIGHT_RAD)
    assert not marks[1]
