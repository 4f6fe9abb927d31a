"""Coverage against the continuous truth (1 cm grid): exact geometry, shapely, records."""

from __future__ import annotations

import math

import numpy as np
import pytest
from checkers import continuous_coverage
from conftest import BUNDLED_MAP, SMALL_MAP

from fleet.core.fine_coverage import (
    fine_coverage,
    fine_floor,
    fine_scale,
    lower_bound_s,
    missed_pixels,
)
from fleet.core.fleet_world import build_world, spread_start_poses
from fleet.core.footprint import RobotSpec
from fleet.core.maps import load_map
from fleet.offline.plan_run import plan_map
from fleet.run.fleet_loop import run_fleet
from fleet.sim.simulator import SimConfig, SimRobot, Simulator


def room(tmp_map, rows: int, cols: int, resolution: float = 0.05):
    grey = np.zeros((rows + 4, cols + 4), dtype=np.uint8)
    grey[2:-2, 2:-2] = 254
    return load_map(tmp_map(grey, resolution=resolution))


@pytest.mark.parametrize("resolution", [0.05, 0.1])
def test_an_empty_room_has_the_floor_geometry_says(tmp_map, resolution):
    """A W x H room: the footprint reaches all of it but the four corners, each of which
    keeps r^2 - pi r^2 / 4; a lawnmower run along the middle sweeps a 2 r band."""
    occ = room(tmp_map, round(2.0 / resolution), round(1.2 / resolution), resolution)
    ox, oy = occ.pixel_to_world(np.array(2.0 + occ.shape[0] - 4), np.array(2.0))
    x0, y0 = float(ox), float(oy)  # the room's lower-left corner [m]
    r, w = 0.15, 0.3
    line = np.array([[0.0, x0 + 0.15, y0 + 1.0, 0.0], [10.0, x0 + 1.05, y0 + 1.0, 0.0]])
    fc = fine_coverage(occ, r, w, [line])
    assert fc.scale == fine_scale(resolution) == round(resolution / 0.01)
    assert fc.floor_m2 == pytest.approx(1.2 * 2.0 - (4 - math.pi) * r * r, rel=2e-3)
    band = 0.9 * w + math.pi * r * r  # a capsule of length 0.9 m
    assert fc.covered_m2 == pytest.approx(band, rel=1e-2)


def test_a_strip_along_a_wall_is_missed_where_pixel_centres_see_it_swept(tmp_map):
    """A lane 0.17 m from a room's bottom wall sweeps the centres of the pixels next to
    the wall (0.025 m from it), not the 2 cm strip below them: those pixels are
    missed; along the wall 4 mm beyond the radius, as the edge pass drives, nothing is."""
    occ = room(tmp_map, 40, 40)  # 2 m x 2 m
    ox, oy = occ.pixel_to_world(np.array(2.0 + occ.shape[0] - 4), np.array(2.0))
    x0, y0 = float(ox), float(oy)  # the room's lower-left corner [m]
    ff = fine_floor(occ, 0.15, np.array([[x0 + 1.0, y0 + 1.0]]))
    xs = np.linspace(x0 + 0.5, x0 + 1.5, 101)
    lane = np.column_stack([xs, np.full_like(xs, y0 + 0.175)])
    bottom = occ.shape[0] - 3  # the row of pixels next to the wall
    band = np.s_[bottom - 5:bottom + 1, 14:26]  # under the lane's middle 0.6 m
    missed = missed_pixels(ff, occ, [lane], 0.15)[band]
    assert missed[-1].all() and not missed[:-1].any()
    _, wall_row_y = occ.pixel_to_world(np.array(bottom + 0.5), np.array(20.5))
    assert float(wall_row_y) == pytest.approx(y0 + 0.025)  # swept by its centre: 0.145 m
    edge = np.column_stack([xs, np.full_like(xs, y0 + 0.154)])
    assert not missed_pixels(ff, occ, [edge], 0.15)[band].any()


def test_lower_bound_is_area_over_fleet_sweep_rate():
    assert lower_bound_s(90.0, 3, 0.3, 0.25) == pytest.approx(400.0)


