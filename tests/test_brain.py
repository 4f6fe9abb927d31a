"""One agent brain with a robot base in the real simulator: peers' claims, routes, and
a lost body's cells."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from conftest import SMALL_MAP, shared_map

from fleet.coordinator.completion_book import completion_book, edge_points
from fleet.coordinator.coverage_book import CoverageBook
from fleet.core.completion import NO_WAY_IN, REACH_M
from fleet.core.fleet_world import BODY_GUARD_M, PLANNING_CLEARANCE_M, build_world
from fleet.core.footprint import RobotSpec
from fleet.core.geometry import segment_is_clear
from fleet.core.maps import load_map
from fleet.core.robot_base import BaseParams, EventKind, RobotBase
from fleet.sim.simulator import SimConfig, SimRobot, Simulator
from robot_agent.brain import (
    BLOCKED_AVOID_M,
    LEAVE_PX,
    MAX_STRIKES,
    PARK_CLEAR_M,
    VISIT_TOLERANCE_M,
    AgentBrain,
    GiveUp,
    Mode,
)


@pytest.fixture(scope="module")
def world():
    occ = load_map(SMALL_MAP)
    return occ, build_world(occ, RobotSpec(0.15), "center")


def test_no_robot_heads_into_a_place_a_peer_with_priority_claims(world):
    """The cell a peer with priority heads for, and its edge neighbours, are not entered;
    a peer without priority does not hold the place (its base gives way)."""
    _, world = world
    grid = world.grid
    start = int(np.argmax((grid.neighbours[:, ::2] >= 0).all(axis=1)))  # 4 edge neighbours
    x0, y0 = world.anchor_xy(start)
    free = AgentBrain(world, "robot_1", rank=0)
    free.assign(list(range(world.n_cells)), 1)
    first = free.decide(EventKind.WAKE, 0, x0, y0)
    assert len(first.waypoints) and free.target >= 0 and first.covered == [start]
    claimed = free.target
    zone = {claimed, *(int(m) for m in grid.neighbours[claimed, ::2] if m >= 0)}
    brain = AgentBrain(world, "robot_2", rank=1)
    brain.assign(list(range(world.n_cells)), 1)
    brain.peer("robot_1", -1, claimed, 0)  # priority, heading for the cell
    decision = brain.decide(EventKind.WAKE, 0, x0, y0)
    assert brain.target not in zone
    assert brain.target >= 0 or len(decision.waypoints) == 0
    lower = AgentBrain(world, "robot_1", rank=0)
    lower.assign(list(range(world.n_cells)), 1)
    lower.peer("robot_2", -1, claimed, 1)  # no priority: its target does not block
    lower.decide(EventKind.WAKE, 0, x0, y0)
    assert lower.target == claimed


def alone_on_open_floor(occ, world) -> tuple[AgentBrain, Simulator, object, RobotBase]:
    """(brain, simulator, robot state, base) of one robot given the whole floor, standing
    on its most open cell (all four edge neighbours free)."""
    start = int(np.argmax((world.grid.neighbours[:, ::2] >= 0).all(axis=1)))
    x0, y0 = world.anchor_xy(start)
    brain = AgentBrain(world, "robot_1", rank=0)
    brain.assign(list(range(world.n_cells)), 1)
    sim = Simulator(occ, {"robot_1": SimRobot()}, SimConfig())
    return brain, sim, sim.reset(0, {"robot_1": (x0, y0, 0.0)})["robot_1"], RobotBase(BaseParams())


def test_a_brain_and_its_base_cover_cells_one_route_at_a_time(world):
    """The brain answers only the base's events; every route it hands out ends on the
    anchor of the cell it heads for, and the cell counts as covered when it is done."""
    occ, world = world
    brain, sim, st, base = alone_on_open_floor(occ, world)
    covered, events, stops = [], 0, 0
    for tick in range(3000):
        command, kind = base.control(tick, st.x, st.y, st.theta, st.v, st.omega,
                                     st.collisions, st.nearest)
        if kind is not None:
            events += 1
            if kind == EventKind.DONE and brain.target >= 0:
                assert np.hypot(*(world.anchor_xy(brain.target) - (st.x, st.y))) < 0.03
            decision = brain.decide(kind, tick, st.x, st.y, events, base.route_id)
            covered += decision.covered
            base.follow(events if len(decision.waypoints) else base.route_id,
                        decision.waypoints, tick, decision.wake_ticks, decision.append,
                        decision.lookahead_m)
            command, _ = base.control(tick, st.x, st.y, st.theta, st.v, st.omega,
                                      st.collisions, st.nearest)
        moving = abs(st.v) > 0.2
        st = sim.step({"robot_1": command})["robot_1"]
        stops += moving and abs(st.v) < 0.2
    assert len(covered) == len(set(covered)) >= 40
    assert events <= len(covered) + 5  # about one question per cell, not one per tick
    assert not sim.collisions
    # Each next cell is appended as the robot nears the one it drives to: it brakes
    # only where the path turns (48 stops for 73 cells here), not at every cell.
    assert stops <= 0.75 * len(covered), (stops, len(covered))  # 71 for 70 before


def cover_alone(occ, world, ticks: int, flow: bool) -> tuple[list[int], list[int], int]:
    """(cells covered in order, the tick of each, ticks driven as a curve) of one brain
    and its base on the floor, from its most open cell; ``flow``: the routes' marks
    reach the base (else every turn is a stop and a turn in place)."""
    brain, sim, st, base = alone_on_open_floor(occ, world)
    covered, when, curving, events = [], [], 0, 0
    for tick in range(ticks):
        command, kind = base.control(tick, st.x, st.y, st.theta, st.v, st.omega,
                                     st.collisions, st.nearest)
        if kind is not None:
            events += 1
            decision = brain.decide(kind, tick, st.x, st.y, events, base.route_id)
            covered += decision.covered
            when += [tick] * len(decision.covered)
            base.follow(events if len(decision.waypoints) else base.route_id,
                        decision.waypoints, tick, decision.wake_ticks, decision.append,
                        decision.lookahead_m, decision.flow if flow else ())
            command, _ = base.control(tick, st.x, st.y, st.theta, st.v, st.omega,
                                      st.collisions, st.nearest)
        curving += base.follower is not None and base.follower.on_curve
        st = sim.step({"robot_1": command})["robot_1"]
    assert not sim.collisions
    return covered, when, curving


def test_a_brain_plans_a_lanes_u_turn_that_its_base_drives_as_one_curve(world):
    """Near a lane's end the brain plans the shift and the next lane's start at once,
    and its base drives the two quarter turns as one curve: the same cells covered in
    the same order, the first 70 of them sooner than turning in place at each end."""
    occ, world = world
    covered, when, curving = cover_alone(occ, world, 3000, flow=True)
    plain, plain_when, plain_curving = cover_alone(occ, world, 3000, flow=False)
    assert plain_curving == 0 and curving > 100
    assert len(covered) == len(set(covered)) >= 70
    assert covered[:70] == plain[:70]
    # Measured: the 70th cell at tick 2799 against 2901 (two U-turns on this small map).
    assert when[69] < plain_when[69] - 60, (when[69], plain_when[69])


def test_events_about_an_older_route_are_not_taken_for_the_latest(world):
    """Answers and events cross in a paced run: the base reports NEAR_END and DONE of
    the route it has while the brain has already extended it.  Neither may count the
    cell the extension drives to: every claim stays within reach of where the robot
    stands, and the brain plans on from the cell the robot stands on."""
    occ, world = world
    brain, _, st, _ = alone_on_open_floor(occ, world)
    first = brain.decide(EventKind.WAKE, 0, st.x, st.y, 1)
    a = brain.target
    ax, ay = world.anchor_xy(a)
    # Near the end of route 1, the brain appends the move on to the next cell.
    extended = brain.decide(EventKind.NEAR_END, 10, ax - 0.1 * (ax - st.x), ay, 2, 1)
    b = brain.target
    assert len(first.waypoints) and len(extended.waypoints) and b not in (a, -1)
    # The base never got that extension: it reports its route 1 again, standing at a.
    stale_near = brain.decide(EventKind.NEAR_END, 12, ax, ay, 3, 1)
    assert stale_near.covered == [] and brain.target == b
    done = brain.decide(EventKind.DONE, 14, ax, ay, 4, 1)
    assert b not in done.covered and world.claims_near(done.covered, (ax, ay))
    assert brain.state.cell == a and len(done.waypoints)  # planned on from a
    # The new route is route 4: its own NEAR_END counts the cell it drives to.
    c = brain.target
    cx, cy = world.anchor_xy(c)
    assert c in brain.decide(EventKind.NEAR_END, 20, cx, cy, 5, 4).covered


def test_a_lost_body_blocks_every_anchor_within_two_radii_of_it(world):
    _, world = world
    book = CoverageBook(world, ["robot_1", "robot_2"])
    anchors = world.to_xy(world.grid.anchors)
    a = int(np.argmax((world.grid.neighbours[:, ::2] >= 0).all(axis=1)))
    b = int(world.grid.neighbours[a, 0])
    body = (anchors[a] + anchors[b]) / 2  # stopped half-way between two cells
    positions = {"robot_1": int(world.grid.neighbours[b, 0]), "robot_2": a}
    book.partition(positions)
    book.robot_lost("robot_2", {"robot_1": positions["robot_1"]}, -1, tuple(body))
    gap = np.hypot(*(anchors - body).T)
    reach = 2 * world.floor.robot.radius_m + BODY_GUARD_M
    assert book.blocked[gap < reach].all()
    assert book.blocked[[a, b]].all() and (gap < reach).sum() >= 4  # both cells and more
    assert not book.blocked[gap >= reach].any()


def test_a_lost_peer_blocks_what_the_coordinator_gives_up_and_no_more(world):
    """The brain and the coverage book agree on a lost body: the cells it blocks for the
    planner are exactly the ones the book gives up (else a robot waits for good on a
    cell the coordinator still counts on)."""
    _, world = world
    anchors = world.to_xy(world.grid.anchors)
    a = int(np.argmax((world.grid.neighbours[:, ::2] >= 0).all(axis=1)))
    b = int(world.grid.neighbours[a, 0])
    body = tuple((anchors[a] + anchors[b]) / 2)
    book = CoverageBook(world, ["robot_1", "robot_2"])
    positions = {"robot_1": int(world.grid.neighbours[b, 0]), "robot_2": a}
    book.partition(positions)
    book.robot_lost("robot_2", {"robot_1": positions["robot_1"]}, -1, body)
    brain = AgentBrain(world, "robot_1", rank=0)
    brain.peer("robot_2", a, b, 1)
    brain.lost_peer("robot_2", *body)
    assert "robot_2" not in brain.peers
    assert brain.blocked_cells() == set(np.nonzero(book.blocked)[0].tolist())


def test_a_brain_drives_an_edge_pass_run_in_one_route_along_the_wall(world):
    """Completion points of one edge-pass run go out as one route, in order, reached
    within millimetres; the robot sweeps them all without touching the wall. A route
    given up on the way gives the points it has not reached back, but the one it was
    at."""
    occ, world = world
    anchors = world.to_xy(world.grid.anchors)
    rows = {"robot_1": [(float(k), x, y, 0.0) for k, (x, y) in enumerate(anchors)]}
    points = completion_book(world, rows, ["robot_1"]).points
    # An open run: half a ring (one handed out whole repeats its first point last, and
    # one entered in its middle is driven to that seam; the rest is another trip).
    run = points[points[:, 4] == points[0, 4]]
    run = run[:max(len(run) // 2, min(len(run), 5))]
    assert len(run) >= 5 and not np.allclose(run[0, :2], run[-1, :2])
    brain = AgentBrain(world, "robot_1", rank=0)
    brain.assign([], 1)  # no cells: straight to the completion points
    brain.visit(run)
    origin = world.floor.lattice.pixel_to_world(run[0, 2] + 0.5, run[0, 3] + 0.5)
    sim = Simulator(occ, {"robot_1": SimRobot()}, SimConfig())
    st = sim.reset(0, {"robot_1": (float(origin[0]), float(origin[1]), 0.0)})["robot_1"]
    decision = brain.decide(EventKind.WAKE, 0, st.x, st.y, 1)
    assert decision.tolerance_m == VISIT_TOLERANCE_M
    route = decision.waypoints
    along = [int(np.argmin(np.hypot(*(route - p[:2]).T))) for p in run]
    assert len(run) == len(brain.chain) and along == sorted(along)  # all, in order
    base = RobotBase(BaseParams())
    base.follow(1, route, 0, flow=decision.flow, tolerance_m=decision.tolerance_m)
    passed = np.full(len(run), np.inf)
    for tick in range(1, 20_000):
        command, kind = base.control(tick, st.x, st.y, st.theta, st.v, st.omega,
                                     st.collisions, st.nearest)
        passed = np.minimum(passed, np.hypot(*(run[:, :2] - (st.x, st.y)).T))
        if kind is not None:
            assert kind == EventKind.DONE
            break
        st = sim.step({"robot_1": command})["robot_1"]
    assert not sim.collisions
    assert passed.max() < REACH_M
    # Given up half-way: the points after the one it stands at go back (and out again,
    # from there), that one not.
    brain = AgentBrain(world, "robot_1", rank=0)
    brain.assign([], 1)
    brain.visit(run)
    brain.decide(EventKind.WAKE, 0, float(origin[0]), float(origin[1]), 1)
    half = len(run) // 2
    brain.decide(EventKind.BLOCKED, 10, float(run[half, 0]), float(run[half, 1]), 2, 1)
    again = sorted(int(p[5]) for p in [*brain.visits, *brain.chain] if p[4] == run[0, 4])
    assert again == list(range(half + 1, len(run)))
    # Held up by a body: its intents say the cell it stands on (its peers' routes keep
    # off it), and the cells of the points just ahead are left a while.
    x, y = float(run[half, 0]), float(run[half, 1])
    here = world.cell_of(x, y)
    assert here < 0 or brain.state.cell == here
    ahead = {world.cell_of(float(p[0]), float(p[1])) for p in run[half + 1:]
             if np.hypot(p[0] - x, p[1] - y) < BLOCKED_AVOID_M} - {-1}
    assert ahead and ahead <= set(brain.avoid)


def test_a_robot_without_a_checked_way_out_is_not_routed_through_a_wall(tmp_map):
    """Held up beside a pillar with no reachable pixel near it (peers' bodies stand
    there), a completing robot whose cell's anchor lies behind the pillar gets no
    route: it drove blind to the anchor through the pillar's corner (hbrs_c069_lab)."""
    grey = np.zeros((44, 64), dtype=np.uint8)
    grey[2:-2, 2:-2] = 254
    grey[18:24, 30:36] = 0  # a 0.3 m pillar, x 1.5-1.8 m, y 1.0-1.3 m
    occ = load_map(tmp_map(grey))
    world = build_world(occ, RobotSpec(0.15), "corner")
    brain = AgentBrain(world, "robot_1", rank=0)
    brain.state.cell = world.cell_of(1.2, 1.15)  # west of the pillar
    assert brain.state.cell >= 0
    here = np.array([1.952, 1.15])  # 15.2 cm east of it
    fl = world.floor
    r, c = (int(v) for v in fl.lattice.world_to_pixel(here[0], here[1]))
    hemmed = fl.reachable.copy()
    hemmed[max(r - 10, 0):r + 11, max(c - 10, 0):c + 11] = False
    gr, gc = (int(v) for v in fl.lattice.world_to_pixel(1.2, 1.15))
    goal = np.array([1.2, 1.15, gr, gc])
    assert brain._route_to(here, goal, (fl.blocked_padded, hemmed)) is None


