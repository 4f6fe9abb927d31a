"""Turns driven through as curves: the curve and its speed profile, the robot tracking
it, the check against the map, and the offline timing against the simulated robot base."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from conftest import write_map

from fleet.core.controller import ControllerParams
from fleet.core.cornering import (
    ANGULAR_SHARE,
    CORNER_CUT_M,
    FLOW_MAX_RAD,
    TURN_SHARE,
    UTURN_LEAD_M,
    flow_vertices,
    leg_curve,
    turn_angles,
    uturn_curve,
    uturn_is_clear,
    uturn_points,
)
from fleet.core.footprint import blocked_with_border
from fleet.core.geometry import _point_segment_dist2, segment_is_clear
from fleet.core.kinematics import DriveLimits
from fleet.core.maps import FREE, OCCUPIED, load_map
from fleet.core.robot_base import BaseParams, EventKind, RobotBase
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


def recorded_control(rows: list, base: RobotBase, tick: int, st) -> tuple:
    """The base's (command, event) for the robot state ``st``, with the row (t, x, y,
    theta, v, on a curve) of that state appended to ``rows``."""
    rows.append((st.t, st.x, st.y, st.theta, st.v,
                 base.follower is not None and base.follower.on_curve))
    return base.control(tick, st.x, st.y, st.theta, st.v, st.omega, st.collisions, st.nearest)


def drive(room, route: np.ndarray, flow: tuple[int, ...], tolerance_m: float = 0.0,
          reverse_max_m: float = 0.0):
    """Rows (t, x, y, theta, v, on a curve) of one robot base driving ``route`` from its
    start."""
    sim = Simulator(room, {"a": SimRobot()}, SimConfig())
    d = route[1] - route[0]
    states = sim.reset(0, {"a": (route[0, 0], route[0, 1], math.atan2(d[1], d[0]))})
    base = RobotBase(BaseParams(ControllerParams(reverse_max_m=reverse_max_m)))
    base.follow(1, route[1:], 0, flow=tuple(k - 1 for k in flow), tolerance_m=tolerance_m)
    rows = []
    for tick in range(20_000):
        command, kind = recorded_control(rows, base, tick, states["a"])
        if kind is not None:
            assert kind == EventKind.DONE
            break
        states = sim.step({"a": command})
    assert not sim.collisions
    return np.array(rows)


def deviation(xy: np.ndarray, route: np.ndarray) -> np.ndarray:
    """Each point's distance [m] from the polyline ``route``."""
    return np.array([min(math.sqrt(_point_segment_dist2(x, y, *route[k], *route[k + 1]))
                         for k in range(len(route) - 1)) for x, y in xy])


def test_a_curve_rounds_the_marked_turns_within_the_limits():
    lim = DriveLimits()
    route = arc(12, 0.2, 0.05)  # a 0.24 m radius arc of 5 cm segments
    curve = leg_curve(route, np.ones(len(route), dtype=bool), lim)
    # From the first vertex along the first segment to the last along the last.
    assert np.allclose(curve.xy[0], route[0]) and np.allclose(curve.xy[-1], route[-1])
    assert curve.theta[0] == pytest.approx(0.0, abs=1e-4)
    assert curve.theta[-1] == pytest.approx(11 * 0.2, abs=1e-4)
    # Within the fillets' cut of the polygon; on the arc's middle, the arc's curvature.
    assert deviation(curve.xy, route).max() <= CORNER_CUT_M + 1e-4
    radius = 0.05 / (2 * math.sin(0.1))
    middle = (curve.s > 0.2) & (curve.s < curve.s[-1] - 0.2)
    assert np.allclose(curve.kappa[middle], 1 / radius, rtol=0.02)
    # The speed profile: stops at both ends, the turn rate and its changes in bounds.
    v, k = curve.speed, curve.kappa
    assert v[0] == 0.0 and v[-1] == 0.0 and v.max() <= lim.max_speed_mps
    assert np.all(v * np.abs(k) <= TURN_SHARE * lim.max_turn_rate_rps + 1e-9)
    dk = np.abs(np.gradient(k, curve.s))
    assert np.all(v ** 2 * dk <= ANGULAR_SHARE * lim.max_angular_accel_rps2 + 1e-9)
    assert v[middle].min() > 0.15  # driven round, not crept
    # A closed ring (a pillar's edge pass, 2 pi of turns) is a leg like any other: the
    # curve keeps to it both ways.
    ring = arc(40, 2 * math.pi / 40, 0.04)
    assert np.allclose(ring[0], ring[-1])
    curve = leg_curve(ring, np.ones(len(ring), dtype=bool), lim)
    assert deviation(curve.xy, ring).max() <= CORNER_CUT_M
    assert deviation(ring, curve.xy).max() <= CORNER_CUT_M


