"""The robot base in the real simulator: routes, events, the proximity stop, bumps."""

from __future__ import annotations

import numpy as np
import pytest
from checkers import colliding_points, to_pixel
from conftest import write_map

from fleet.core.controller import ControllerParams
from fleet.core.maps import load_map
from fleet.core.robot_base import GO_ON_WAKE_TICKS, BaseParams, EventKind, RobotBase
from fleet.sim.simulator import MovingObstacle, SimConfig, SimRobot, Simulator


@pytest.fixture
def room(tmp_path):
    grey = np.zeros((84, 124), dtype=np.uint8)
    grey[2:82, 2:122] = 254  # a 6 x 4 m room, 5 cm pixels
    return load_map(write_map(tmp_path, grey))


def drive(sim: Simulator, bases: dict[str, RobotBase], ticks: int):
    """Run the bases for ``ticks``; (tick, robot, event) of every event."""
    events = []
    states = sim.snapshot()
    for tick in range(ticks):
        commands = {}
        for r, base in bases.items():
            st = states[r]
            commands[r], kind = base.control(tick, st.x, st.y, st.theta, st.v, st.omega,
                                             st.collisions, st.nearest)
            if kind is not None:
                events.append((tick, r, kind))
        states = sim.step(commands)
    return events, states


def test_a_route_is_followed_to_its_end_and_reported_done_once(room):
    sim = Simulator(room, {"a": SimRobot()}, SimConfig())
    sim.reset(0, {"a": (1.0, 1.0, 0.0)})
    base = RobotBase()
    route = np.array([[2.0, 1.0], [3.0, 1.0], [3.0, 2.5], [1.5, 2.5]])
    base.follow(1, route, tick=0)
    events, states = drive(sim, {"a": base}, 600)
    assert [k for _, _, k in events] == [EventKind.DONE]
    assert np.hypot(states["a"].x - 1.5, states["a"].y - 2.5) <= 0.02
    assert abs(states["a"].v) < 1e-9 and not sim.collisions
    # 5 m of path (16.7 s at full speed), three quarter turns, four stops.
    assert 16.7 / 0.05 < events[0][0] < 24.0 / 0.05


def test_appending_extends_the_route_without_a_stop(room):
    sim = Simulator(room, {"a": SimRobot()}, SimConfig())
    sim.reset(0, {"a": (1.0, 1.0, 0.0)})
    base = RobotBase()
    base.follow(1, np.array([[2.0, 1.0]]), tick=0)
    states = sim.snapshot()
    speeds = []
    for tick in range(200):
        st = states["a"]
        if tick == 20:
            base.follow(1, np.array([[4.0, 1.0]]), tick, append=True)
        command, kind = base.control(tick, st.x, st.y, st.theta, st.v, st.omega,
                                     st.collisions, st.nearest)
        assert kind is None or st.x > 3.9
        states = sim.step({"a": command})
        speeds.append(states["a"].v)
    passing = [v for v, t in zip(speeds, range(200), strict=True) if 40 < t < 100]
    assert min(passing) > 0.25  # drove through the first route's end at speed


def test_near_end_comes_once_per_route_within_its_lookahead(room):
    """A route that asks for it reports near_end once, lookahead_m before its end; an
    extension asks again for the new end; a route that does not ask never reports it."""
    sim = Simulator(room, {"a": SimRobot()}, SimConfig())
    sim.reset(0, {"a": (1.0, 1.0, 0.0)})
    base = RobotBase()
    base.follow(1, np.array([[2.0, 1.0]]), tick=0, lookahead_m=0.15)
    states = sim.snapshot()
    near = []
    for tick in range(400):
        st = states["a"]
        command, kind = base.control(tick, st.x, st.y, st.theta, st.v, st.omega,
                                     st.collisions, st.nearest)
        if kind == EventKind.NEAR_END:
            near.append(st.x)
            if len(near) == 1:
                base.follow(2, np.array([[3.0, 1.0]]), tick, append=True, lookahead_m=0.15)
                command, _ = base.control(tick, st.x, st.y, st.theta, st.v, st.omega,
                                          st.collisions, st.nearest)
        elif kind is not None:
            assert kind == EventKind.DONE and base.route_id == 2  # the extension's id
            break
        states = sim.step({"a": command})
    assert len(near) == 2
    assert 2.0 - 0.15 <= near[0] < 2.0 - 0.15 + 0.02  # within one tick of travel
    assert 3.0 - 0.15 <= near[1] < 3.0 - 0.15 + 0.02
    assert np.hypot(states["a"].x - 3.0, states["a"].y - 1.0) <= 0.02
    plain = RobotBase()
    plain.follow(1, np.array([[4.0, 1.0]]), tick=0)
    events, _ = drive(sim, {"a": plain}, 300)
    assert [k for _, _, k in events] == [EventKind.DONE]


