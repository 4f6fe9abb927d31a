"""The world model every fleet process derives identically from the scenario.

The coordinator and each agent load the same map with the same robot and the same
first start, so they lay the same coverage grid and speak of cells by the same ids.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from decomposition import spread_cells
from fleet.core.coverage_grid import CoverageGrid
from fleet.core.edge_pass import boundary_rings, clear_runs
from fleet.core.fine_coverage import FineFloor, fine_floor
from fleet.core.floor import Floor, coverage_grid, prepare_floor
from fleet.core.footprint import RobotSpec
from fleet.core.geometry import shortcut_polyline
from fleet.core.maps import MapError, OccupancyMap

# Robots plan with this much more clearance than their radius: a point-and-go robot
# strays a few millimetres off its path, and touching a wall stops it.
PLANNING_CLEARANCE_M = 0.01
BODY_GUARD_M = 0.06  # a lost body blocks cell anchors closer than two radii and this [m]
# A robot covers a cell standing on its anchor, or within its route's lookahead of it
# (robot_agent.brain.LOOKAHEAD_M, 0.15 m): a claim of a cell whose anchor lies farther
# than this many cell edges from where the robot says it stands is not plausible.
CLAIM_REACH_CELLS = 1.5
# The edge pass runs this much beyond the true radius (simplified by 1 mm), and its legs
# are checked this much beyond: a route along a ring keeps to its segments, and to the
# curves its small turns are driven as (checked themselves), within about a millimetre.
FLEET_EDGE_MARGIN_M = 0.004
EDGE_CLEARANCE_M = 0.002


@dataclass
class FleetWorld:
    """Coverage grid and geometry shared by the fleet (map frame in metres).

    ``floor`` is laid for the robot radius plus PLANNING_CLEARANCE_M (where robots go);
    ``measured_floor`` is the footprint-reachable floor of the true radius, on the map's
    pixels (what coverage is measured on).
    """

    floor: Floor
    grid: CoverageGrid
    measured_floor: np.ndarray

    @property
    def n_cells(self) -> int:
        return self.grid.n_cells

    @property
    def edge_radius_px(self) -> float:
        """Radius [lattice px] edge-pass legs are checked with: the true radius and
        EDGE_CLEARANCE_M."""
        fl = self.floor
        return (fl.robot.radius_m - PLANNING_CLEARANCE_M + EDGE_CLEARANCE_M) / \
            fl.lattice.resolution_m

    @cached_property
    def fine(self) -> FineFloor | None:
        """The floor the true radius reaches on the fine grid the coverage figure uses
        (``fleet.core.fine_coverage``), or None on a map without free pixels."""
        fl = self.floor
        start = self.to_xy(np.array([fl.start_px], dtype=float) + 0.5)
        return fine_floor(fl.occ, fl.robot.radius_m - PLANNING_CLEARANCE_M, start)

    @cached_property
    def fine_floor(self) -> np.ndarray:
        """The map pixels whose centre lies on the floor the true radius reaches,
        judged on the fine grid the coverage figure uses (``fleet.core.fine_coverage``).
        On map pixels the true radius does not pass where a gap is a few centimetres
        wider than the robot: the floor of such a recess was counted against the fleet
        but never handed out (hbrs_c069_lab: 0.4 m^2 in three recesses)."""
        if self.fine is None:
            return self.measured_floor
        return self.fine.at_pixel_centres(self.floor.occ.shape) | self.measured_floor

    @cached_property
    def edge_runs(self) -> list[np.ndarray]:
        """The edge pass's runs [lattice px] (``fleet.core.edge_pass``) for the true
        radius: rings FLEET_EDGE_MARGIN_M beyond it, cut where a segment is not clear."""
        fl = self.floor
        rings = boundary_rings(fl.occ, fl.reachable, fl.scale,
                               fl.robot.radius_m - PLANNING_CLEARANCE_M, FLEET_EDGE_MARGIN_M)
        return [run for ring in rings
                for run in clear_runs(ring, fl.blocked_padded, self.edge_radius_px)]

    def cell_of(self, x: float, y: float) -> int:
        """The coverage cell whose block holds the point (x, y) [m], or -1."""
        return int(self.cells_of(np.array([[x, y]], dtype=float))[0])

    def cells_of(self, xy: np.ndarray) -> np.ndarray:
        """The coverage cell of each point of an (N, 2) array [m], -1 off the grid."""
        r, c = self.floor.lattice.world_to_pixel(xy[:, 0], xy[:, 1])
        br = np.floor((r - self.grid.origin_px[0]) / self.grid.cell_px).astype(np.int64)
        bc = np.floor((c - self.grid.origin_px[1]) / self.grid.cell_px).astype(np.int64)
        inside = (br >= 0) & (br < self.grid.shape[0]) & (bc >= 0) & (bc < self.grid.shape[1])
        cells = np.full(len(xy), -1, dtype=np.int64)
        cells[inside] = self.grid.index[br[inside], bc[inside]]
        return cells

    def to_xy(self, points_px: np.ndarray) -> np.ndarray:
        x, y = self.floor.lattice.pixel_to_world(points_px[:, 0], points_px[:, 1])
        return np.column_stack([x, y])

    def anchor_xy(self, cell: int) -> np.ndarray:
        return self.to_xy(self.grid.anchors[cell][None, :])[0]

    @cached_property
    def anchors_xy(self) -> np.ndarray:
        """Every cell's anchor [m], (n_cells, 2): peers' claims are checked against
        them at every intent."""
        xy = self.to_xy(self.grid.anchors)
        xy.setflags(write=False)
        return xy

    def route_xy(self, cells: list[int], straighten: bool) -> np.ndarray:
        """Waypoints [m] through the moves cells[0] -> cells[1] -> ... (cells[0] excluded).

        With ``straighten`` the route is string-pulled (for escapes over covered cells).
        """
        points = [self.grid.anchors[cells[0]][None, :]]
        for a, b in itertools.pairwise(cells):
            points.append(self.grid.move_polyline(a, b)[1:])
        px = np.concatenate(points)
        if straighten and len(px) > 2:
            px = shortcut_polyline(self.floor.blocked_padded, px, self.floor.clear_radius_px)
        return self.to_xy(px[1:])

    @property
    def cell_m(self) -> float:
        """The edge of a coverage cell [m]."""
        return float(self.grid.cell_px * self.floor.lattice.resolution_m)

    def claims_near(self, cells: list[int], xy: tuple[float, float]) -> bool:
        """Every cell of ``cells`` is on the grid and has its anchor within
        CLAIM_REACH_CELLS cell edges of ``xy`` [m]: what a robot standing there can
        have covered (an empty claim is plausible)."""
        ids = np.asarray(cells, dtype=np.int64)
        if len(ids) == 0:
            return True
        if ((ids < 0) | (ids >= self.n_cells)).any():
            return False
        anchors = self.anchors_xy[ids]
        reach = CLAIM_REACH_CELLS * self.cell_m
        return bool((np.hypot(anchors[:, 0] - xy[0], anchors[:, 1] - xy[1]) <= reach).all())

    def under_body(self, points: np.ndarray, xy: tuple[float, float]) -> np.ndarray:
        """Bool per point of an (N, 2) array [m]: within two radii and BODY_GUARD_M of a
        standing body at ``xy`` [m], so no robot centre can be there."""
        reach = 2 * self.floor.robot.radius_m + BODY_GUARD_M
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        return np.hypot(*(points - np.asarray(xy, dtype=float)).T) < reach

    def cells_under_body(self, xy: tuple[float, float]) -> np.ndarray:
        """Cells whose anchor is under a standing body at ``xy`` [m] (bool mask)."""
        return self.under_body(self.anchors_xy, xy)

    def lattice_with_bodies(self, bodies: list[tuple[float, float]],
                            guard_m: float = BODY_GUARD_M) -> tuple[np.ndarray, np.ndarray]:
        """(blocked_padded, reachable) of the planning lattice with each standing body at
        (x, y) [m] an obstacle: lattice pixels within its radius and half ``guard_m``
        (BODY_GUARD_M) are blocked, so a route checked against them keeps a robot's
        centre two radii and about ``guard_m`` / 2 from the body; reachable centres are
        the ones at least that far.  Half, not all of it: a robot the base stopped short
        of the body stands two radii and BODY_GUARD_M from it, and must be outside the
        zone to plan its way out (turtlebot3_world, robot_1's agent killed at 192.5 s:
        the robot beside it gave up every point it had, 94.3 %)."""
        fl = self.floor
        blocked, reachable = fl.blocked_padded.copy(), fl.reachable.copy()
        h, w = reachable.shape
        body_px = (fl.robot.radius_m - PLANNING_CLEARANCE_M + guard_m / 2) / \
            fl.lattice.resolution_m
        # Reachable centres are clear of the blocked pixels' squares, whose corners
        # reach half a diagonal beyond their centres: routes along the zone's edge were
        # refused by the checks they are held to (a peer could not be routed round).
        keep_px = body_px + fl.clear_radius_px + math.sqrt(0.5)
        span = int(np.ceil(keep_px)) + 2
        for x, y in bodies:
            r, c = (float(v) for v in fl.lattice.world_to_pixel(np.array(x), np.array(y)))
            r0, r1 = max(int(r) - span, 0), min(int(r) + span + 1, h)
            c0, c1 = max(int(c) - span, 0), min(int(c) + span + 1, w)
            if r0 >= r1 or c0 >= c1:
                continue
            rows, cols = np.mgrid[r0:r1, c0:c1]
            gap = np.hypot(rows + 0.5 - r, cols + 0.5 - c)
            blocked[r0 + 1:r1 + 1, c0 + 1:c1 + 1] |= gap < body_px
            reachable[r0:r1, c0:c1] &= gap >= keep_px
        return blocked, reachable

    def neighbours_of(self, cell: int) -> list[int]:
        return [int(c) for c in self.grid.neighbours[cell] if c >= 0]


def build_world(occ: OccupancyMap, robot: RobotSpec,
                first_start: str | tuple[float, float]) -> FleetWorld:
    """The fleet's world for robots like ``robot``; the first robot starts at ``first_start``."""
    planning = RobotSpec(robot.radius_m + PLANNING_CLEARANCE_M, robot.width_m,
                         robot.max_speed_mps, robot.max_turn_rate_rps)
    fl = prepare_floor(occ, planning, first_start)
    grid, _ = coverage_grid(fl)
    measured = prepare_floor(occ, robot, first_start).floor
    return FleetWorld(fl, grid, measured)


def spread_start_poses(world: FleetWorld, k: int, first_cell: int | None = None
                       ) -> list[tuple[float, float, float]]:
    """k start poses [m, rad] spread over the floor (farthest-point over the cells),
    the first at the floor's start (or on ``first_cell``); all facing along +x."""
    grid = world.grid
    start_cell = world.cell_of(*world.to_xy(np.array([world.floor.start_px]) + 0.5)[0]) \
        if first_cell is None else first_cell
    if k > grid.n_cells:
        raise MapError(f"{world.floor.occ.source}: {k} robots do not fit on "
                       f"{grid.n_cells} coverage cells")
    cells = spread_cells(grid.index >= 0, k, tuple(grid.blocks[start_cell]))
    poses = []
    for r, c in cells:
        x, y = world.anchor_xy(int(grid.index[r, c]))
        poses.append((float(x), float(y), 0.0))
    return poses