@pytest.mark.parametrize(("n", "turn", "step"), [(8, 0.1, 0.3), (8, 0.3, 0.3), (8, 0.5, 0.3),
                                                (12, 0.2, 0.05), (16, -0.35, 0.04)])
def test_a_robot_drives_marked_turns_as_one_curve(room, n, turn, step):
    route = arc(n, turn, step)
    inner = tuple(range(1, len(route) - 1))
    flowing = drive(room, route, inner, tolerance_m=0.003)
    stopping = drive(room, route, (), tolerance_m=0.003)
    # From its first waypoint (reached from wherever the robot stands: a stop) to the
    # end, one curve: it never stops, keeps within 1.5 mm of the curve and is faster.
    on = flowing[flowing[:, 5] > 0]
    assert len(on) and on[:, 0].max() >= flowing[-1, 0] - 0.5
    moving = on[(on[:, 0] > on[0, 0] + 1.0) & (on[:, 0] < on[-1, 0] - 1.0)]
    assert moving[:, 4].min() > 0.02
    curve = leg_curve(route[1:], np.ones(len(route) - 1, dtype=bool), DriveLimits())
    assert deviation(on[:, 1:3], curve.xy).max() <= 0.0015
    assert np.hypot(*(flowing[-1, 1:3] - route[-1])) <= 0.003
    # Faster than stopping at every vertex: 0.27-0.81 of the time (0.5 rad turns 0.3 m
    # apart gain least: 14.20 s against 17.65 s; this bound was 0.8, which that case met
    # by 1e-14 s until the stops' legs were tracked and took one tick less).
    assert flowing[-1, 0] < 0.85 * stopping[-1, 0]
    # The timing `fleet plan` uses agrees with the drive within 8 % (measured: 1-5 %).
    flow = np.zeros(len(route), dtype=bool)
    flow[2:-1] = True  # the base stops at its first waypoint
    timed = timed_trajectory(route, DriveLimits(), flow=flow)
    assert timed[-1, 0] == pytest.approx(flowing[-1, 0], rel=0.08)


def test_a_closed_ring_that_starts_where_the_robot_stands_is_driven_round(room):
    """An edge pass round a pillar: the route leads to the ring's first vertex, then
    round the ring as one curve back to it.  The curve's end lies where the robot
    starts it, and a base that took that for the end stopped at once."""
    ring = arc(40, 2 * math.pi / 40, 0.04, start=(3.0, 1.5))
    route = np.concatenate([[ring[0] - [0.3, 0.0]], ring])
    rows = drive(room, route, tuple(range(2, len(route) - 1)), tolerance_m=0.003)
    path = float(np.hypot(*np.diff(rows[:, 1:3], axis=0).T).sum())
    ring_m = 40 * 0.04
    assert path >= 0.3 + 0.95 * ring_m
    assert np.hypot(*(rows[:, 1:3] - ring[0]).T).max() >= 0.95 * ring_m / math.pi
    assert deviation(rows[rows[:, 5] > 0, 1:3], ring).max() <= CORNER_CUT_M


def test_a_curve_that_starts_in_line_with_the_way_to_it_starts_from_a_stop(room):
    """The route's first waypoint lies straight ahead and the curve starts there: the
    robot brakes to it (the curve's speed profile starts from a stop) and keeps to the
    curve; driven through at full speed it ran off the curve (into a pillar,
    turtlebot3_world)."""
    bend = arc(12, -0.3, 0.04, start=(2.0, 1.5))
    route = np.concatenate([[bend[0] - [0.8, 0.0]], bend])
    rows = drive(room, route, tuple(range(2, len(route) - 1)), tolerance_m=0.003)
    at_start = np.hypot(*(rows[:, 1:3] - bend[0]).T) < 0.01
    assert rows[at_start, 4].min() < 0.05
    curve = leg_curve(bend, np.ones(len(bend), dtype=bool), DriveLimits())
    on = rows[rows[:, 5] > 0]
    assert len(on) and deviation(on[:, 1:3], curve.xy).max() <= 0.0015


