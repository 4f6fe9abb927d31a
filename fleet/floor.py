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

# Cells are slightly narrower than the coverage width so that neighbouring lanes overlap
# a little: a floor pixel exactly w/2 from two lanes would otherwise hinge on rounding.
CELL_TO_WIDTH = 0.98
SAFETY_MARGIN_PX = 0.02


@dataclass
class Floor:
    """Everything derived from a map, a robot and a start before planning.

    Attributes:
        occ: the map.
        robot: the robot.
        blocked_padded: non-free mask padded by one blocked pixel (outside the image).
        feasible: bool (H, W) collision-free robot centres (pixel centres).
        reachable: bool (H, W) feasible centres connected to the start.
        floor: bool (H, W) reachable floor (see ``fleet.footprint``).
        start_px: (row, col) start pixel.
        cell_px: coverage cell edge [px].
    """

    occ: OccupancyMap
    robot: RobotSpec
    blocked_padded: np.ndarray
    feasible: np.ndarray
    reachable: np.ndarray
    floor: np.ndarray
    start_px: tuple[int, int]
    cell_px: float

    @property
    def radius_px(self) -> float:
        """Robot radius [px]."""
        return self.robot.radius_m / self.occ.resolution_m

    @property
    def clear_radius_px(self) -> float:
        """Radius [px] for move checks: the robot radius plus SAFETY_MARGIN_PX, so that
        rounding trajectory coordinates never puts the footprint on a wall."""
        return self.radius_px + SAFETY_MARGIN_PX


def prepare_floor(occ: OccupancyMap, robot: RobotSpec, start: str | tuple[float, float],
                  cell_size_m: float | None = None) -> Floor:
    """Feasible and reachable centres, reachable floor and coverage grid for one start.

    ``cell_size_m`` defaults to CELL_TO_WIDTH x the coverage width.
    """
    feasible = feasible_centres(occ, robot.radius_m)
    start_px = resolve_start(occ, feasible, start, robot.radius_m)
    reachable = component_of(feasible, start_px)
    floor = reachable_floor(occ, reachable, robot.width_m)
    blocked_padded = blocked_with_border(occ.free)
    cell_m = cell_size_m if cell_size_m is not None else CELL_TO_WIDTH * robot.width_m
    fl = Floor(occ, robot, blocked_padded, feasible, reachable, floor, start_px,
               cell_m / occ.resolution_m)
    return fl


def coverage_grid(fl: Floor, shift: tuple[float, float] = (0.0, 0.0)) -> tuple[CoverageGrid, int]:
    """The coverage grid over the floor with its lattice shifted by ``shift`` cells, and the
    cell whose block holds the start pixel."""
    grid = build_coverage_grid(fl.reachable, fl.floor, fl.blocked_padded, fl.cell_px,
                               fl.clear_radius_px, shift)
    br = int(np.floor((fl.start_px[0] + 0.5 - grid.origin_px[0]) / grid.cell_px))
    bc = int(np.floor((fl.start_px[1] + 0.5 - grid.origin_px[1]) / grid.cell_px))
    return grid, int(grid.index[br, bc])
