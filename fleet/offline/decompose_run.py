"""`fleet decompose`: split a map's coverage grid among robots and write the regions."""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from decomposition import (
    Decomposition,
    boundary_length,
    decompose,
    regions_connected,
    spread_cells,
    start_distances,
)
from fleet.core.coverage_grid import CoverageGrid
from fleet.core.floor import Floor, coverage_grid, prepare_floor
from fleet.core.footprint import RobotSpec
from fleet.core.maps import MapError, load_map
from fleet.core.render import regions_picture, save_picture

MAX_SPEED_RATIO = 100.0  # fastest / slowest robot
REGIONS_FORMAT = "fleet-regions/1"


def parse_starts(text: str) -> list[tuple[float, float]]:
    """``x,y;x,y;...`` in map-frame metres -> list of (x, y)."""
    starts = []
    for part in text.split(";"):
        part = part.strip()
        if not part:
            continue
        values = part.split(",")
        try:
            if len(values) != 2:
                raise ValueError
            x, y = float(values[0]), float(values[1])
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ValueError
            starts.append((x, y))
        except ValueError:
            raise ValueError(f"starts must be 'x,y;x,y;...' in metres, got {part!r}") from None
    return starts


def parse_speeds(text: str | None, k: int) -> np.ndarray:
    """``1,2,1`` -> relative speeds, one per robot (default all 1)."""
    if text is None:
        return np.ones(k)
    try:
        speeds = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise ValueError(f"speeds must be comma-separated numbers, got {text!r}") from None
    if len(speeds) != k or not np.all(speeds > 0) or not np.all(np.isfinite(speeds)):
        raise ValueError(f"need {k} speeds, all > 0, got {text!r}")
    if speeds.max() > MAX_SPEED_RATIO * speeds.min():
        raise ValueError(f"speeds {text!r} differ by more than {MAX_SPEED_RATIO:g}x: the "
                         "slowest robot would get no floor")
    return speeds


@dataclass
class DecomposeResult:
    floor: Floor
    grid: CoverageGrid
    decomposition: Decomposition
    starts_cells: np.ndarray
    wall_s: float


def block_of(grid: CoverageGrid, lattice_px: np.ndarray) -> np.ndarray:
    """Coverage-lattice (row, col) of points given in lattice pixels."""
    origin = np.array(grid.origin_px)
    return np.floor((lattice_px - origin) / grid.cell_px).astype(np.int64)


def decompose_map(map_path: Path, robot: RobotSpec, k: int,
                  starts_xy: list[tuple[float, float]] | None, speeds: np.ndarray | None,
                  method: str = "geodesic") -> DecomposeResult:
    """Load a map, lay its coverage grid and partition it among k robots."""
    t0 = time.perf_counter()
    occ = load_map(map_path)
    first = starts_xy[0] if starts_xy else "center"
    fl = prepare_floor(occ, robot, first)
    grid, start_cell = coverage_grid(fl)
    mask = grid.index >= 0
    if starts_xy:
        if len(starts_xy) != k:
            raise ValueError(f"--robots {k} needs {k} starts, got {len(starts_xy)}")
        cells = []
        for i, (x, y) in enumerate(starts_xy):
            r, c = fl.lattice.world_to_pixel(np.array(x), np.array(y))
            cell = block_of(grid, np.array([float(r), float(c)]))
            inside = (0 <= cell[0] < grid.shape[0]) and (0 <= cell[1] < grid.shape[1])
            if not inside or grid.index[cell[0], cell[1]] < 0:
                raise MapError(f"{occ.source}: start {i + 1} ({x}, {y}) m lies outside the "
                               f"floor reachable from start 1")
            cells.append(cell)
        starts_cells = np.array(cells)
    else:
        if k > grid.n_cells:
            raise ValueError(f"{k} robots but only {grid.n_cells} cells on this floor")
        starts_cells = spread_cells(mask, k, tuple(grid.blocks[start_cell]))
    decomposition = decompose(mask, starts_cells, speeds, method)
    return DecomposeResult(fl, grid, decomposition, starts_cells, time.perf_counter() - t0)


def region_rows(result: DecomposeResult) -> list[dict]:
    """One row per robot: start, cells, area [m2], share, speed, distance to region [m]."""
    fl, grid, d = result.floor, result.grid, result.decomposition
    cell_m = grid.cell_px * fl.lattice.resolution_m
    cells = d.cells_per_region
    anchors = grid.anchors[grid.index[result.starts_cells[:, 0], result.starts_cells[:, 1]]]
    xs, ys = fl.lattice.pixel_to_world(anchors[:, 0], anchors[:, 1])
    dist = start_distances(d.distances, d.labels, cell_m)
    connected = regions_connected(d.graph, d.labels, d.k)
    return [
        {"robot": f"robot_{r + 1}", "start": [float(xs[r]), float(ys[r])],
         "cells": int(cells[r]), "area_m2": float(cells[r] * cell_m**2),
         "share": float(cells[r] / cells.sum()), "speed": float(d.speeds[r]),
         "distance_m": float(dist[r]), "connected": bool(connected[r])}
        for r in range(d.k)
    ]


def write_decomposition(out: Path, map_path: Path, result: DecomposeResult) -> None:
    """regions.json, labels.npy (int32 per coverage cell, row 0 at the top) and regions.png."""
    out.mkdir(parents=True, exist_ok=True)
    fl, grid, d = result.floor, result.grid, result.decomposition
    cell_m = grid.cell_px * fl.lattice.resolution_m
    corner_x, corner_y = fl.lattice.pixel_to_world(np.array(grid.origin_px[0]),
                                                   np.array(grid.origin_px[1]))
    record = {
        "format": REGIONS_FORMAT,
        "map": str(map_path),
        "method": d.method,
        "k": d.k,
        "cell_size_m": cell_m,
        "grid_shape": list(grid.shape),
        "grid_origin_m": [float(corner_x), float(corner_y)],
        "grid_origin_note": "map-frame position of the top-left corner of cell (0, 0); "
                            "rows grow downwards like the map image",
        "imbalance": d.imbalance,
        "boundary_length_m": boundary_length(d.graph, d.labels, cell_m),
        "runtime_s": d.runtime_s,
        "regions": region_rows(result),
    }
    (out / "regions.json").write_text(json.dumps(record, indent=2) + "\n")
    np.save(out / "labels.npy", d.lattice.astype(np.int32))
    h, w = fl.occ.shape
    rows, cols = np.mgrid[0:h, 0:w]
    centres = np.stack([rows + 0.5, cols + 0.5], axis=-1) * fl.scale
    blocks = block_of(grid, centres)
    anchors = grid.anchors[grid.index[result.starts_cells[:, 0], result.starts_cells[:, 1]]]
    save_picture(regions_picture(fl.occ, fl.floor, blocks, d.lattice, anchors / fl.scale),
                 out / "regions.png")