def test_a_ring_into_a_recess_is_driven_through_from_where_it_has_a_way_in():
    """The edge pass into a recess of hbrs_c069_lab: its vertices there have no way in
    (``NO_WAY_IN``).  The robot sets out for a vertex that has one, drives the ring
    through the recess and out, ends where a way out starts, and touches nothing."""
    occ = load_map(shared_map("hbrs_c069_lab"))
    world = build_world(occ, RobotSpec(0.15), "center")
    points, _ = edge_points(world, world.fine_floor)
    blind = np.flatnonzero((points[:, 2] == NO_WAY_IN)
                           & (np.hypot(points[:, 0] - 5.5, points[:, 1] - 4.4) < 0.2))
    run = points[points[:, 4] == points[blind[0], 4]]
    places = points[blind, 5]
    run = run[(run[:, 5] >= places.min() - 8) & (run[:, 5] <= places.max() + 8)]
    brain = AgentBrain(world, "robot_1", rank=0)
    brain.assign([], 1)
    brain.visit(run)
    start = run[0]
    x, y = world.floor.lattice.pixel_to_world(start[2] + 0.5, start[3] + 0.5)
    decision = brain.decide(EventKind.WAKE, 0, float(x), float(y), 1)
    chain = np.array(brain.chain)
    assert chain[0, 2] != NO_WAY_IN and chain[-1, 2] != NO_WAY_IN
    assert (chain[:, 2] == NO_WAY_IN).sum() >= len(blind)
    sim = Simulator(occ, {"robot_1": SimRobot()}, SimConfig())
    st = sim.reset(0, {"robot_1": (float(x), float(y), 0.0)})["robot_1"]
    base = RobotBase(BaseParams())
    base.follow(1, decision.waypoints, 0, flow=decision.flow, tolerance_m=decision.tolerance_m)
    for tick in range(1, 20_000):
        command, kind = base.control(tick, st.x, st.y, st.theta, st.v, st.omega,
                                     st.collisions, st.nearest)
        if kind is not None:
            assert kind == EventKind.DONE
            break
        st = sim.step({"robot_1": command})["robot_1"]
    assert not sim.collisions
    assert np.hypot(st.x - chain[-1, 0], st.y - chain[-1, 1]) < 0.01


