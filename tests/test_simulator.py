"""The kinematic simulator, lidar, clock, scenario settings and point-and-go controller."""

from __future__ import annotations

import itertools
import math
import re

import numpy as np
import pytest
from checkers import colliding_points, to_pixel
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.core.choices import FaultKind
from fleet.core.controller import ControllerParams, WaypointFollower
from fleet.core.fleet_scenario import ScenarioError, SimSettings, decode_settings
from fleet.core.kinematics import DriveLimits, integrate_pose, limited_velocity
from fleet.core.maps import FREE, OCCUPIED, OccupancyMap
from fleet.sim.lidar import LidarSpec
from fleet.sim.scenario import sim_config
from fleet.sim.sim_clock import SimClock
from fleet.sim.simulator import Fault, MovingObstacle, SimConfig, SimRobot, Simulator

FAST = DriveLimits(max_speed_mps=1.0, max_turn_rate_rps=3.0, max_accel_mps2=100.0,
                   max_angular_accel_rps2=100.0)


def room(rows: int = 100, cols: int = 160, res: float = 0.05) -> OccupancyMap:
    """A walled room; inside spans x in [0.05, (cols-1)*res], y likewise (origin 0)."""
    classes = np.full((rows, cols), FREE, dtype=np.int8)
    classes[[0, -1], :] = OCCUPIED
    classes[:, [0, -1]] = OCCUPIED
    return OccupancyMap(classes, res, (0.0, 0.0, 0.0))


def test_straight_lines_and_arcs_match_closed_form():
    x, y, th = integrate_pose(1.0, 2.0, math.pi / 6, 0.4, 0.0, 2.5)
    assert (x, y, th) == pytest.approx((1.0 + math.cos(math.pi / 6), 2.0 + 0.5, math.pi / 6))
    # 100 steps on a circle of radius v/omega = 0.5 m about (0, 0.5).
    pose = (0.0, 0.0, 0.0)
    for _ in range(100):
        pose = integrate_pose(*pose, 0.3, 0.6, 0.05)
    t = 5.0
    assert pose[0] == pytest.approx(0.5 * math.sin(0.6 * t), abs=1e-12)
    assert pose[1] == pytest.approx(0.5 - 0.5 * math.cos(0.6 * t), abs=1e-12)
    assert pose[2] == pytest.approx(0.6 * t)


def test_simulated_arc_is_exact_and_limits_hold():
    occ = room()
    limits = DriveLimits(0.5, 2.0, 0.5, 4.0)
    sim = Simulator(occ, {"r": SimRobot(0.15, limits)})
    sim.reset(0, {"r": (4.0, 2.0, 0.0)})
    v = w = 0.0
    for _ in range(40):  # ramp up: 0.5 m/s^2 -> 0.025 m/s per step
        state = sim.step({"r": (1.0, 5.0)})["r"]
        assert abs(state.v - v) <= 0.5 * 0.05 + 1e-12
        assert abs(state.omega - w) <= 4.0 * 0.05 + 1e-12
        assert abs(state.v) <= 0.5 and abs(state.omega) <= 2.0
        v, w = state.v, state.omega
    assert (v, w) == (0.5, 2.0)
    start = sim.states["r"]
    expected = (start.x, start.y, start.theta)
    for _ in range(20):
        expected = integrate_pose(*expected, 0.5, 2.0, 0.05)
        state = sim.step({"r": (0.5, 2.0)})["r"]
        assert (state.x, state.y) == pytest.approx(expected[:2], abs=1e-12)


def random_commands(rng, ids):
    return {rid: (rng.uniform(-0.3, 0.5), rng.uniform(-2.0, 2.0)) for rid in ids}