def test_an_unreachable_room_is_no_floor(tmp_map):
    """Two rooms joined by a gap narrower than the robot: only the start's room counts."""
    grey = np.zeros((44, 84), dtype=np.uint8)
    grey[2:42, 2:40] = 254
    grey[2:42, 44:82] = 254
    grey[20:24, 40:44] = 254  # a 0.2 m gap, narrower than a 0.3 m robot
    occ = load_map(tmp_map(grey))
    x, y = occ.pixel_to_world(np.array(22.0), np.array(20.0))
    start = np.array([[0.0, float(x), float(y), 0.0]])
    one = fine_coverage(occ, 0.15, 0.3, [start])
    assert one.floor_m2 == pytest.approx(38 * 40 * 0.0025 - (4 - math.pi) * 0.0225, rel=1e-2)


def test_a_lost_body_takes_its_disk_and_what_it_walls_off(tmp_map):
    """A body in the open takes its footprint's disk from the floor; a body in the
    0.4 m door between two rooms takes the other room too (the floor others reach)."""
    occ = room(tmp_map, 40, 60)
    x0, y0 = (float(v) for v in occ.pixel_to_world(np.array(22.0), np.array(12.0)))
    start = np.array([[0.0, x0, y0, 0.0]])
    bx, by = (float(v) for v in occ.pixel_to_world(np.array(22.0), np.array(40.0)))
    free = fine_coverage(occ, 0.15, 0.3, [start])
    body = fine_coverage(occ, 0.15, 0.3, [start], np.array([[bx, by]]))
    assert free.floor_m2 - body.floor_m2 == pytest.approx(math.pi * 0.15 ** 2, rel=0.03)
    grey = np.zeros((44, 84), dtype=np.uint8)
    grey[2:42, 2:40] = 254
    grey[2:42, 44:82] = 254
    grey[18:26, 40:44] = 254  # a 0.4 m door
    occ = load_map(tmp_map(grey))
    x, y = (float(v) for v in occ.pixel_to_world(np.array(22.0), np.array(20.0)))
    dx, dy = (float(v) for v in occ.pixel_to_world(np.array(22.0), np.array(42.0)))
    start = np.array([[0.0, x, y, 0.0]])
    both = fine_coverage(occ, 0.15, 0.3, [start])
    blocked = fine_coverage(occ, 0.15, 0.3, [start], np.array([[dx, dy]]))
    one_room = 38 * 40 * 0.0025 - (4 - math.pi) * 0.0225
    assert both.floor_m2 > 1.9 * one_room
    assert blocked.floor_m2 == pytest.approx(one_room, rel=0.03)


@pytest.fixture(scope="module")
def fleet_run():
    occ = load_map(SMALL_MAP)
    world = build_world(occ, RobotSpec(0.15), "center")
    starts = {f"robot_{i + 1}": p for i, p in enumerate(spread_start_poses(world, 3))}
    sim = Simulator(occ, {r: SimRobot() for r in starts}, SimConfig())
    return occ, run_fleet(world, sim, starts, max_sim_s=5000)


def test_the_fine_grid_agrees_with_exact_geometry_on_a_fleet_run(fleet_run):
    occ, result = fleet_run
    trajectories = list(result.trajectories.values())
    fc = fine_coverage(occ, 0.15, 0.3, trajectories)
    area, pct = continuous_coverage(occ, trajectories, 0.15, 0.3)
    assert fc.floor_m2 == pytest.approx(area, rel=3e-3)
    assert abs(fc.coverage_pct - pct) <= 0.3, (fc.coverage_pct, pct)


def test_the_fine_grid_agrees_with_exact_geometry_on_a_plan():
    result = plan_map(BUNDLED_MAP, RobotSpec(0.15), "center")
    occ = result.floor.occ
    fc = fine_coverage(occ, 0.15, 0.3, [result.trajectory])
    area, pct = continuous_coverage(occ, [result.trajectory], 0.15, 0.3)
    assert fc.floor_m2 == pytest.approx(area, rel=3e-3)
    assert abs(fc.coverage_pct - pct) <= 0.3, (fc.coverage_pct, pct)
    # Map pixel centres flatter the figure; the fine grid does not.
    assert fc.coverage_pct < result.metrics["coverage_pct"]