def test_visit_points_with_origins_off_the_lattice_are_dropped(world):
    """A hand-out's origins are lattice pixels, or NO_WAY_IN on an edge-pass run; a
    point with any other origin is not the coordinator's and is left out (routing to it
    would index outside the lattice)."""
    _, world = world
    h = world.floor.reachable.shape[0]
    x, y = world.anchor_xy(0)
    brain = AgentBrain(world, "robot_1", rank=0)
    brain.visit(np.array([[x, y, 5.0, 5.0, -1.0, 0.0],  # kept
                          [x, y, float(h), 5.0, -1.0, 0.0],
                          [x, y, -3.0, 5.0, 0.0, 1.0],
                          [x, y, NO_WAY_IN, NO_WAY_IN, -1.0, 0.0],  # a lone point
                          [x, y, NO_WAY_IN, NO_WAY_IN, 2.0, 4.0]]))  # kept
    assert [p[2] for p in brain.visits] == [5.0, NO_WAY_IN]


def test_a_move_led_in_by_a_wall_reaches_its_first_point(tmp_map):
    """A robot a few millimetres from a wall and 2 cm from its move's first point is to
    reach that point, not pass it within the base's 2 cm: passed, the base drove
    straight on to the second, a leg nobody checked, into the wall
    (aws_small_warehouse, 3 robots, other starts).  In the open, or with the first
    point farther off, the base may pass it as ever."""
    grey = np.zeros((44, 64), dtype=np.uint8)
    grey[2:-2, 2:-2] = 254  # a 3 m x 2 m room
    occ = load_map(tmp_map(grey))
    world = build_world(occ, RobotSpec(0.15), "center")
    brain = AgentBrain(world, "robot_1", rank=0)
    x, y = occ.pixel_to_world(np.array(2.0 + 0.154 / occ.resolution_m), np.array(20.0))
    x, y = float(x), float(y)  # 4 mm below the top wall
    down = -1.0 if occ.pixel_to_world(np.array(10.0), np.array(20.0))[1] < y else 1.0
    along = np.array([[x + 0.015, y], [x + 1.0, y]])  # on along the wall
    away = np.array([[x + 0.015, y], [x + 0.015, y + down * 1.0]])
    assert not brain._may_pass_first(x, y, along)
    assert brain._may_pass_first(x, y, np.array([[x + 0.05, y], [x + 1.0, y]]))
    mx, my = (float(v) for v in occ.pixel_to_world(np.array(22.0), np.array(32.0)))
    assert brain._may_pass_first(mx, my, np.array([[mx + 0.015, my], [mx + 1.0, my]]))
    assert brain._may_pass_first(x, y, away)  # straight away from the wall


