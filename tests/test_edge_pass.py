"""The edge pass: rings along the free space's boundary, lanes pushed out to it, plans
that sweep the wall band (measured on the 1 cm grid)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import BUNDLED_MAP, SMALL_MAP, shared_map

from fleet.core.edge_pass import (
    EDGE_MARGIN_M,
    boundary_rings,
    cells_swept,
    clear_runs,
    edge_swept,
    edge_tour,
    extend_lane_ends,
)
from fleet.core.fine_coverage import fine_coverage
from fleet.core.floor import coverage_grid, prepare_floor
from fleet.core.footprint import RobotSpec
from fleet.core.geometry import polyline_is_clear, segment_is_clear
from fleet.core.maps import load_map
from fleet.offline.offline_plan import plan_offline, trajectory_of


def pillar_room(tmp_map):
    """A 3 m x 2 m room (0.05 m pixels) with a 0.3 m pillar off its middle."""
    grey = np.zeros((44, 64), dtype=np.uint8)
    grey[2:-2, 2:-2] = 254
    grey[18:24, 30:36] = 0
    return load_map(tmp_map(grey))


def test_a_room_with_a_pillar_has_two_rings_just_clear_of_everything(tmp_map):
    occ = pillar_room(tmp_map)
    fl = prepare_floor(occ, RobotSpec(0.15), "corner")
    rings = boundary_rings(occ, fl.reachable, fl.scale, 0.15)
    assert len(rings) == 2  # the walls, and round the pillar
    res = fl.lattice.resolution_m
    for ring in rings:
        assert np.allclose(ring[0], ring[-1])
        # Clear by r + margin / 2 (the offset less the simplification) ...
        keep = (0.15 + 0.5 * EDGE_MARGIN_M - 1e-4) / res
        assert polyline_is_clear(fl.blocked_padded, ring, keep)
        # ... and by no more than the margin: the ring hugs the boundary.
        snug = (0.15 + EDGE_MARGIN_M + 0.002) / res
        near = [not segment_is_clear(fl.blocked_padded, p[0], p[1], p[0], p[1], snug)
                for p in ring]
        assert np.mean(near) > 0.95
    lengths = sorted(float(np.hypot(*np.diff(r, axis=0).T).sum()) * res for r in rings)
    # The pillar ring: a 0.3 m square grown by r, round corners: 4 x 0.3 + 2 pi r.
    assert lengths[0] == pytest.approx(4 * 0.3 + 2 * np.pi * (0.15 + EDGE_MARGIN_M), rel=0.02)
    # The walls: a 3 x 2 m rectangle shrunk by r.
    assert lengths[1] == pytest.approx(2 * (3.0 + 2.0 - 4 * (0.15 + EDGE_MARGIN_M)), rel=0.01)


def test_the_rings_alone_sweep_the_wall_band(tmp_map):
    """Every floor point within 2 r of a wall or the pillar is swept by the rings (all
    but the strip the margin leaves), and nothing farther in."""
    occ = pillar_room(tmp_map)
    fl = prepare_floor(occ, RobotSpec(0.15), "corner")
    rings = boundary_rings(occ, fl.reachable, fl.scale, 0.15)
    trajectories = []
    for ring in rings:
        x, y = fl.lattice.pixel_to_world(ring[:, 0], ring[:, 1])
        trajectories.append(np.column_stack([np.zeros(len(x)), x, y]))
    fc = fine_coverage(occ, 0.15, 0.3, trajectories)
    # The band: the room less the corners the footprint cannot reach, less its inner
    # rectangle (2 r in from the walls) outside the pillar's 2 r-neighbourhood.
    room, pillar = 3.0 * 2.0, 0.3 * 0.3
    inner = (3.0 - 0.6) * (2.0 - 0.6) - (0.3 * 0.3 + 4 * 0.3 * 0.3 + np.pi * 0.3 ** 2)
    band = room - pillar - (4 - np.pi) * 0.15 ** 2 - inner
    strip = EDGE_MARGIN_M * (2 * (3.0 + 2.0) + 4 * 0.3 + 2 * np.pi * 0.15)
    assert fc.covered_m2 == pytest.approx(band, abs=strip + 0.02)


def test_u_turns_are_pushed_out_to_the_boundary(tmp_map):
    """A zig-zag through anchors half a metre from the walls turns there; pushed out,
    both lanes run on to where the footprint touches the wall, and the path stays clear."""
    occ = pillar_room(tmp_map)
    fl = prepare_floor(occ, RobotSpec(0.15), "corner")
    cell = fl.cell_px
    top, bottom = 10.0, 30.0  # lane ends [px], 0.4 m and 1.4 m down the 2 m room
    cols = [6.0 + k * cell for k in range(4)]  # clear of the pillar
    path = []
    for k, c in enumerate(cols):
        ends = [[bottom, c], [top, c]] if k % 2 == 0 else [[top, c], [bottom, c]]
        path += ends
    path = np.array(path)
    out = extend_lane_ends(path, fl.blocked_padded, fl.clear_radius_px, cell)
    assert polyline_is_clear(fl.blocked_padded, out, fl.clear_radius_px)
    # Three U-turns (top, bottom, top), each with two new vertices.
    assert len(out) == len(path) + 6
    pushed = np.array([p for p in out if not (path == p).all(axis=1).any()])
    # At the top: row 2 (the wall) + r + margin; at the bottom up to a cell farther down.
    r_px = 0.15 / fl.lattice.resolution_m
    assert np.isclose(pushed[pushed[:, 0] < 20][:, 0], 2 + r_px, atol=0.1).all()
    assert (pushed[pushed[:, 0] > 20][:, 0] == pytest.approx(bottom + cell, abs=0.01))


def test_cells_in_the_band_are_left_to_the_edge_pass(tmp_map):
    occ = pillar_room(tmp_map)
    fl = prepare_floor(occ, RobotSpec(0.15), "corner")
    grid, _ = coverage_grid(fl)
    runs = [run for ring in boundary_rings(occ, fl.reachable, fl.scale, 0.15)
            for run in clear_runs(ring, fl.blocked_padded, fl.clear_radius_px)]
    swept = edge_swept(fl.floor, runs, fl.scale, fl.cover_radius_map_px)
    done = cells_swept(grid, fl.floor, swept, fl.scale)
    res = fl.lattice.resolution_m
    centres = (np.asarray(grid.origin_px) + (grid.blocks + 0.5) * grid.cell_px) * res
    row, col = centres[:, 0], centres[:, 1]  # [m] from the image's top-left corner
    wall = np.minimum.reduce([row - 0.1, 2.1 - row, col - 0.1, 3.1 - col])
    pillar = np.hypot(np.clip(np.abs(row - 1.05) - 0.15, 0, None),
                      np.clip(np.abs(col - 1.65) - 0.15, 0, None))
    # Cells wholly within 2 r of a wall (centre within r - half a cell) are done, cells
    # in the open are not.
    assert done[wall < 0.15].all()
    assert not done[(wall > 0.45) & (pillar > 0.45)].any()
    tour = edge_tour(grid.anchors[0], runs, fl.reachable, fl.blocked_padded,
                     fl.clear_radius_px)
    assert polyline_is_clear(fl.blocked_padded, tour, fl.clear_radius_px)


@pytest.mark.parametrize("path", [SMALL_MAP, BUNDLED_MAP, shared_map("hbrs_c069_lab")],
                         ids=["turtlebot3_world", "aws_small_house", "hbrs_c069_lab"])
def test_a_plan_with_the_edge_pass_sweeps_99_percent_of_the_floor(path):
    """On the 1 cm grid, against the footprint-reachable floor; without the edge pass the
    same plans sweep 93-97 %."""
    occ = load_map(path)
    fl = prepare_floor(occ, RobotSpec(0.15), "center")
    with_edge = plan_offline(fl)
    without = plan_offline(fl, edge=False)
    fine = {}
    for name, plan in (("with", with_edge), ("without", without)):
        traj = trajectory_of(fl, plan)
        assert polyline_is_clear(fl.blocked_padded, plan.path_px, fl.radius_px)
        fine[name] = fine_coverage(occ, 0.15, 0.3, [traj]).coverage_pct
    assert fine["with"] >= 99.0, fine
    assert fine["without"] < 98.0, fine