def test_same_seed_same_states_at_every_step():
    occ = room()
    config = SimConfig(lidar=LidarSpec(60, noise_std_m=0.02), odometry_noise=(0.05, 0.02))
    robots = {f"robot_{i}": SimRobot() for i in range(3)}
    starts = {"robot_0": (1.0, 1.0, 0.0), "robot_1": (4.0, 2.5, 1.0), "robot_2": (6.0, 4.0, 2.0)}
    runs = []
    for _ in range(2):
        sim = Simulator(occ, robots, config)
        sim.reset(42, starts)
        rng = np.random.default_rng(7)
        trace = []
        for _ in range(200):
            states = sim.step(random_commands(rng, robots))
            trace.append([(s.x, s.y, s.theta, s.odom, tuple(s.scan)) for s in states.values()])
        runs.append(trace)
    assert runs[0] == runs[1]
    sim = Simulator(occ, robots, config)
    sim.reset(43, starts)
    other = sim.step(random_commands(np.random.default_rng(7), robots))
    assert tuple(other["robot_0"].scan) != runs[0][0][0][4]  # the seed drives the noise


def assert_no_overlap(sim: Simulator, walls: bool = True) -> None:
    occ = sim.occ
    states = list(sim.states.values())
    for s in states if walls else []:
        rows, cols = to_pixel(occ, np.array([s.x]), np.array([s.y]))
        r_px = sim.robots[s.robot].radius_m / occ.resolution_m
        assert not colliding_points(occ, rows, cols, r_px).any(), s
    for i, a in enumerate(states):
        for b in states[i + 1:]:
            gap = math.hypot(a.x - b.x, a.y - b.y)
            assert gap >= sim.robots[a.robot].radius_m + sim.robots[b.robot].radius_m - 1e-9


@settings(max_examples=10, deadline=None, derandomize=True)
@given(seed=st.integers(0, 10_000))
def test_no_footprint_ever_overlaps_walls_or_robots(seed):
    classes = room(80, 80).classes.copy()
    classes[30:50, 38:42] = OCCUPIED  # a pillar with corners to hit
    occ = OccupancyMap(classes, 0.05, (0.0, 0.0, 0.0))
    robots = {f"robot_{i}": SimRobot(0.15, FAST) for i in range(4)}
    starts = {"robot_0": (0.5, 0.5, 0.0), "robot_1": (3.4, 0.5, 3.0),
              "robot_2": (0.5, 3.4, -1.0), "robot_3": (3.4, 3.4, 2.0)}
    sim = Simulator(occ, robots, SimConfig(obstacles=(
        MovingObstacle(0.2, ((1.0, 2.0), (3.0, 2.0)), 0.5, loop=True),)))
    sim.reset(seed, starts)
    rng = np.random.default_rng(seed)
    seen = []
    for _ in range(300):
        states = sim.step({rid: (rng.uniform(0.3, 1.0), rng.uniform(-3, 3)) for rid in robots})
        seen += [(s.x, s.y) for s in states.values()]
        assert_no_overlap(sim, walls=False)
    # Every state of every step against the walls, in one vectorised check.
    xy = np.array(seen)
    rows, cols = to_pixel(occ, xy[:, 0], xy[:, 1])
    assert not colliding_points(occ, rows, cols, 0.15 / occ.resolution_m).any()
    assert sim.collisions  # pushing at full speed for 15 s does hit things


def test_head_on_robots_stop_at_contact():
    sim = Simulator(room(), {"a": SimRobot(0.15, FAST), "b": SimRobot(0.15, FAST)})
    sim.reset(0, {"a": (2.0, 2.5, 0.0), "b": (5.0, 2.5, math.pi)})
    for _ in range(100):
        sim.step({"a": (1.0, 0.0), "b": (1.0, 0.0)})
        assert_no_overlap(sim)
    a, b = sim.states["a"], sim.states["b"]
    assert b.x - a.x == pytest.approx(0.30, abs=1e-3)  # touching, not passing
    assert {c.with_what for c in sim.collisions} >= {"a", "b"}
    assert a.v == 0.0 and b.v == 0.0


def test_driving_into_a_corner_stops_at_the_walls():
    sim = Simulator(room(40, 40), {"r": SimRobot(0.15, FAST)})
    sim.reset(0, {"r": (1.0, 1.0, -3 * math.pi / 4)})  # towards the lower-left corner
    for _ in range(60):
        sim.step({"r": (1.0, 0.0)})
        assert_no_overlap(sim)
    s = sim.states["r"]
    # Walls are the pixel squares [0, 0.05]: the centre stops 0.15 m off one of them.
    assert min(s.x, s.y) == pytest.approx(0.05 + 0.15, abs=2e-3)
    assert sim.collisions[0].with_what == "wall"