def test_the_way_out_from_by_a_wall_keeps_a_margin_from_it():
    """A robot 5 mm from a wall (it stood at an edge-pass point) is led out along a leg
    that clears the walls by the edge pass's margin.  Checked at the bare radius, the
    leg chosen cleared a wall corner by 0.15 mm; driven 0.35 mm off its line, it
    touched, and the robot bumped on there 144 times (turtlebot3_house, other starts)."""
    occ = load_map(shared_map("turtlebot3_house"))
    world = build_world(occ, RobotSpec(0.15), "center")
    brain = AgentBrain(world, "robot_1", rank=0)
    # A peer 0.4 m off: ways out that lead nearer to it come last.
    brain.peer("robot_3", 722, -1, 1, 1.6702, 1.3983, "completing")
    fl = world.floor
    here = np.array(fl.lattice.world_to_pixel(np.array(1.5638), np.array(1.0557)), dtype=float)
    start = brain._way_out(here, brain.lattice)
    assert start is not None
    goal = np.array(start, dtype=float) + 0.5
    lead = here + (goal - here) * min(LEAVE_PX / float(np.hypot(*(goal - here))), 1.0)
    margin_px = 0.001 / fl.lattice.resolution_m
    true_px = (fl.robot.radius_m - PLANNING_CLEARANCE_M) / fl.lattice.resolution_m
    assert segment_is_clear(fl.blocked_padded, lead[0], lead[1], goal[0], goal[1],
                            true_px + margin_px)


