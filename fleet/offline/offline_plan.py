"""Offline single-robot coverage planning, as one recipe:

(1) lay the coverage grid, the cells the edge pass sweeps marked done  (2) plan the cell
sequence with the BINN planner  (3) turn it into a collision-free path (string-pulled
escapes, a start leg, U-turns pushed out to the free space's boundary)  (4) the edge
pass: the boundary rings the lanes left floor beside (``fleet.core.edge_pass``)
(5) complete the floor still missed with detours  (6) time the trajectory with the
drive limits, as the robot base drives it (``fleet.core.trajectory``)  (7) measure.

For the default ``zigzag`` rule, steps (1)-(3) are tried for both sweep axes and two
lattice offsets, and the path that needs the least repeated plus missed floor is kept;
steps (4)-(5) are the same work for each and are done once, for that path.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from fleet.core.choices import Rule
from fleet.core.completion import complete_floor, completion_candidates
from fleet.core.cornering import flow_vertices
from fleet.core.coverage_grid import CoverageGrid, Direction
from fleet.core.edge_pass import (
    boundary_rings,
    cells_swept,
    clear_runs,
    edge_swept,
    edge_tour,
    extend_lane_ends,
    needed_runs,
)
from fleet.core.floor import Floor, coverage_grid
from fleet.core.geometry import pixel_path, segment_is_clear, shortcut_polyline
from fleet.core.kinematics import DriveLimits
from fleet.core.metrics import coverage_metrics, overlap_pct, swept_mask
from fleet.core.trajectory import STRAIGHT_RAD, timed_trajectory
from robot_agent.binn import BinnParams
from robot_agent.planner import CoveragePlan, plan_coverage, plan_polyline

# Completion adds a visit point only where it sweeps at least this share of a cell, and
# only when the new floor is at least MIN_YIELD x the band its detour adds.
MIN_GAIN_CELLS = 0.05
MIN_YIELD = 0.3
EAST, SOUTH = Direction.EAST, Direction.SOUTH
ZIGZAG_TRIES = (((0.0, 0.0), EAST), ((0.0, 0.0), SOUTH), ((0.5, 0.5), EAST), ((0.5, 0.5), SOUTH))


@dataclass
class OfflinePlan:
    """The result of ``plan_offline`` (lattice pixel units unless a name says otherwise)."""

    rule: Rule
    grid: CoverageGrid
    cell_plan: CoveragePlan
    path_px: np.ndarray
    visits_added: int
    lane_axis: str
    shift: tuple[float, float]
    planning_s: float
    tries: int
    edge_m: float = 0.0  # length of the edge pass, transits included [m]


def start_leg(fl: Floor, anchor: np.ndarray) -> np.ndarray:
    """Collision-free polyline from the start pixel centre to the start cell's anchor."""
    start = np.array(fl.start_px, dtype=np.float64) + 0.5
    if segment_is_clear(fl.blocked_padded, start[0], start[1], anchor[0], anchor[1],
                        fl.clear_radius_px):
        return np.stack([start, anchor])
    goal = np.zeros_like(fl.reachable)
    goal[int(anchor[0]), int(anchor[1])] = True
    pixels = pixel_path(fl.reachable, fl.start_px, goal)
    points = np.concatenate([np.array(pixels, dtype=np.float64) + 0.5, anchor[None]])
    return shortcut_polyline(fl.blocked_padded, points, fl.clear_radius_px)


def _path_cost(fl: Floor, path_px: np.ndarray) -> float:
    """Repeated floor plus missed floor share of a lattice-px path: lower is better."""
    m = coverage_metrics(fl.floor, path_px / fl.scale, fl.occ.resolution_m, fl.robot.width_m,
                         path_px)
    return m["redundancy"] + (100.0 - m["coverage_pct"]) / 100.0