def test_a_hold_wakes_the_agent_after_the_ticks_it_asked_for(room):
    sim = Simulator(room, {"a": SimRobot()}, SimConfig())
    sim.reset(0, {"a": (1.0, 1.0, 0.0)})
    base = RobotBase()
    events, _ = drive(sim, {"a": base}, 1)
    assert events == [(0, "a", EventKind.WAKE)]  # a new base asks for work at once
    base.follow(0, np.zeros((0, 2)), tick=3, wake_ticks=7)
    events, _ = drive(sim, {"a": base}, 30)
    assert events == [(10, "a", EventKind.WAKE)]
    base.follow(0, np.zeros((0, 2)), tick=0, wake_ticks=0)
    assert drive(sim, {"a": base}, 30)[0] == []  # 0: only news wakes it


def test_told_to_go_on_without_a_route_the_base_asks_again(room):
    """An agent that thinks its route is out answers news with "go on"; a base that
    never got that route (lost with a router that died) asks again, GO_ON_WAKE_TICKS
    later; one that is driving goes on and asks nothing."""
    sim = Simulator(room, {"a": SimRobot()}, SimConfig())
    sim.reset(0, {"a": (1.0, 1.0, 0.0)})
    base = RobotBase()
    base.follow(0, np.zeros((0, 2)), tick=0, wake_ticks=0)
    base.follow(0, np.zeros((0, 2)), tick=5, append=True)
    events, _ = drive(sim, {"a": base}, 60)
    assert events == [(5 + GO_ON_WAKE_TICKS, "a", EventKind.WAKE)]
    base.follow(1, np.array([[3.0, 1.0]]), tick=0)
    base.follow(1, np.zeros((0, 2)), tick=0, append=True)
    events, _ = drive(sim, {"a": base}, 60)
    assert events == [] and base.follower is not None  # still on its way


def gap_when_blocked(room, people: tuple[MovingObstacle, ...], start_x: float,
                     goal_x: float, body_x: float) -> float:
    """Drive along y = 1 m from ``start_x`` to ``goal_x`` among ``people`` (0.2 m);
    assert the base stops untouched, drops the route and says blocked; the gap [m]
    left between the robot and the body at ``body_x``."""
    sim = Simulator(room, {"a": SimRobot()}, SimConfig(obstacles=people))
    sim.reset(0, {"a": (start_x, 1.0, 0.0)})
    base = RobotBase(BaseParams(stuck_ticks=40))
    base.follow(1, np.array([[goal_x, 1.0]]), tick=0)
    events, states = drive(sim, {"a": base}, 300)
    assert [k for _, _, k in events] == [EventKind.BLOCKED]
    assert not sim.collisions
    assert base.follower is None
    return body_x - states["a"].x - 0.2 - 0.15


def test_a_body_ahead_stops_the_robot_and_blocks_the_route(room):
    """A person steps into the robot's way: the base stops short of it, never touching
    it, and after stuck_ticks drops the route and says blocked."""
    person = MovingObstacle(0.2, ((2.5, 1.0),), appear_s=1.0)
    gap = gap_when_blocked(room, (person,), 1.0, 4.5, 2.5)
    assert 0.0 < gap < 0.15 + 0.06 + 0.05  # stopped within two radii and the guard of it


def test_a_bump_drops_the_route(room):
    """A route into the wall (the planner's mistake): contact stops the robot and the
    base reports the bump instead of pushing on."""
    sim = Simulator(room, {"a": SimRobot()}, SimConfig())
    sim.reset(0, {"a": (1.0, 1.0, np.pi)})
    base = RobotBase()
    base.follow(1, np.array([[-1.0, 1.0]]), tick=0)
    events, states = drive(sim, {"a": base}, 200)
    assert [k for _, _, k in events] == [EventKind.BUMPED]
    assert len(sim.collisions) == 1
    r, c = to_pixel(room, np.array([states["a"].x]), np.array([states["a"].y]))
    assert not colliding_points(room, r, c, 0.15 / room.resolution_m - 1e-3).any()