def test_a_visit_point_in_a_lost_bodys_cell_is_driven_to_not_waited_for(world):
    """A lost body blocks the cells round it for the sweep, but a visit point in one of
    them, clear of the body (two radii and a guard), is a goal like any other: the
    routes are checked round the body's disk (turtlebot3_world: points 0.4 m from a
    body were waited out as if a peer parked there, then given up)."""
    _, world = world
    anchors = world.anchors_xy
    a = int(np.argmax((world.grid.neighbours >= 0).all(axis=1)))  # 8 neighbours
    body = tuple(anchors[a])
    brain = AgentBrain(world, "robot_1", rank=0)
    brain.assign([], 1)
    brain.lost_peer("robot_2", *body)
    body_cells = set(brain.bodies["robot_2"].tolist())
    fl = world.floor
    goal = None
    for angle in np.linspace(0, 2 * np.pi, 48, endpoint=False):
        xy = np.array(body) + 0.42 * np.array([np.cos(angle), np.sin(angle)])
        r, c = (int(v) for v in fl.lattice.world_to_pixel(xy[0], xy[1]))
        if world.cell_of(*xy) in body_cells and brain.lattice[1][r, c]:
            goal = np.array([xy[0], xy[1], r, c, -1.0, 0.0])
            break
    assert goal is not None
    gaps = np.hypot(*(anchors - body).T)
    start = anchors[int(np.argmin(np.where(gaps > 1.0, gaps, np.inf)))]
    brain.visit(goal[None, :])
    decision = brain.decide(EventKind.WAKE, 0, float(start[0]), float(start[1]), 1)
    assert len(decision.waypoints) and brain.mode == "completing"
    np.testing.assert_allclose(decision.waypoints[-1], goal[:2])


def test_a_route_held_up_far_from_its_points_gives_them_back_a_few_times(world):
    """Held at the start of its route to a run of points, far from all of them, a robot
    gives every point back (it once gave up a pillar's ring point by point, held again
    and again by a peer where it stood); held MAX_STRIKES times, the first is given up."""
    _, world = world
    anchors = world.anchors_xy
    rows = {"robot_1": [(float(k), x, y, 0.0) for k, (x, y) in enumerate(anchors)]}
    points = completion_book(world, rows, ["robot_1"]).points
    run = points[points[:, 4] == points[0, 4]][:8]
    gaps = np.hypot(*(anchors - run[0, :2]).T)
    here = anchors[int(np.argmin(np.where(gaps > 1.5, gaps, np.inf)))]
    brain = AgentBrain(world, "robot_1", rank=0)
    brain.assign([], 1)
    brain.visit(run)
    x, y = float(here[0]), float(here[1])
    brain.decide(EventKind.WAKE, 0, x, y, 1)
    first = brain.chain[0][5]
    for strike in range(1, MAX_STRIKES + 1):
        brain.decide(EventKind.BLOCKED, 100 * strike, x, y, strike + 1, strike)
        places = sorted(int(p[5]) for p in [*brain.visits, *brain.chain])
        if strike < MAX_STRIKES:
            assert places == sorted(int(p) for p in run[:, 5])
        else:
            assert first not in places and len(places) == len(run) - 1


