"""The coordinator's floor-completion points: reached points are done, idle robots get
a share of what others still hold."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SMALL_MAP, shared_map

from fleet.coordinator.completion_book import (
    REACH_M,
    CompletionBook,
    completion_book,
    edge_points,
)
from fleet.core.completion import NO_WAY_IN
from fleet.core.fleet_world import (
    BODY_GUARD_M,
    EDGE_CLEARANCE_M,
    FLEET_EDGE_MARGIN_M,
    build_world,
)
from fleet.core.footprint import RobotSpec
from fleet.core.geometry import segment_is_clear
from fleet.core.maps import load_map


@pytest.fixture(scope="module")
def world():
    return build_world(load_map(SMALL_MAP), RobotSpec(0.15), "center")


def anchor_points(world, n: int) -> np.ndarray:
    xy = world.to_xy(world.grid.anchors)[:n]
    return np.column_stack([xy, np.zeros((len(xy), 2))])


def test_a_point_is_done_once_a_robot_centre_passes_within_reach(world):
    points = anchor_points(world, 3)
    book = CompletionBook(["robot_1", "robot_2"], points, [0, 0, 1])
    near, far = points[0, :2] + [REACH_M * 0.9, 0.0], points[1, :2] + [REACH_M * 1.5, 0.0]
    book.passed(np.array([near, far]))
    assert book.done.tolist() == [True, False, False]
    assert book.pending("robot_1") == 1 and book.pending("robot_2") == 1
    np.testing.assert_allclose(book.points_of("robot_1")[:, :4], points[1:2])


def test_an_idle_robot_gets_a_share_and_the_busy_one_keeps_its_next_point(world):
    points = anchor_points(world, 40)
    book = CompletionBook(["robot_1", "robot_2"], points, np.zeros(40))
    here = {"robot_1": points[5, :2] + [0.01, 0.0], "robot_2": points[-1, :2]}
    assert book.reshare_if_idle(world, here, ["robot_2"])
    assert book.revision == 1
    assert 10 <= book.pending("robot_2") <= 30, book.pending("robot_2")
    assert book.pending("robot_1") + book.pending("robot_2") == 40
    assert book.owner[5] == 0  # the point robot_1 stands by stays with it


def test_no_reshare_for_the_last_few_points(world):
    points = anchor_points(world, 2)
    book = CompletionBook(["robot_1", "robot_2"], points, [0, 0])
    here = {"robot_1": points[0, :2], "robot_2": points[1, :2] + [1.0, 0.0]}
    assert not book.reshare_if_idle(world, here, ["robot_2"])
    assert book.revision == 0


def test_points_an_idle_robot_gave_up_go_to_the_nearest_robot_that_did_not(world):
    points = anchor_points(world, 10)
    robots = ["robot_1", "robot_2", "robot_3"]
    book = CompletionBook(robots, points, [0] * 4 + [1] * 6)
    here = {"robot_1": points[0, :2], "robot_2": points[6, :2],
            "robot_3": points[1, :2] + [0.05, 0.0]}  # idle, by robot_1's points
    assert book.reshare_if_idle(world, here, ["robot_1", "robot_3"])
    assert not book.done.any()
    assert (book.owner[:4] == 2).all()  # handed on to robot_3, not back to robot_1
    assert book.given_up[:4, 0].all() and not book.given_up[4:].any()
    assert book.pending("robot_1") + book.pending("robot_2") + book.pending("robot_3") == 10
    # robot_3 gives them up too: the second give-up ends them; robot_2's six are split.
    book.owner[4:] = 1
    here = {r: here[r] for r in ("robot_2", "robot_3")}
    assert book.reshare_if_idle(world, here, ["robot_3"])
    assert book.done[:4].all() and not book.done[4:].any()
    assert book.given_up[:4, 2].all() and not book.given_up[4:].any()
    assert book.pending("robot_3") >= 1 and book.owner[6] == 1  # robot_2 keeps its next


def test_a_point_is_handed_on_until_every_robot_there_gave_it_up(world):
    points = anchor_points(world, 4)
    book = CompletionBook(["robot_1", "robot_2"], points, [0, 0, 1, 1])
    here = {"robot_1": points[0, :2], "robot_2": points[3, :2]}
    assert book.reshare_if_idle(world, here, ["robot_1"])  # robot_1's two go to robot_2
    assert book.pending("robot_2") == 4 and not book.done.any()
    assert book.revision == 1
    assert book.reshare_if_idle(world, here, ["robot_2"])  # its own two go to robot_1
    assert book.done.tolist() == [True, True, False, False]
    assert book.pending("robot_1") == 2
    assert not book.reshare_if_idle(world, here, ["robot_1"])
    assert book.done.all() and book.revision == 2


def test_a_long_leg_counts_driven_only_when_it_is_driven(world):
    """Places 0-1-2 of a run along a wall, 1 m and 0.1 m apart: robots crossing the
    ends of the 1 m leg on other ways leave it (and both its ends) to be driven; a
    robot driving along it makes them done.  A leg from a point given up waits for
    nothing."""
    book = CompletionBook(["robot_1"], run_points(np.array([0.0, 1.0, 1.1]), 2.0), [0, 0, 0])
    assert len(book.checks) == 4 and (book.check_leg == 1).all()  # 0.2 m apart
    book.passed(np.array([[0.0, 2.01], [1.0, 1.99], [1.1, 2.0], [0.5, 2.2]]))
    assert book.done.tolist() == [False, False, True] and book.reached.all()  # 2: a short leg
    book.passed(np.array([[x, 2.005] for x in np.linspace(0.0, 0.7, 8)]))
    assert book.done.tolist() == [False, False, True]  # the last 0.3 m not yet
    book.passed(np.array([[0.81, 2.0]]))
    assert book.done.all()
    # The leg's far end given up (under a body): its near end is done once reached.
    book = CompletionBook(["robot_1"], run_points(np.array([0.0, 1.0]), 2.0), [0, 0])
    book.done[1] = True
    book.passed(np.array([[0.0, 2.0]]))
    assert book.done.all()


def test_a_copy_dropped_as_a_duplicate_waives_no_leg(world):
    """A place held twice (its original and a lead-in copy) whose copy is dropped: the
    long leg from it still waits to be driven."""
    book = CompletionBook(["robot_1"], run_points(np.array([0.0, 1.0]), 2.0), [0, 0])
    book.points = np.concatenate([book.points, book.points[:1]])
    book.owner = np.concatenate([book.owner, [0]])
    book.done = np.concatenate([book.done, [True]])  # the copy, dropped
    book.reached = np.concatenate([book.reached, [False]])
    book.passed(np.array([[0.0, 2.0], [0.0, 2.1]]))
    book.passed(np.array([[1.0, 2.0], [1.0, 2.1]]))
    assert book.done.tolist() == [False, False, True]
    book.passed(np.array([[x, 2.0] for x in np.linspace(0.0, 1.0, 11)]))
    assert book.done.all()


def test_a_long_leg_under_a_body_lost_later_waits_for_nothing_there(world):
    """A body lost in the middle of a 1.2 m leg whose ends robots reached: the checks
    under it count as passed (no robot can drive there), the rest must still be driven."""
    xs = world.to_xy(world.grid.anchors)
    y = float(xs[0, 1])
    book = CompletionBook(["robot_1", "robot_2"], run_points(np.array([-0.6, 0.6]), y), [0, 0])
    book.passed(np.array([[-0.6, y], [0.6, y]]))
    assert not book.done.any()
    here = {"robot_1": np.array([-0.6, y])}
    book.robot_lost("robot_2", world, here, (0.0, y + 0.05))
    assert not book.done.any()  # the checks 0.4-0.6 m from the body still open
    book.passed(np.array([[x, y] for x in (-0.4, 0.4)]))
    assert book.done.all()


def test_a_lost_robots_points_go_to_the_others(world):
    points = anchor_points(world, 12)
    book = CompletionBook(["robot_1", "robot_2", "robot_3"], points, [0] * 4 + [1] * 8)
    book.done[4] = True  # one of robot_2's points was reached before it was lost
    here = {"robot_1": points[0, :2], "robot_3": points[11, :2]}
    assert book.robot_lost("robot_2", world, here)
    assert book.pending("robot_2") == 0
    assert book.pending("robot_1") + book.pending("robot_3") == 11
    assert not book.robot_lost("robot_2", world, here)  # nothing left to hand over


@pytest.mark.parametrize("body", [(0.87, -2.06), (0.6, -1.2), (-1.2, 0.9)])
def test_the_floor_round_a_lost_body_goes_to_points_clear_of_it(world, body):
    """No point lies under a lost body (closer than two radii and a guard), and the
    floor 0.40-0.50 m from its centre, which robots clear of it reach, is handed out:
    points were once chosen there and dropped afterwards, with the floor they were to
    sweep (turtlebot3_world, a robot lost at 10 s beside a wall: 0.37 m^2 missed; this
    ring was 72-88 % within a point's reach then)."""
    far = world.anchors_xy[np.argmax(np.hypot(*(world.anchors_xy - body).T))]
    rows = {"robot_1": [(0.0, *far, 0.0), (0.05, *far, 0.0)]}  # the floor is missed
    book = completion_book(world, rows, ["robot_1"], (body,))
    points = book.points[:, :2]
    assert not world.under_body(points, body).any()
    r, c = np.nonzero(world.fine_floor)
    floor = np.column_stack(world.floor.occ.pixel_to_world(r, c))
    gap = np.hypot(*(floor - body).T)
    ring = floor[(gap > 0.40) & (gap < 0.50)]
    reach = np.hypot(*(ring[:, None, :] - points[None, :, :]).transpose(2, 0, 1)).min(axis=1)
    assert (reach <= 0.15).mean() >= 0.9


def test_an_edge_pass_leg_under_a_lost_body_is_cut_where_it_enters_and_leaves(world):
    """turtlebot3_world's bottom wall is one 1.9 m leg of the edge pass; a body standing
    by it, clear of both its ends, splits it: no leg of any piece comes within two
    radii and a guard of the body, and the wall on either side is still handed out
    (the whole leg was, under the body, never driven, and the floor it was to sweep
    given to nobody)."""
    body = (0.604, -2.299)
    points, pieces = edge_points(world, world.fine_floor, (body,))
    reach = 2 * world.floor.robot.radius_m + BODY_GUARD_M
    steps = np.linspace(0, 1, 200)[:, None, None]
    for piece in pieces:
        xy = world.to_xy(piece)
        along = xy[:-1][None] + steps * np.diff(xy, axis=0)[None]
        assert np.hypot(*(along - body).reshape(-1, 2).T).min() >= reach
    wall = points[np.abs(points[:, 1] + 2.35) < 0.01, 0]  # vertices on the bottom wall
    assert wall.min() < -0.9 and np.isclose(wall[wall < 0.6].max(), 0.227, atol=0.01)
    assert wall.max() > 0.95  # and beyond the body


def test_the_walls_missed_come_first_as_edge_pass_runs(world):
    """With only the cells' anchors driven, the floor along the walls is missed: it is
    handed out as runs of points on the edge pass (consecutive places, a few millimetres
    beyond the true radius from the walls), lone points after them; without the edge
    pass only lone points."""
    anchors = world.to_xy(world.grid.anchors)
    rows = {"robot_1": [(float(k), x, y, 0.0) for k, (x, y) in enumerate(anchors)]}
    book = completion_book(world, rows, ["robot_1"])
    edge = book.points[book.points[:, 4] >= 0]
    assert len(edge) > 50 and (book.points[:len(edge), 4] >= 0).all()  # runs first
    for run in np.unique(edge[:, 4]):
        places = edge[edge[:, 4] == run, 5]
        assert np.array_equal(places, np.arange(len(places)))
    fl = world.floor
    r, c = fl.lattice.world_to_pixel(edge[:, 0], edge[:, 1])
    true_px = (0.15 + EDGE_CLEARANCE_M) / fl.lattice.resolution_m
    near_px = (0.15 + FLEET_EDGE_MARGIN_M * 1.5 + 0.002) / fl.lattice.resolution_m
    centres = list(zip(r, c, strict=True))
    clear = [segment_is_clear(fl.blocked_padded, a, b, a, b, true_px) for a, b in centres]
    touching = [not segment_is_clear(fl.blocked_padded, a, b, a, b, near_px)
                for a, b in centres]
    assert all(clear) and np.mean(touching) > 0.9
    lone = completion_book(world, rows, ["robot_1"], edge_pass=False)
    assert (lone.points[:, 4] < 0).all()
    # The runs sweep the band the lone points would leave in scallops.
    assert len(book.points[book.points[:, 4] < 0]) < len(lone.points)


def run_points(xs: np.ndarray, y: float, run: int = 0) -> np.ndarray:
    """Visit rows of one edge-pass run along y = ``y`` [m], places in order."""
    return np.array([[x, y, 0.0, 0.0, float(run), float(k)] for k, x in enumerate(xs)])


def test_a_run_split_between_two_robots_is_led_in_across_the_split(world):
    """A robot drives the legs between its own points: where a split gives places 0-2
    to robot_1 and 3-5 to robot_2, robot_2 starts from place 2, so the leg 2-3 is
    driven.  A place reached already leads nothing in."""
    points = anchor_points(world, 30)[::5]  # on the floor, apart
    points = np.column_stack([points[:, :4], np.zeros(6), np.arange(6.0)])
    book = CompletionBook(["robot_1", "robot_2"], points, [0, 0, 0, 1, 1, 1])
    places = book.points_of("robot_2")[:, 5]
    assert sorted(places.tolist()) == [2, 3, 4, 5]
    assert sorted(book.points_of("robot_1")[:, 5].tolist()) == [0, 1, 2]
    # Places 0-2 reached (and the copy of 2): a re-share leads nothing in from them.
    book.done[book.points[:, 5] <= 2] = True
    here = {"robot_1": points[0, :2], "robot_2": points[5, :2]}
    assert book.reshare_if_idle(world, here, ["robot_1"])
    assert set(book.points[~book.done, 5].tolist()) == {3, 4, 5}

    # A copy and its original that end up with one robot go out once.
    book = CompletionBook(["robot_1", "robot_2"], points, [0, 0, 0, 1, 1, 1])
    assert book.robot_lost("robot_2", world, {"robot_1": points[0, :2]})
    places = book.points_of("robot_1")[:, 5]
    assert sorted(places.tolist()) == [0, 1, 2, 3, 4, 5]


@pytest.fixture(scope="module")
def recess_world():
    return build_world(load_map(shared_map("hbrs_c069_lab")), RobotSpec(0.15), "center")


def test_a_recess_the_lattice_misses_is_handed_out_along_its_ring(recess_world):
    """hbrs_c069_lab has a recess at (5.5, 4.4) m that the true radius enters through a
    gap a few centimetres wider than the robot: on map pixels no centre reaches it, on
    the fine grid its floor is there.  Its ring is handed out: the vertices no straight
    move reaches are driven through from their run's neighbours (origin NO_WAY_IN),
    never at a piece's ends."""
    world = recess_world
    r, c = (int(v) for v in world.floor.occ.world_to_pixel(np.array(5.51), np.array(4.41)))
    assert world.fine_floor[r, c] and not world.measured_floor[r, c]
    points, _ = edge_points(world, world.fine_floor)
    near = np.hypot(points[:, 0] - 5.5, points[:, 1] - 4.4) < 0.2
    assert near.sum() >= 5 and (points[near, 2] == NO_WAY_IN).any()
    for run in np.unique(points[:, 4]):
        ours = points[points[:, 4] == run]
        assert ours[0, 2] != NO_WAY_IN and ours[-1, 2] != NO_WAY_IN