def test_a_turn_whose_curve_would_touch_an_obstacle_is_not_driven_through(room):
    """A bend whose legs keep the footprint 1 mm clear of an obstacle's corner on the
    inside of the turn: the curve cuts the corner by up to CORNER_CUT_M and would touch,
    so the bend is a stop; in the open the same bend is driven through."""
    res = room.resolution_m
    r_px = 0.15 / res + 0.02
    turn = 0.3
    b = np.array([1.0, 1.0]) / math.sqrt(2)  # the inside of the turn
    m = np.array([-1.0, 1.0]) / math.sqrt(2)  # the mean heading
    u_in = m * math.cos(turn / 2) - b * math.sin(turn / 2)
    u_out = m * math.cos(turn / 2) + b * math.sin(turn / 2)
    corner = np.array([40.0, 60.0])  # pixel (40, 60)'s corner nearest to the bend
    vertex = corner - b * (r_px + 0.02) / math.cos(turn / 2)
    bend = np.array([vertex - 20 * u_in, vertex, vertex + 20 * u_out])  # [px]
    assert turn_angles(bend)[1] == pytest.approx(turn)
    to_px = lambda xy: xy / res  # noqa: E731 (the map frame is the pixels, scaled)
    args = (DriveLimits(), STRAIGHT_RAD)
    free = blocked_with_border(room.free)
    assert flow_vertices(bend * res, to_px, free, r_px, *args).tolist() == [False, True, False]
    sharp = np.array([vertex - 20 * m, vertex, vertex + 20 * (
        m * math.cos(FLOW_MAX_RAD + 0.05) + b * math.sin(FLOW_MAX_RAD + 0.05))])
    assert not flow_vertices(sharp * res, to_px, free, r_px, *args).any()  # a stop
    walled = room.classes.copy()
    walled[40, 60] = OCCUPIED
    blocked = blocked_with_border(walled == FREE)
    for a, c in itertools.pairwise(bend):  # a valid route: each leg clear
        assert segment_is_clear(blocked, a[0], a[1], c[0], c[1], r_px)
    assert not flow_vertices(bend * res, to_px, blocked, r_px, *args)[1]
    curve = leg_curve(bend * res, np.ones(3, dtype=bool), DriveLimits())
    px = curve.xy / res
    assert not all(segment_is_clear(blocked, *px[k], *px[k + 1], r_px)
                   for k in range(len(px) - 1))


def test_in_line_waypoints_of_a_visit_route_are_driven_through_at_full_speed(room):
    """A wall's edge-pass leg split into 0.24 m legs, reached within 3 mm: the robot
    passes each in-line waypoint at full speed, never stopping or turning back (moving
    1.5 cm a tick it was never within 3 mm of one, overshot it, stopped and turned, and
    the turn carried it into the wall)."""
    line = np.column_stack([np.linspace(0.5, 5.3, 21), np.full(21, 2.0)])
    rows = drive(room, line, (), tolerance_m=0.003)
    x, v = rows[:, 1], rows[:, 4]
    assert (np.diff(x) >= -1e-9).all()  # never back
    cruising = (x > 1.0) & (x < 4.5)
    assert v[cruising].min() > 0.29
    assert np.hypot(*(rows[-1, 1:3] - line[-1])) <= 0.003