def test_a_peer_that_held_a_route_up_is_routed_round_where_it_stands(tmp_map):
    """Held up by a peer on its way to a visit point, a robot routes round the peer
    where its intents say it stands, not round its cell's anchor (up to 0.2 m off: a
    route round the anchor could lead through the peer, turtlebot3_world)."""
    grey = np.zeros((64, 84), dtype=np.uint8)
    grey[2:-2, 2:-2] = 254  # a 4 x 3 m room
    world = build_world(load_map(tmp_map(grey)), RobotSpec(0.15), "center")
    anchors = world.anchors_xy
    fl = world.floor
    y = anchors[np.argmin(np.abs(anchors[:, 1] - np.median(anchors[:, 1]))), 1]
    row = np.flatnonzero(np.abs(anchors[:, 1] - y) < 0.05)  # a row across the room
    row = row[np.argsort(anchors[row, 0])]
    start, goal_xy, middle = anchors[row[1]], anchors[row[-2]], row[len(row) // 2]
    r, c = (int(v) for v in fl.lattice.world_to_pixel(goal_xy[0], goal_xy[1]))
    for side in (1.0, -1.0):
        peer = anchors[middle] + [0.0, side * 0.12]  # on its cell, 12 cm off the anchor
        brain = AgentBrain(world, "robot_1", rank=0)
        brain.assign([], 1)
        brain.visit(np.array([[goal_xy[0], goal_xy[1], r, c, -1.0, 0.0],
                              [goal_xy[0], goal_xy[1] + 0.01, r, c, -1.0, 0.0]]))
        brain.peer("robot_2", int(middle), -1, 1, float(peer[0]), float(peer[1]))
        brain.decide(EventKind.WAKE, 0, float(start[0]), float(start[1]), 1)
        held = peer + np.array([-0.36, 0.0])
        decision = brain.decide(EventKind.BLOCKED, 100, float(held[0]), float(held[1]), 2, 1)
        assert "robot_2" in brain.held_by
        route = np.vstack([held, decision.waypoints])
        assert len(route) >= 3  # round the peer
        steps = np.linspace(0, 1, 50)[:, None, None]
        along = route[:-1][None] + steps * (route[1:] - route[:-1])[None]
        assert np.hypot(*(along - peer).reshape(-1, 2).T).min() >= 0.30


def test_a_robot_beside_a_lost_body_by_a_wall_is_routed_round_the_body(world):
    """A robot stands between a lost body and a wall, closer to the body than routes
    round it allow: its way on keeps two radii from the body (it was given the map's
    own route, through the body, and its base held it there for good:
    turtlebot3_world, robot_1 lost at 150 s, 12 points given up)."""
    _, world = world
    body = (-1.2954, 1.5856)
    points, _ = edge_points(world, world.fine_floor, (body,))
    goal = points[int(np.argmin(np.hypot(points[:, 0] + 1.15, points[:, 1] - 1.97)))]
    assert np.hypot(goal[0] + 1.15, goal[1] - 1.97) < 0.05
    brain = AgentBrain(world, "robot_1", rank=0)
    brain.assign([], 1)
    brain.lost_peer("robot_2", *body)
    brain.visit(goal[None, :])
    here = np.array([-1.6, 1.78])
    decision = brain.decide(EventKind.WAKE, 0, float(here[0]), float(here[1]), 1)
    assert len(decision.waypoints)
    route = np.vstack([here, decision.waypoints])
    steps = np.linspace(0, 1, 100)[:, None, None]
    along = route[:-1][None] + steps * (route[1:] - route[:-1])[None]
    assert np.hypot(*(along - body).reshape(-1, 2).T).min() >= 0.30


def test_an_idle_robot_parks_clear_of_the_cells_left(world):
    """An idle robot standing within PARK_CLEAR_M of a cell still to cover, but not on a
    neighbour of it, drives to the nearest cell clear of it; one clear already stays
    (the bundled map, a robot lost at 2 s: an idle robot 0.52 m from a peer's last cell
    held that peer's base up until the run stalled)."""
    _, world = world
    grid = world.grid
    res = world.floor.lattice.resolution_m
    target = int(np.argmax((grid.neighbours >= 0).all(axis=1)))  # 8 neighbours
    gaps = np.hypot(*(grid.anchors - grid.anchors[target]).T) * res
    ring = set(grid.neighbours[target].tolist())
    near = [c for c in np.argsort(gaps) if 0.4 < gaps[c] < PARK_CLEAR_M and c not in ring]
    far = [c for c in np.argsort(gaps) if gaps[c] > PARK_CLEAR_M + 0.3]
    assert near and far
    for start, moves in ((int(near[0]), True), (int(far[0]), False)):
        brain = AgentBrain(world, "robot_2", rank=1)
        brain.assign([], 1)
        brain.merge_coverage([c for c in range(world.n_cells) if c != target])
        x0, y0 = world.anchor_xy(start)
        decision = brain.decide(EventKind.WAKE, 0, x0, y0)
        if not moves:
            assert len(decision.waypoints) == 0 and not brain.route
            continue
        goal = brain.route[-1] if brain.route else brain.target
        assert goal >= 0 and len(decision.waypoints)
        assert np.hypot(*(grid.anchors[goal] - grid.anchors[target])) * res > PARK_CLEAR_M


def test_an_idle_robot_parks_clear_of_a_busy_peer(world):
    """An idle robot with nothing left to cover moves clear of a peer in the completion
    within PARK_CLEAR_M of it, and stays beside an idle or a moving one: an idle
    robot parked on a run of a peer's completion points, whose base then held the peer
    there until the run stalled (turtlebot3_world, an agent killed at 62.5 s)."""
    _, world = world
    grid = world.grid
    res = world.floor.lattice.resolution_m
    here = int(np.argmax((grid.neighbours >= 0).all(axis=1)))  # 8 neighbours
    peer = int(grid.neighbours[here, 0])  # the east neighbour, 0.3 m off
    px, py = world.anchor_xy(peer)
    x0, y0 = world.anchor_xy(here)
    for mode, moves in (("completing", True), ("idle", False), ("moving", False)):
        brain = AgentBrain(world, "robot_2", rank=1)
        brain.assign([], 1)
        brain.merge_coverage(list(range(world.n_cells)))  # nothing left to cover
        brain.peer("robot_1", peer, -1, 0, float(px), float(py), mode)
        decision = brain.decide(EventKind.WAKE, 0, float(x0), float(y0))
        if not moves:
            assert len(decision.waypoints) == 0 and brain.mode == Mode.IDLE
            continue
        goal = brain.route[-1] if brain.route else brain.target
        assert goal >= 0 and len(decision.waypoints)
        assert np.hypot(*(grid.anchors[goal] - grid.anchors[peer])) * res > PARK_CLEAR_M


def test_a_robot_that_moved_off_its_last_point_plans_its_way_from_where_it_stands(world):
    """A route from a visit point goes back by the point's origin only while the robot
    still stands there: one that parked after its last point (a cell move) and then got
    a new point drove from the parking cell straight back to the old origin, a leg
    nobody checked, into a pillar (turtlebot3_world, an agent killed at 10 s)."""
    _, world = world
    fl = world.floor
    blocked_padded = fl.blocked_padded
    true_px = (fl.robot.radius_m - PLANNING_CLEARANCE_M) / fl.lattice.resolution_m

    def px(x, y):
        return np.array(fl.lattice.world_to_pixel(np.array(x), np.array(y)), dtype=float)

    origin = px(-1.275, -1.325)  # the old point's origin, below the pillar at (-1.1, -1.1)
    ox, oy = world.to_xy((np.floor(origin) + 0.5)[None])[0]
    point = (float(ox) - 0.03, float(oy))
    parked = (-1.185, -0.591)  # above the pillar
    assert fl.reachable[int(origin[0]), int(origin[1])]
    assert not segment_is_clear(blocked_padded, *px(*parked), *origin, true_px)
    brain = AgentBrain(world, "robot_1", rank=0)
    brain.assign([], 1)
    brain.merge_coverage(list(range(world.n_cells)))
    brain.visit(np.array([[*point, int(origin[0]), int(origin[1]), -1.0, 0.0]]))
    assert len(brain.decide(EventKind.WAKE, 0, float(ox), float(oy), 1).waypoints)
    brain.decide(EventKind.DONE, 40, *point, 2, 1)  # reached: it stands at the point
    assert brain.resume is not None
    far = completion_book(world, {"robot_1": [(0.0, 0.4, -1.8, 0.0), (1.0, 0.5, -1.8, 0.0)]},
                          ["robot_1"]).points
    far = far[np.hypot(far[:, 0] - 0.4, far[:, 1] + 1.8) < 1.0][:1]
    assert len(far)
    brain.visit(far)
    decision = brain.decide(EventKind.NEWS, 400, *parked, 3)
    first = px(*decision.waypoints[0])
    assert len(decision.waypoints)
    assert segment_is_clear(blocked_padded, *px(*parked), *first, true_px)


def test_points_reached_before_are_driven_when_handed_out_again(world):
    """The coordinator hands a reached edge-pass point out again while the long leg
    into or out of it is undriven (the robot came to it from elsewhere): the robot
    drives to it and on along the run, instead of leaving it out as tried
    (turtlebot3_world: a 1.9 m leg along the top wall was never driven, 0.045 m^2
    missed).  A point it gave up stays left out."""
    _, world = world
    anchors = world.anchors_xy
    rows = {"robot_1": [(float(k), x, y, 0.0) for k, (x, y) in enumerate(anchors)]}
    points = completion_book(world, rows, ["robot_1"]).points
    run = points[points[:, 4] == points[0, 4]][:6]
    brain = AgentBrain(world, "robot_1", rank=0)
    brain.assign([], 1)
    brain.visit(run)
    origin = world.floor.lattice.pixel_to_world(run[0, 2] + 0.5, run[0, 3] + 0.5)
    brain.decide(EventKind.WAKE, 0, float(origin[0]), float(origin[1]), 1)
    assert len(brain.chain) == len(run)
    end = run[-1]
    brain.decide(EventKind.DONE, 100, float(end[0]), float(end[1]), 2, 1)
    assert not brain.chain and not brain.visits
    brain.visit(run[-2:])  # the last leg, undriven as far as the coordinator knows
    assert len(brain.visits) == 2
    route = brain.decide(EventKind.WAKE, 110, float(end[0]), float(end[1]), 3).waypoints
    assert len(brain.chain) == 2
    assert all(np.hypot(*(route - p[:2]).T).min() < 1e-9 for p in run[-2:])
    # Given up where it stood (held by the point): that one is left out of a new list.
    held = brain.chain[0]
    brain.decide(EventKind.BLOCKED, 120, float(held[0]), float(held[1]), 4, 3)
    brain.visit(run[-2:])
    assert not any(np.allclose(p[:2], held[:2]) for p in brain.visits)


def test_a_robot_that_waited_long_with_its_last_points_given_up_holds(world):
    """A robot that has waited past its patience, whose last pending points are given
    up while it looks for a route (none leads in: NO_WAY_IN), holds; it used to pop
    the next point from the empty list and the agent died (willow_garage, 3 robots)."""
    _, world = world
    x, y = world.anchor_xy(0)
    brain = AgentBrain(world, "robot_1", rank=0)
    brain.assign([], 1)
    brain.visit(np.array([[x, y, NO_WAY_IN, NO_WAY_IN, 2.0, 4.0],
                          [x, y, NO_WAY_IN, NO_WAY_IN, 2.0, 5.0]]))
    brain.waited = brain.patience_ticks + 1
    decision = brain.decide(EventKind.WAKE, 0, float(x), float(y), 1)
    assert not len(decision.waypoints) and decision.wake_ticks > 0
    assert not brain.visits and brain.given_up[GiveUp.NO_ROUTE] == 2


def test_a_move_from_a_few_centimetres_off_the_anchor_by_a_wall_is_led_in(world):
    """A robot 3.8 cm off its cell's anchor towards a wall (where a completion route
    left it): the straight leg to its move's first point grazes the wall at the bare
    radius, so the move is led in on the lattice, every leg clear with the planning
    margin (unchecked, it touched the wall: turtlebot3_world, a robot lost at 10 s)."""
    _, world = world
    brain = AgentBrain(world, "robot_1", rank=0)
    here = (-0.7575, 0.9416)
    brain.state.cell = world.cell_of(-0.775, 0.975)
    move = np.array([[-0.875, 0.775], [-1.175, 0.775]])
    fl = world.floor
    to_px = lambda xy: np.array(fl.lattice.world_to_pixel(xy[:, 0], xy[:, 1])).T  # noqa: E731
    margin_px = fl.clear_radius_px
    a, b = to_px(np.array([here, move[0]]))
    assert not segment_is_clear(fl.blocked_padded, *a, *b, margin_px)  # the leg grazes
    led = brain._lead_in(*here, move)
    assert len(led) > len(move) and np.allclose(led[-2:], move)
    route = to_px(np.vstack([here, led]))
    lead = route[0] + (route[1] - route[0]) * min(0.25 / np.hypot(*(route[1] - route[0])), 1)
    assert segment_is_clear(fl.blocked_padded, *lead, *route[1], margin_px - 0.1)
    for p, q in itertools.pairwise(route[1:]):
        assert segment_is_clear(fl.blocked_padded, *p, *q, margin_px - 0.1)


def test_a_robot_beside_a_peer_is_led_out_away_from_it(world):
    """A robot a few millimetres east of a lattice pixel's centre with a peer 0.32 m to
    its west: the first point it is led out by does not bring it nearer the peer (led
    in towards each other, two robots held each other for good: freiburg079, 3 robots,
    stalled with 19 cells left)."""
    _, world = world
    fl = world.floor
    start = int(np.argmax((world.grid.neighbours[:, ::2] >= 0).all(axis=1)))
    here = world.grid.anchors[start] + 0.5 + np.array([0.1, 0.15])  # lattice (row, col)
    peer = here - [0.0, 0.32 / fl.lattice.resolution_m]
    peer_xy = [float(v) for v in fl.lattice.pixel_to_world(np.array(peer[0]), np.array(peer[1]))]
    brain = AgentBrain(world, "robot_1", rank=1)
    alone = np.array(brain._way_out(here, brain.lattice), dtype=float) + 0.5
    brain.peer("robot_2", world.cell_of(*peer_xy), -1, 0, *peer_xy)
    beside = np.array(brain._way_out(here, brain.lattice), dtype=float) + 0.5
    assert np.hypot(*(alone - peer)) < np.hypot(*(here - peer))  # the nearest: towards it
    assert np.hypot(*(beside - peer)) >= np.hypot(*(here - peer))