def test_a_robot_touching_a_wall_can_leave_it_but_not_press_on():
    """After contact the robot may drive off or along the wall (on arcs, whose margin
    would otherwise put the start itself in collision), but never closer."""
    sim = Simulator(room(40, 60), {"r": SimRobot(0.15, FAST)})
    sim.reset(0, {"r": (1.5, 1.0, -math.pi / 2)})  # heading for the bottom wall
    for _ in range(40):
        sim.step({"r": (1.0, 0.0)})
    s = sim.states["r"]
    touching = s.y
    assert touching == pytest.approx(0.05 + 0.15, abs=2e-3) and sim.collisions
    hits = len(sim.collisions)
    sim.step({"r": (0.5, 0.0)})  # pressing on: stays
    assert sim.states["r"].y == pytest.approx(touching, abs=1e-6)
    assert len(sim.collisions) == hits + 1
    for _ in range(25):  # turn to leave at an angle, on arcs
        sim.step({"r": (0.0, 2.0)})
    for _ in range(20):
        sim.step({"r": (0.3, 0.4)})
        assert_no_overlap(sim)
    assert sim.states["r"].y > touching + 0.05
    assert len(sim.collisions) == hits + 1  # leaving is no collision


def test_lidar_ranges_match_geometry():
    occ = room(100, 160)  # walls at x <= 0.05, x >= 7.95, y <= 0.05, y >= 4.95
    spec = LidarSpec(beams=4, range_m=20.0)  # beams at -pi, -pi/2, 0, pi/2
    robots = {"a": SimRobot(), "b": SimRobot(0.2)}
    sim = Simulator(occ, robots, SimConfig(lidar=spec))
    sim.reset(0, {"a": (2.0, 1.5, 0.0), "b": (5.0, 1.5, 0.0)})
    ranges = sim.states["a"].scan
    assert ranges[0] == pytest.approx(2.0 - 0.05)  # behind: the left wall
    assert ranges[1] == pytest.approx(1.5 - 0.05)  # right side: the bottom wall
    assert ranges[2] == pytest.approx(3.0 - 0.2)  # ahead: robot b's disc
    assert ranges[3] == pytest.approx(4.95 - 1.5)  # left side: the top wall
    diagonal = Simulator(occ, {"a": SimRobot()}, SimConfig(lidar=LidarSpec(
        beams=1, fov_rad=0.1, range_m=20.0)))
    diagonal.reset(0, {"a": (2.0, 2.0, math.pi / 4)})
    # 45 degrees up-right from (2, 2): hits the top wall y = 4.95 at x = 4.95.
    assert diagonal.states["a"].scan[0] == pytest.approx(2.95 * math.sqrt(2))
    short = Simulator(occ, {"a": SimRobot()}, SimConfig(lidar=LidarSpec(beams=8, range_m=1.0)))
    short.reset(0, {"a": (4.0, 2.5, 0.0)})
    assert np.isinf(short.states["a"].scan).all()  # nothing within 1 m


def test_faults_and_moving_obstacles():
    obstacle = MovingObstacle(0.2, ((1.0, 4.0), (6.0, 4.0)), speed_mps=1.0, appear_s=1.0)
    config = SimConfig(obstacles=(obstacle,), faults=(Fault("a", 0.5, "die"),
                                                      Fault("b", 1.0, "stall")))
    sim = Simulator(room(), {"a": SimRobot(), "b": SimRobot(), "c": SimRobot(0.15, FAST)},
                    config)
    sim.reset(0, {"a": (2.0, 1.0, 0.0), "b": (2.0, 2.5, 0.0), "c": (0.5, 1.0, 0.0)})
    for _ in range(100):
        states = sim.step({"a": (0.3, 0.0), "b": (0.3, 0.0), "c": (1.0, 0.0)})
    a, b, c = states["a"], states["b"], states["c"]
    assert not a.alive and a.x == pytest.approx(2.0 + 0.15 * 0.5 / 1.0, abs=0.05)
    assert b.alive and b.stalled and b.v == 0.0
    assert c.x < a.x  # the dead robot's body still blocks the way
    assert any(col.robot == "c" and col.with_what == "a" for col in sim.collisions)
    ((_, centre, _),) = sim.obstacle_positions()
    assert centre == pytest.approx([5.0, 4.0])  # appeared at t = 1 s, 4 s at 1 m/s
    for _ in range(40):
        sim.step({})
    ((_, centre, _),) = sim.obstacle_positions()
    assert centre == pytest.approx([6.0, 4.0])  # stopped at its last waypoint