def drive_lanes(room, lane: np.ndarray, turn: np.ndarray, on: np.ndarray, flow: tuple[int, ...],
                at_m: float = 0.3):
    """Rows (t, x, y, theta, v, on a curve) of a base driving a lane (its last two
    waypoints), extended ``at_m`` before the lane's end with the U-turn ``turn`` (its
    waypoints after the lane's end, ``flow`` as the agent sends it), and as it nears
    the next lane's start, with that lane on to ``on``: as an agent plans lanes."""
    sim = Simulator(room, {"a": SimRobot()}, SimConfig())
    d = lane[1] - lane[0]
    states = sim.reset(0, {"a": (lane[0, 0], lane[0, 1], math.atan2(d[1], d[0]))})
    base = RobotBase()
    base.follow(1, lane, 0, lookahead_m=at_m)
    rows, extensions = [], [(turn, flow, 0.15), (on, (), 0.0)]
    for tick in range(20_000):
        command, kind = recorded_control(rows, base, tick, states["a"])
        if kind == EventKind.NEAR_END and extensions:
            points, marks, ahead = extensions.pop(0)
            base.follow(2, points, tick, append=True, lookahead_m=ahead, flow=marks)
            st = states["a"]
            command, kind = base.control(tick, st.x, st.y, st.theta, st.v, st.omega,
                                         st.collisions, st.nearest)
        if kind == EventKind.DONE:
            break
        assert kind in (None, EventKind.NEAR_END)
        states = sim.step({"a": command})
    assert not sim.collisions and not extensions
    return np.array(rows)


@pytest.mark.parametrize("beyond", [0.0, 0.15])
def test_a_lanes_u_turn_is_driven_as_one_curve_entered_at_speed(room, beyond):
    """Two quarter turns one lane (0.3 m) apart, planned as the robot nears the lane's
    end: driven as one curve from the lane at speed onto the next lane, never stopping,
    within the U-turn's points (at the lane's end, or half a lane past it), and on
    along the next lane without a stop; seconds faster than turning in place."""
    lane = np.array([[1.0, 1.0], [1.6, 1.0]])
    shift = np.array([[1.6 + beyond, 1.0], [1.6 + beyond, 1.3]])[0 if beyond else 1:]
    turn = np.vstack([shift, [[1.3, 1.3]]])
    on = np.array([[0.6, 1.3]])
    points = uturn_points(lane[0], np.vstack([lane[1:], turn]))
    assert points is not None and np.allclose(points[0], [1.6 - UTURN_LEAD_M, 1.0])
    rows = drive_lanes(room, lane, turn, on, (0,))
    stopping = drive_lanes(room, lane, turn, on, ())
    t, x, y, v = rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 4]
    between = (t > 2.0) & (t < t[-1] - 1.0)  # started, and not yet braking at the end
    assert v[between].min() > 0.1  # no stop
    assert rows[between, 5].any()
    curve = uturn_curve(points, DriveLimits())
    on_curve = rows[rows[:, 5] > 0]
    # Within 3 mm of it (measured: 2.2 mm), of the 1 cm the agent checks it with.
    assert deviation(on_curve[:, 1:3], curve.xy).max() <= 0.003
    assert x.max() <= 1.6 + beyond + 0.002 and x.max() >= 1.6 + beyond - 0.01
    assert np.hypot(x[-1] - 0.6, y[-1] - 1.3) <= 0.02
    assert stopping[-1, 0] - t[-1] > 2.0  # measured: 2.6 s (2.55 s reaching past)
    turning = (np.abs(stopping[:, 4]) < 0.005)
    assert turning.sum() > 40 and (np.abs(v[between]) < 0.005).sum() == 0


def test_a_u_turn_asked_for_too_late_is_driven_point_and_go(room):
    """The U-turn comes when the robot already brakes for the lane's end: it stops
    there and turns in place, as without one, and still reaches the next lane."""
    lane = np.array([[1.0, 1.0], [1.6, 1.0]])
    turn = np.array([[1.6, 1.3], [1.3, 1.3]])
    late = drive_lanes(room, lane, turn, np.array([[0.6, 1.3]]), (0,), at_m=0.05)
    assert not late[:, 5].any()
    assert np.hypot(late[-1, 1] - 0.6, late[-1, 2] - 1.3) <= 0.02