def test_a_body_beside_does_not_hide_one_ahead(room):
    """A person stands beside the robot's lane, nearer than the one standing in it: the
    proximity reading is the body ahead, and the robot stops short of it untouched."""
    beside = MovingObstacle(0.2, ((1.6, 1.4),))  # 0.05 m clear of the lane's edge
    ahead = MovingObstacle(0.2, ((2.0, 1.0),))
    gap = gap_when_blocked(room, (beside, ahead), 0.6, 3.5, 2.0)
    assert 0.0 < gap < 0.06 + 0.05


@pytest.mark.parametrize("person_x", [1.6, 1.8, 2.0, 2.2, 2.4])
def test_a_person_walking_across_the_lane_is_never_touched(room, person_x):
    """People cross the robot's lane at 0.4 m/s, one from each side, while another
    stands farther down the lane: whichever is nearest, the robot is never the one to
    touch anyone (it holds for a body in front that walks at it or brushes past, and
    goes on once it has passed)."""
    crossing = (MovingObstacle(0.2, ((person_x, 2.2), (person_x, 0.2)), 0.4, 0.0),
                MovingObstacle(0.2, ((person_x + 0.6, 0.2), (person_x + 0.6, 2.2)), 0.4, 1.0),
                MovingObstacle(0.2, ((4.6, 1.0),)))
    sim = Simulator(room, {"a": SimRobot()}, SimConfig(obstacles=crossing))
    sim.reset(0, {"a": (0.6, 1.0, 0.0)})
    base = RobotBase()
    base.follow(1, np.array([[4.0, 1.0]]), tick=0)
    events, _ = drive(sim, {"a": base}, 600)
    assert not sim.collisions
    assert [k for _, _, k in events] == [EventKind.DONE]


@pytest.mark.parametrize("angle_deg", [28, 35, 42, 50])
@pytest.mark.parametrize("lead_m", [-0.05, 0.0, 0.05])
def test_two_robots_whose_routes_cross_never_touch(room, angle_deg, lead_m):
    """Two robots at full speed on straight routes that cross at 28-50 degrees, due at
    the crossing together: each sees the other off to the side (beyond +-60 degrees)
    all the way; they once drove on until they touched.  Now they hold, or one passes
    first, and they never come closer than two radii."""
    a = np.radians(angle_deg)
    cross = np.array([3.0, 2.0])
    way_b = np.array([np.cos(a), -np.sin(a)])
    start_a, start_b = cross - [2.0, 0.0], cross - (2.0 + lead_m) * way_b
    sim = Simulator(room, {"a": SimRobot(), "b": SimRobot()}, SimConfig())
    sim.reset(0, {"a": (*start_a, 0.0), "b": (*start_b, -a)})
    bases = {"a": RobotBase(), "b": RobotBase()}
    bases["a"].follow(1, (cross + np.array([1.5, 0.0]))[None, :], tick=0)
    bases["b"].follow(1, (cross + 1.5 * way_b)[None, :], tick=0)
    events, _ = drive(sim, bases, 400)
    assert not sim.collisions
    assert {k for _, _, k in events} <= {EventKind.DONE, EventKind.BLOCKED}
    assert len(events) == 2  # each ends its route, or gives it up as blocked


def test_a_body_driving_alongside_does_not_hold_the_robot():
    """A peer off to the side (63 degrees) that moves exactly as the robot does: the
    reading stands still, the gap stays; the crossing check divided by that zero motion
    and the exception ended a ROS 2 robot's base thread (the robot never moved)."""
    base = RobotBase()
    reading = (0.1, 0.2)
    assert not base.holds(0.0, 0.3, reading, (reading,))
    assert not base.holds(0.0, 0.3, (0.3, 0.6), ((0.3, 0.6),))


BACKING = ControllerParams(reverse_max_m=1.0)  # the default, spelt out