def test_bad_faults_and_starts_are_errors():
    with pytest.raises(ValueError, match="unknown robot"):
        Simulator(room(), {"a": SimRobot()}, SimConfig(faults=(Fault("z", 1.0),)))
    sim = Simulator(room(), {"a": SimRobot(), "b": SimRobot()})
    with pytest.raises(ValueError, match="overlaps a wall"):
        sim.reset(0, {"a": (0.1, 0.1, 0.0), "b": (3.0, 3.0, 0.0)})
    with pytest.raises(ValueError, match="overlap"):
        sim.reset(0, {"a": (2.0, 2.0, 0.0), "b": (2.2, 2.0, 0.0)})


def test_scenario_settings_and_their_errors():
    settings = decode_settings({
        "dt_s": 0.02, "lidar": {"beams": 90, "fov_deg": 270, "range_m": 5},
        "obstacles": [{"radius_m": 0.2, "waypoints": [[1, 2], [3, 2]], "speed_mps": 0.3}],
        "faults": [{"robot": "robot_2", "at_s": 30, "kind": "stall"}],
    }, SimSettings, "s.yaml")
    config = sim_config(settings)
    assert config.dt_s == 0.02 and config.lidar.beams == 90
    assert config.lidar.fov_rad == pytest.approx(1.5 * math.pi)
    assert config.obstacles[0].waypoints == ((1.0, 2.0), (3.0, 2.0))
    assert config.faults[0] == Fault("robot_2", 30.0, FaultKind.STALL)
    for bad, message in [({"dt_s": 0}, "s.yaml: dt_s: expected float >= 0.001"),
                         ({"lidar": {"beams": 0}}, "lidar.beams: expected int >= 1"),
                         ({"obstacles": [{"radius_m": 0.2}]},
                          "s.yaml: obstacles[0]: object missing required field waypoints"),
                         ({"faults": [{"robot": "r", "at_s": 1, "kind": "explode"}]},
                          "faults[0].kind: invalid enum value 'explode'; choose one of die, "
                          "stall"),
                         ({"faults": [{"at_s": 1}]}, "missing required field robot"),
                         ({"lidar": {"beams": 9, "colour": 1}}, "unknown field colour")]:
        with pytest.raises(ScenarioError, match=re.escape(message)):
            decode_settings(bad, SimSettings, "s.yaml")


def test_clock_paces_sim_time():
    wall = [100.0]
    slept = []

    def sleep(s):
        slept.append(s)
        wall[0] += s

    clock = SimClock(10.0, now=lambda: wall[0], sleep=sleep)
    clock.wait_until(5.0)  # 5 sim s at 10x: 0.5 wall s
    assert wall[0] == pytest.approx(100.5)
    wall[0] += 1.0  # late: no sleep
    assert clock.wait_until(6.0) == 0.0
    assert SimClock(None, now=lambda: 0.0, sleep=sleep).wait_until(1e9) == 0.0


def chain(rng, n: int, cell: float = 0.294) -> np.ndarray:
    steps = [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)]
    points = np.cumsum([cell * np.array(steps[rng.integers(8)]) for _ in range(n)], axis=0)
    return points


def distance_to_polyline(p: np.ndarray, poly: np.ndarray) -> float:
    best = np.inf
    for a, b in itertools.pairwise(poly):
        ab = b - a
        t = np.clip((p - a) @ ab / max(ab @ ab, 1e-12), 0.0, 1.0)
        best = min(best, float(np.linalg.norm(a + t * ab - p)))
    return best