def test_a_u_turn_whose_curve_would_touch_a_wall_is_not_clear(room):
    """Reaching past the lane's end into a wall is not clear; turned at the lane's end,
    0.01 m more than the radius clear of the wall, it is; two turns to opposite sides
    are no U-turn."""
    res = room.resolution_m
    to_px = lambda xy: xy / res  # noqa: E731 (the map frame is the pixels, scaled)
    free = blocked_with_border(room.free)
    r_px = 0.16 / res
    # The last point of the lane y = 1 m where the disk is clear, less 5 mm (the map
    # frame's x is the pixel rows here).
    xs = np.arange(3.0, 4.5, 0.001)
    clear = [segment_is_clear(free, 2.0 / res, 1.0 / res, x / res, 1.0 / res, r_px) for x in xs]
    end = float(xs[np.argmin(clear)] - 0.005)
    lane = np.array([end - 0.6, 1.0])
    at_end = uturn_points(lane, np.array([[end, 1.0], [end, 1.3], [end - 0.3, 1.3]]))
    past = uturn_points(lane, np.array([[end, 1.0], [end + 0.15, 1.0], [end + 0.15, 1.3],
                                        [end - 0.3, 1.3]]))
    assert uturn_is_clear(at_end, to_px, free, r_px, DriveLimits())
    assert not uturn_is_clear(past, to_px, free, r_px, DriveLimits())
    assert uturn_points(lane, np.array([[end, 1.0], [end, 1.3], [end + 0.3, 1.3]])) is None


@pytest.mark.parametrize("first", [0, 1])
@pytest.mark.parametrize("shift_m", [0.0, 0.004, 0.008, 0.012])
def test_a_waypoint_turning_less_than_straight_is_passed_without_a_swing(room, first,
                                                                         shift_m):
    """A completion route's vertex turning by 0.017 rad (under STRAIGHT_RAD), reached
    within 3 mm, wherever the ticks fall: an inner one is driven through at full speed,
    the route's first (``first`` = 0) is a stop; the robot keeps to the route.  Driven
    through, the first was overshot, not within its 3 mm, and the robot turned back to
    it while braking, into a wall 3 mm off (ipa_office_e); an inner one passed at
    speed had the robot told to turn by 0.017 rad in place, with the same swing."""
    rise = (1.2 + shift_m) * math.tan(0.017)
    route = np.array([[0.5, 1.0], [1.0, 1.0], [2.2 + shift_m, 1.0 + rise], [3.3, 1.0 + rise]])
    route = route[1 - first:]
    assert 0.01 < turn_angles(route)[-2] < STRAIGHT_RAD
    rows = drive(room, route, (), tolerance_m=0.003)
    x, v = rows[:, 1], rows[:, 4]
    around = (x > 2.0) & (x < 2.5)
    if first == 1:
        assert v[around].min() > 0.29
    else:
        assert v[np.argmin(np.hypot(*(rows[:, 1:3] - route[1]).T))] < 0.05  # a stop
    assert deviation(rows[:, 1:3], route).max() < 0.003
    assert (np.diff(x) >= -1e-9).all()  # never back
    # No turning while driving on (the swing: a turn in place asked at speed).
    rate = np.abs(np.diff(rows[:, 3])) / np.diff(rows[:, 0])
    assert rate[v[1:] > 0.1].max() < 0.2


def test_fleet_plans_timing_backs_up_where_the_base_does(room):
    """A comb of dead ends (back 0.6 m, then 0.5 m after a quarter turn): the base backs
    both up instead of turning round, and the timing `fleet plan` uses does the same,
    within 5 % of the drive (turning round each time: 5 s slower)."""
    route = np.array([[1.0, 1.0], [2.5, 1.0], [1.9, 1.0], [1.9, 1.6], [2.8, 1.6], [2.3, 1.6]])
    driven = drive(room, route, (), reverse_max_m=1.0)
    assert driven[:, 4].min() < -0.25  # it backed up
    turned = np.abs(np.angle(np.exp(1j * np.diff(driven[:, 3])))).sum()
    assert turned == pytest.approx(np.pi, abs=0.05)  # two quarter turns, no turning round
    timed = timed_trajectory(route, DriveLimits(), reverse_max_m=1.0)
    assert timed[-1, 0] == pytest.approx(driven[-1, 0], rel=0.05)
    assert np.abs(np.angle(np.exp(1j * np.diff(timed[:, 3])))).sum() == pytest.approx(np.pi)
    assert timed_trajectory(route, DriveLimits())[-1, 0] == timed[-1, 0]  # the default
    round_each_time = timed_trajectory(route, DriveLimits(), reverse_max_m=0.0)
    assert round_each_time[-1, 0] > timed[-1, 0] + 4.5