def back_up(room, goal_x: float, reverse_max_m: float = 1.0,
            people: tuple[MovingObstacle, ...] = ()):
    """A robot at (2.5, 1.0) facing +x is sent to (goal_x, 1.0) behind it; (events,
    states, the speeds it drove at [m/s], the heading it turned through [rad])."""
    sim = Simulator(room, {"a": SimRobot()}, SimConfig(obstacles=people))
    sim.reset(0, {"a": (2.5, 1.0, 0.0)})
    base = RobotBase(BaseParams(ControllerParams(reverse_max_m=reverse_max_m),
                                stuck_ticks=40))
    base.follow(1, np.array([[goal_x, 1.0]]), tick=0)
    events, speeds, turned = [], [], 0.0
    states = sim.snapshot()
    for tick in range(400):
        st = states["a"]
        command, kind = base.control(tick, st.x, st.y, st.theta, st.v, st.omega,
                                     st.collisions, st.nearest)
        if kind is not None:
            events.append((tick, kind))
            break
        speeds.append(command[0])
        states = sim.step({"a": command})
        turned += abs(states["a"].omega) * 0.05
    return events, states, np.array(speeds), turned


def test_a_short_way_back_is_backed_up_instead_of_turning_round(room):
    """0.8 m straight behind the robot: it drives backwards, its heading kept, and is
    there 2.6 s sooner than turning round (pi by the turn limits) and driving on."""
    events, states, speeds, turned = back_up(room, 1.7)
    assert [k for _, k in events] == [EventKind.DONE]
    assert np.hypot(states["a"].x - 1.7, states["a"].y - 1.0) <= 0.02
    assert speeds.min() < -0.29 and speeds.max() <= 0.0 and turned < 0.05
    assert abs(states["a"].theta) < 0.02 and not states["a"].collisions
    turned_round, _, forward, spun = back_up(room, 1.7, reverse_max_m=0.0)
    assert forward.min() >= 0.0 and spun > np.pi - 0.02
    assert turned_round[0][0] - events[0][0] > 2.4 / 0.05


def test_a_long_way_back_is_driven_forwards(room):
    """Farther behind than ``reverse_max_m`` (1 m, the default): the robot turns
    round."""
    events, states, speeds, turned = back_up(room, 1.2)
    assert [k for _, k in events] == [EventKind.DONE]
    assert speeds.min() >= 0.0 and turned > np.pi - 0.02
    assert abs(abs(states["a"].theta) - np.pi) < 0.02
    assert ControllerParams().reverse_max_m == 1.0


def test_a_body_behind_a_robot_backing_up_stops_it_untouched(room):
    """A person stands in the way behind the robot, another one ahead of it: it backs
    up, stops short of the one behind within the guard, never touching, and says
    blocked (the single proximity reading is of the way it moves)."""
    person = MovingObstacle(0.2, ((1.4, 1.0),))
    ahead = MovingObstacle(0.2, ((2.95, 1.0),))  # in range all the way
    events, states, speeds, _ = back_up(room, 1.6, people=(person, ahead))
    assert [k for _, k in events] == [EventKind.BLOCKED]
    assert speeds.min() < -0.2 and not states["a"].collisions
    gap = states["a"].x - 1.4 - 0.2 - 0.15
    assert 0.0 < gap < 0.06 + 0.05


def test_a_robot_backs_up_at_most_reverse_max_m_at_a_stretch(room):
    """Sent 0.3 m back, then the way on appended in line (as near_end extends a lane):
    it backs up no more than 1 m, stops, turns round and drives the rest forwards (a
    lane appended cell by cell was swept backwards, 34 m at a stretch)."""
    sim = Simulator(room, {"a": SimRobot()}, SimConfig())
    states = sim.reset(0, {"a": (2.5, 1.0, 0.0)})
    base = RobotBase(BaseParams(BACKING))
    base.follow(1, np.array([[2.2, 1.0]]), tick=0)
    backed = 0.0
    for tick in range(800):
        if tick == 5:
            base.follow(2, np.array([[x, 1.0] for x in (1.9, 1.6, 1.3, 1.0, 0.7)]), tick,
                        append=True)
        st = states["a"]
        command, kind = base.control(tick, st.x, st.y, st.theta, st.v, st.omega,
                                     st.collisions, st.nearest)
        if kind is not None:
            assert kind == EventKind.DONE
            break
        states = sim.step({"a": command})
        if command[0] < 0:
            backed = max(backed, 2.5 - states["a"].x)
    assert kind == EventKind.DONE and abs(states["a"].x - 0.7) <= 0.02
    assert 0.85 < backed <= 1.0  # to the last waypoint within 1 m (0.9 m), within 2 cm
    assert abs(abs(states["a"].theta) - np.pi) < 0.02  # turned round once, then forwards