@settings(max_examples=25, deadline=None, derandomize=True)
@given(seed=st.integers(0, 100_000))
def test_controller_follows_random_chains_without_overshoot(seed):
    rng = np.random.default_rng(seed)
    points = chain(rng, 12)
    params = ControllerParams()
    follower = WaypointFollower(points, params)
    lim = params.limits
    x = y = v = w = 0.0
    theta = rng.uniform(-math.pi, math.pi)
    nearest = np.full(len(points), np.inf)
    path = np.vstack([[0.0, 0.0], points])
    worst = 0.0
    for _ in range(5000):
        v_cmd, w_cmd = follower.command(x, y, theta, v, w)
        assert abs(v_cmd) <= lim.max_speed_mps and abs(w_cmd) <= lim.max_turn_rate_rps
        v, w = limited_velocity(v, w, v_cmd, w_cmd, lim, params.dt_s)
        x, y, theta = integrate_pose(x, y, theta, v, w, params.dt_s)
        nearest = np.minimum(nearest, np.hypot(points[:, 0] - x, points[:, 1] - y))
        worst = max(worst, distance_to_polyline(np.array([x, y]), path))
        if follower.done and v == 0.0 and w == 0.0:
            break
    assert follower.done
    assert nearest.max() <= params.position_tolerance_m
    assert worst <= params.position_tolerance_m  # never strays off the chain: no overshoot


def lateral_drift_mm(tolerance_m: float, offset_m: float, heading_rad: float) -> float:
    """The farthest [mm] a robot strays off the segment (0, 0)-(0.25, 0) beyond its
    first 10 cm, standing ``offset_m`` to its side at (0, 0) facing ``heading_rad``."""
    params = ControllerParams()
    follower = WaypointFollower(np.array([(0.0, 0.0), (0.25, 0.0), (0.5, 0.0)]), params,
                                tolerance_m=tolerance_m)
    follower.index = 1  # standing at the first waypoint, reached
    follower.turning = False
    x, y, theta, v, w = 0.0, offset_m, heading_rad, 0.0, 0.0
    worst = 0.0
    while follower.index <= 1:
        v_cmd, w_cmd = follower.command(x, y, theta, v, w)
        v, w = limited_velocity(v, w, v_cmd, w_cmd, params.limits, params.dt_s)
        x, y, theta = integrate_pose(x, y, theta, v, w, params.dt_s)
        if x > 0.1:
            worst = max(worst, abs(y))
    return 1e3 * worst


def test_a_route_reached_closely_keeps_to_its_checked_segments():
    """Routes along walls (reached within 3 mm) track the segment between waypoints:
    heading within the turn tolerance (0.01 rad) no longer drifts half a millimetre off
    it, and a robot that stopped 2 mm off a waypoint is back within 0.6 mm after 10 cm
    (steering at the next waypoint kept 1.0-1.5 mm of that offset, as other routes do)."""
    assert lateral_drift_mm(0.003, 0.0, 0.0099) < 0.05
    assert lateral_drift_mm(0.0, 0.0, 0.0099) > 0.4
    for heading in (0.0, 0.005, -0.0099):
        assert lateral_drift_mm(0.003, 0.002, heading) < 0.6
        assert lateral_drift_mm(0.0, 0.002, heading) > 0.9


def test_controller_drives_a_simulated_robot_through_a_zigzag():
    occ = room()
    sim = Simulator(occ, {"r": SimRobot()})
    sim.reset(0, {"r": (1.0, 1.0, 0.0)})
    lanes = []
    for k in range(4):
        row = 1.0 + 0.294 * k
        xs = [1.0 + 0.294 * i for i in range(1, 11)]
        lanes += [(xx, row) for xx in (xs if k % 2 == 0 else xs[::-1])]
        lanes.append((lanes[-1][0], row + 0.294))
    follower = WaypointFollower(np.array(lanes[:-1]))
    for _ in range(4000):
        s = sim.states["r"]
        cmd = follower.command(s.x, s.y, s.theta, s.v, s.omega)
        sim.step({"r": cmd})
        if follower.done and sim.states["r"].v == 0:
            break
    assert follower.done and not sim.collisions
    end = sim.states["r"]
    assert math.hypot(end.x - lanes[-2][0], end.y - lanes[-2][1]) <= 0.02