def plan_offline(fl: Floor, rule: Rule = Rule.ZIGZAG, params: BinnParams | None = None,
                 completion: bool = True, tries: int | None = None,
                 edge: bool = True) -> OfflinePlan:
    """Plan a complete-coverage path for one robot over ``fl`` (steps 1-5 of the recipe)."""
    t0 = time.perf_counter()
    options = ZIGZAG_TRIES if rule == Rule.ZIGZAG else (((0.0, 0.0), None),)
    options = options[: tries if tries is not None else len(options)]
    best: OfflinePlan | None = None
    best_cost = np.inf
    grids: dict[tuple[float, float], tuple[CoverageGrid, int]] = {}
    min_gain_px = MIN_GAIN_CELLS * (fl.cell_px / fl.scale) ** 2
    runs: list[np.ndarray] = []
    if edge:
        for ring in boundary_rings(fl.occ, fl.reachable, fl.scale, fl.robot.radius_m):
            runs += clear_runs(ring, fl.blocked_padded, fl.clear_radius_px)
        swept = edge_swept(fl.floor, runs, fl.scale, fl.cover_radius_map_px)
    for shift, axis in options:
        if shift not in grids:
            grids[shift] = coverage_grid(fl, shift)
        grid, start_cell = grids[shift]
        covered = cells_swept(grid, fl.floor, swept, fl.scale) if edge else None
        cell_plan = plan_coverage(grid, start_cell, rule, params, lane_axis=axis,
                                  covered=covered)
        path = plan_polyline(grid, cell_plan, fl.blocked_padded, fl.clear_radius_px)
        path = np.concatenate([start_leg(fl, grid.anchors[start_cell])[:-1], path])
        if edge:
            path = extend_lane_ends(path, fl.blocked_padded, fl.clear_radius_px, fl.cell_px)
        cost = _path_cost(fl, path) if len(options) > 1 else 0.0
        if cost < best_cost:
            best_cost = cost
            axis_name = {EAST: "rows", SOUTH: "columns", None: "none"}[axis]
            best = OfflinePlan(rule, grid, cell_plan, path, 0, axis_name, shift, 0.0,
                               len(options))
    assert best is not None
    # The edge pass and the completion are the same work whichever lanes won: added once.
    path = best.path_px
    if edge:
        missed = fl.floor & ~swept_mask(fl.floor.shape, path / fl.scale, fl.cover_radius_map_px)
        todo = needed_runs(runs, missed, fl.scale, fl.cover_radius_map_px)
        tour = edge_tour(path[-1], todo, fl.reachable, fl.blocked_padded, fl.clear_radius_px)
        path = np.concatenate([path, tour[1:]])
        best.edge_m = float(np.hypot(*np.diff(tour, axis=0).T).sum()) * fl.lattice.resolution_m
    if completion:
        candidates, _ = completion_candidates(fl.reachable, fl.blocked_padded,
                                              fl.clear_radius_px)
        path, best.visits_added = complete_floor(path, fl.floor, candidates, fl.blocked_padded,
                                                 fl.clear_radius_px, fl.cover_radius_map_px,
                                                 min_gain_px, MIN_YIELD, fl.scale)
    best.path_px = path
    best.planning_s = time.perf_counter() - t0
    return best


def warm_up() -> None:
    """Compile the planner's numba kernels on a tiny room, so that timings measure planning.

    Compiled code is cached on disk (numba ``cache=True``); later calls cost milliseconds.
    """
    from fleet.core.floor import prepare_floor
    from fleet.core.footprint import RobotSpec
    from fleet.core.maps import FREE, OCCUPIED, OccupancyMap

    classes = np.full((24, 30), FREE, dtype=np.int8)
    classes[[0, -1], :] = OCCUPIED
    classes[:, [0, -1]] = OCCUPIED
    classes[8:16, 14] = OCCUPIED
    fl = prepare_floor(OccupancyMap(classes, 0.05, (0.0, 0.0, 0.0)), RobotSpec(0.1), "corner")
    for rule in Rule:
        plan = plan_offline(fl, rule, tries=1)
        plan_metrics(fl, plan, trajectory_of(fl, plan))


def plan_metrics(fl: Floor, plan: OfflinePlan, trajectory: np.ndarray) -> dict:
    """The run-record metrics of one robot, computed from its timed trajectory [m, s]."""
    xy = trajectory[:, 1:3]
    rows, cols = fl.occ.world_to_pixel(xy[:, 0], xy[:, 1])
    path_px = np.column_stack([rows, cols])
    m = coverage_metrics(fl.floor, path_px, fl.occ.resolution_m, fl.robot.width_m, xy)
    return {
        "coverage_pct": m["coverage_pct"],
        "cell_coverage_pct": 100.0 * float(plan.cell_plan.covered.mean()),
        "path_length_m": m["path_length_m"],
        "turns": m["turns"],
        "rotation_rad": m["rotation_rad"],
        "overlap_pct": overlap_pct(plan.cell_plan.cells),
        "redundancy": m["redundancy"],
        "makespan_s": float(trajectory[-1, 0]),
        "planning_s": plan.planning_s,
        "cells": plan.grid.n_cells,
        "escapes": plan.cell_plan.escapes,
        "visits_added": plan.visits_added,
        "edge_pass_m": plan.edge_m,
        "floor_area_m2": m["floor_area_m2"],
        "covered_area_m2": m["covered_area_m2"],
    }


def trajectory_of(fl: Floor, plan: OfflinePlan) -> np.ndarray:
    """Timed (t, x, y, theta) trajectory of the plan in the map frame, the small turns
    whose curves stay clear driven through (``fleet.core.cornering``)."""
    x, y = fl.lattice.pixel_to_world(plan.path_px[:, 0], plan.path_px[:, 1])
    xy = np.column_stack([x, y])
    limits = plan_limits(fl)
    flow = flow_vertices(xy, lambda p: np.column_stack(fl.lattice.world_to_pixel(p[:, 0], p[:, 1])),
                         fl.blocked_padded, fl.clear_radius_px, limits, STRAIGHT_RAD)
    return timed_trajectory(xy, limits, flow=flow)


def plan_limits(fl: Floor) -> DriveLimits:
    """The drive limits a plan is timed with: the robot's speed and turn rate."""
    return replace(DriveLimits(), max_speed_mps=fl.robot.max_speed_mps,
                   max_turn_rate_rps=fl.robot.max_turn_rate_rps)