def collision_course(robot_xy, way_rad: float, bearing_deg: float, robot_mps: float,
                     person_mps: float, meet_s: float) -> MovingObstacle:
    """A person (0.2 m) who walks straight at a robot driving at ``robot_mps`` along
    ``way_rad`` from ``robot_xy``: it stays at ``bearing_deg`` off the robot's way (a
    constant bearing) and would touch it after ``meet_s`` [s]."""
    b = way_rad + np.radians(bearing_deg)
    cos_b = np.cos(np.radians(bearing_deg))
    closing = robot_mps * cos_b + np.sqrt((robot_mps * cos_b) ** 2 - robot_mps ** 2
                                          + person_mps ** 2)  # [m/s]
    way = np.array([np.cos(way_rad), np.sin(way_rad)])
    sight = np.array([np.cos(b), np.sin(b)])
    walk = robot_mps * way - closing * sight  # the person's velocity [m/s]
    start = np.asarray(robot_xy) + sight * (0.35 + closing * meet_s)
    end = start + walk / person_mps * 3.0
    return MovingObstacle(0.2, (tuple(start), tuple(end)), person_mps)


@pytest.mark.parametrize("bearing_deg", [62, 70, 78, 85])
def test_a_person_walking_at_the_robot_from_the_side_is_never_touched(room, bearing_deg):
    """A person walks at the robot from 62-85 degrees off its way, the robot ahead of
    them: the base held only for bodies whose way crosses its own, as a robot base
    does, and drove into the person at 70-85 degrees (a person does not hold)."""
    person = collision_course((0.6, 1.0), 0.0, bearing_deg, 0.3, 0.4, 4.0)
    sim = Simulator(room, {"a": SimRobot()}, SimConfig(obstacles=(person,)))
    sim.reset(0, {"a": (0.6, 1.0, 0.0)})
    base = RobotBase()
    base.follow(1, np.array([[5.5, 1.0]]), tick=0)
    events, _ = drive(sim, {"a": base}, 600)
    assert not sim.collisions
    assert [k for _, _, k in events] == [EventKind.DONE]


@pytest.mark.parametrize("bearing_deg", [-75, 62, 75])
def test_a_person_walking_at_a_robot_backing_up_is_never_touched(room, bearing_deg):
    """The same while the robot backs up: a person walking at a backing robot from 60
    degrees touched it (the bundled map, two people crossing it)."""
    person = collision_course((2.5, 1.0), np.pi, bearing_deg, 0.3, 0.4, 2.0)
    _, states, speeds, _ = back_up(room, 1.6, people=(person,))
    assert not states["a"].collisions
    assert speeds.min() < -0.1  # it did back up


@pytest.mark.parametrize("brakes", [False, True])
def test_a_peer_off_to_the_side_that_brakes_for_the_robot_is_not_held_for(brakes):
    """A body 75 degrees off the robot's way (the robot speeding up at 0.1 m/s) comes
    at it at 0.3 m/s, the robot ahead of it: one that keeps its speed (a person) holds
    the robot; one that brakes hard (a base holding for this robot) does not, so two
    robots do not both stop where one would have passed."""
    base = RobotBase()
    base.follow(1, np.array([[9.0, 0.0]]), tick=0)
    dt, decel = 0.05, base.params.controller.limits.max_accel_mps2
    b = np.radians(75)
    sight = np.array([np.cos(b), np.sin(b)])
    closing = 0.1 * np.cos(b) + np.sqrt((0.1 * np.cos(b)) ** 2 - 0.1 ** 2 + 0.3 ** 2)
    walk = np.array([0.1, 0.0]) - closing * sight  # 0.3 m/s, straight at the robot
    body = sight * 0.48  # its centre, from the robot's [m]
    commands = []
    for tick in range(4):
        offset = body - sight * 0.15  # the reading: the surface facing the robot
        command, _ = base.control(tick, 0.005 * tick, 0.0, 0.0, 0.1, 0.0, 0, None,
                                  (tuple(offset),))
        commands.append(command[0])
        speed = 0.3 - (decel * dt * (tick + 1) if brakes else 0.0)
        body = body + (walk * speed / 0.3 - [0.1, 0.0]) * dt
    assert commands[0] > 0.0
    assert (commands[3] > 0.0) == brakes
