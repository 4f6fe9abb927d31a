"""The floor one robot has to cover: reachable centres, reachable floor and coverage grid."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from fleet.core.coverage_grid import CoverageGrid, build_coverage_grid
from fleet.core.footprint import (
    RobotSpec,
    blocked_with_border,
    component_of,
    coverage_radius_px,
    feasible_centres,
    reachable_floor,
    resolve_start,
)
from fleet.core.maps import MapError, OccupancyMap

# Cells are slightly narrower than the coverage width so that neighbouring lanes overlap
# a little: a floor pixel exactly w/2 from two lanes would otherwise hinge on rounding.
CELL_TO_WIDTH = 0.98
SAFETY_MARGIN_PX = 0.02
MIN_RADIUS_PX = 2.9
MAX_LATTICE_PIXELS = 40_000_000  # about 1.5 GB of planning arrays


@dataclass
class Floor:
    """Everything derived from a map, a robot and a start before planning.

    Robot centres are planned on the pixel centres of ``lattice`` (the map, or the map
    split into ``scale`` x ``scale`` sub-pixels, see ``planning_map``); the floor is
    measured on the map itself, so that coverage means the same as anyone's
    recomputation from the map.  "Lattice px" and "map px" below name the two units.

    Attributes:
        occ: the map.
        lattice: the planning lattice (``occ`` when scale is 1).
        scale: lattice pixels per map pixel along an axis.
        robot: the robot.
        blocked_padded: lattice non-free mask padded by one blocked pixel.
        feasible: bool lattice mask of collision-free robot centres.
        reachable: bool lattice mask of feasible centres connected to the start.
        floor: bool map mask of the reachable floor (see ``fleet.core.footprint``).
        start_px: (row, col) start lattice pixel.
        cell_px: coverage cell edge [lattice px].
    """

    occ: OccupancyMap
    lattice: OccupancyMap
    scale: int
    robot: RobotSpec
    blocked_padded: np.ndarray
    feasible: np.ndarray
    reachable: np.ndarray
    floor: np.ndarray
    start_px: tuple[int, int]
    cell_px: float

    @property
    def radius_px(self) -> float:
        """Robot radius [lattice px]."""
        return self.robot.radius_m / self.lattice.resolution_m

    @property
    def clear_radius_px(self) -> float:
        """Radius [lattice px] for move checks: the robot radius plus SAFETY_MARGIN_PX, so
        that rounding trajectory coordinates never puts the footprint on a wall."""
        return self.radius_px + SAFETY_MARGIN_PX

    @property
    def cover_radius_map_px(self) -> float:
        """Coverage radius [map px] (w/2 less the tolerance of ``fleet.core.footprint``)."""
        return coverage_radius_px(self.robot.width_m, self.occ.resolution_m)


def planning_map(occ: OccupancyMap, radius_m: float) -> OccupancyMap:
    """The lattice the planner works on: ``occ`` itself, or ``occ`` split into k x k
    sub-pixels when the robot radius spans fewer than MIN_RADIUS_PX pixels.

    Robot centres are planned on pixel centres; on a coarse map (0.1 m pixels for a
    0.15 m robot) those centres sit up to 0.05 m off the line a robot would really take
    through a narrow passage, so corridors would only be passable touching their walls.
    Sub-pixels restore that freedom; map_server's frame is unchanged.
    """
    k = int(np.ceil(MIN_RADIUS_PX * occ.resolution_m / radius_m))
    if k <= 1:
        return occ
    k += 1 - k % 2  # odd, so that every map pixel centre is a lattice pixel centre too
    size = occ.classes.size * k * k
    if size > MAX_LATTICE_PIXELS:
        raise MapError(f"{occ.source}: a robot radius of {radius_m:g} m on {occ.resolution_m:g} "
                       f"m pixels needs {k} x {k} sub-pixels per pixel, a lattice of {size:,} "
                       f"pixels, more than the {MAX_LATTICE_PIXELS:,} this program takes; "
                       "use a larger radius or a finer map")
    classes = np.repeat(np.repeat(occ.classes, k, axis=0), k, axis=1)
    return OccupancyMap(classes, occ.resolution_m / k, occ.origin, occ.source)


def floor_on_map(occ: OccupancyMap, reachable: np.ndarray, scale: int,
                 width_m: float) -> np.ndarray:
    """Free map pixels whose centre lies within w/2 (inclusive) of a reachable lattice centre."""
    if scale == 1:
        return reachable_floor(occ, reachable, width_m)
    rows, cols = np.nonzero(reachable)
    tree = cKDTree(np.column_stack([rows + 0.5, cols + 0.5]) / scale)
    fr, fc = np.nonzero(occ.free)
    limit = width_m / 2 / occ.resolution_m + 1e-9
    dist, _ = tree.query(np.column_stack([fr + 0.5, fc + 0.5]), distance_upper_bound=limit)
    floor = np.zeros(occ.shape, dtype=bool)
    near = dist <= limit
    floor[fr[near], fc[near]] = True
    return floor


def prepare_floor(occ: OccupancyMap, robot: RobotSpec, start: str | tuple[float, float],
                  cell_size_m: float | None = None) -> Floor:
    """Feasible and reachable centres, reachable floor and coverage grid for one start.

    ``cell_size_m`` defaults to CELL_TO_WIDTH x the coverage width.
    """
    lattice = planning_map(occ, robot.radius_m)
    scale = occ.shape[0] and lattice.shape[0] // occ.shape[0]
    feasible = feasible_centres(lattice, robot.radius_m)
    start_px = resolve_start(lattice, feasible, start, robot.radius_m)
    reachable = component_of(feasible, start_px)
    floor = floor_on_map(occ, reachable, scale, robot.width_m)
    blocked_padded = blocked_with_border(lattice.free)
    cell_m = cell_size_m if cell_size_m is not None else CELL_TO_WIDTH * robot.width_m
    return Floor(occ, lattice, scale, robot, blocked_padded, feasible, reachable, floor,
                 start_px, cell_m / lattice.resolution_m)


def coverage_grid(fl: Floor, shift: tuple[float, float] = (0.0, 0.0)) -> tuple[CoverageGrid, int]:
    """The coverage grid over the floor with its lattice shifted by ``shift`` cells, and the
    cell whose block holds the start pixel."""
    rows, cols = np.nonzero(fl.floor)
    corner = (float(rows.min() * fl.scale), float(cols.min() * fl.scale))
    grid = build_coverage_grid(fl.reachable, corner, fl.blocked_padded, fl.cell_px,
                               fl.clear_radius_px, shift)
    br = int(np.floor((fl.start_px[0] + 0.5 - grid.origin_px[0]) / grid.cell_px))
    bc = int(np.floor((fl.start_px[1] + 0.5 - grid.origin_px[1]) / grid.cell_px))
    return grid, int(grid.index[br, bc])
