"""The floor one robot has to cover: reachable centres, reachable floor and coverage grid."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fleet.coverage_grid import CoverageGrid, build_coverage_grid
from fleet.footprint import (
    RobotSpec,
    blocked_with_border,
    component_of,
    feasible_centres,
    reachable_floor,
    resolve_start,
)
from fleet.maps import OccupancyMap


@dataclass
class Floor:
    """Everything derived from a map, a robot and a start before planning.

    Attributes:
        occ: the map.
        robot: the robot.
        blocked_padded: non-free mask padded by one blocked pixel (outside the image).
        feasible: bool (H, W) collision-free robot centres (pixel centres).
        reachable: bool (H, W) feasible centres connected to the start.
        floor: bool (H, W) reachable floor (free pixels within w/2 of a reachable centre).
        start_px: (row, col) start pixel.
        grid: the coverage grid over ``reachable``.
        start_cell: the cell whose block holds the start pixel.
    """

    occ: OccupancyMap
    robot: RobotSpec
    blocked_padded: np.ndarray
    feasible: np.ndarray
    reachable: np.ndarray
    floor: np.ndarray
    start_px: tuple[int, int]
    grid: CoverageGrid
    start_cell: int

    @property
    def radius_px(self) -> float:
        return self.robot.radius_m / self.occ.resolution_m


def prepare_floor(occ: OccupancyMap, robot: RobotSpec, start: str | tuple[float, float],
                  cell_size_m: float | None = None) -> Floor:
    """Feasible and reachable centres, reachable floor and coverage grid for one start.

    ``cell_size_m`` defaults to the coverage width.
    """
    feasible = feasible_centres(occ, robot.radius_m)
    start_px = resolve_start(occ, feasible, start, robot.radius_m)
    reachable = component_of(feasible, start_px)
    floor = reachable_floor(occ, reachable, robot.width_m)
    blocked_padded = blocked_with_border(occ.free)
    radius_px = robot.radius_m / occ.resolution_m
    cell_px = (cell_size_m if cell_size_m is not None else robot.width_m) / occ.resolution_m
    grid = build_coverage_grid(reachable, floor, blocked_padded, cell_px, radius_px)
    # Start from the cell that holds the start pixel; its anchor is where the plan begins.
    br = int(np.floor((start_px[0] + 0.5 - grid.origin_px[0]) / grid.cell_px))
    bc = int(np.floor((start_px[1] + 0.5 - grid.origin_px[1]) / grid.cell_px))
    start_cell = int(grid.index[br, bc])
    return Floor(occ, robot, blocked_padded, feasible, reachable, floor, start_px, grid,
                 start_cell)
