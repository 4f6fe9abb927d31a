"""The fleet's shared state as ROS 2 occupancy grids (pure: world and book in, grid out).

Both grids lie on the coverage cells (one grid cell per coverage cell, its edge the
cell's), in the map frame, rows from the top as in a map image (``RosCodec.encode_grid``
flips them into ROS's bottom-first order):

* ``/coverage_map``: 100 where a cell is covered, 0 where it is still to sweep, -1 off
  the floor (RViz's "map" colour scheme shows covered floor black);
* ``/coverage_regions``: the region of robot i (1-based, in id order) as
  i * (100 // k), -1 for cells nobody holds (RViz's "costmap" scheme tells them apart).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fleet.core.fleet_world import FleetWorld


@dataclass(frozen=True)
class GridFrame:
    """Where the cell grid lies: edge [m] and lower-left corner (x [m], y [m], yaw [rad])."""

    resolution_m: float
    origin: tuple[float, float, float]


def grid_frame(world: FleetWorld) -> GridFrame:
    grid, lattice = world.grid, world.floor.lattice
    bottom = grid.origin_px[0] + grid.shape[0] * grid.cell_px
    x, y = lattice.pixel_to_world(np.array([bottom]), np.array([grid.origin_px[1]]))
    return GridFrame(grid.cell_px * lattice.resolution_m,
                     (float(x[0]), float(y[0]), float(lattice.origin[2])))


def coverage_values(world: FleetWorld, covered: np.ndarray) -> np.ndarray:
    """int8 (rows, cols), top row first: 100 covered, 0 to sweep, -1 off the floor."""
    index = world.grid.index
    out = np.full(index.shape, -1, dtype=np.int8)
    cells = index >= 0
    out[cells] = np.where(covered[index[cells]], 100, 0)
    return out


def region_values(world: FleetWorld, owner: np.ndarray, k: int) -> np.ndarray:
    """int8 (rows, cols), top row first: (rank + 1) * (100 // k) per cell held by the
    robot of that rank, -1 elsewhere."""
    index = world.grid.index
    out = np.full(index.shape, -1, dtype=np.int8)
    cells = index >= 0
    rank = owner[index[cells]]
    out[cells] = np.where(rank >= 0, (rank + 1) * (100 // max(k, 1)), -1)
    return out
