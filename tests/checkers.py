"""Independent recomputation of a run record's claims from the map and trajectories.csv.

Written apart from the project's own geometry (no numba, different algorithms), so the
tests compare two implementations of one documented definition:

* a trajectory point collides when the robot disk (radius r) overlaps a non-free
  pixel square or leaves the image (touching is no collision);
* the reachable floor: free pixels within w/2 of a robot centre (pixel centre) with
  clearance above r that is 8-connected to the first trajectory point (a gap exactly
  as wide as the robot, touched on both sides, is no way through);
* coverage: reachable floor pixels whose centre lies within w/2 of a trajectory point
  (points are at most one 0.1 s step apart).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from scipy import ndimage

from fleet.core.maps import OccupancyMap


def read_csv(path: Path) -> dict[str, np.ndarray]:
    with path.open() as fh:
        reader = csv.DictReader(fh)
        assert reader.fieldnames == ["t", "robot", "x", "y", "theta"], reader.fieldnames
        per: dict[str, list] = {}
        for row in reader:
            per.setdefault(row["robot"], []).append(
                [float(row["t"]), float(row["x"]), float(row["y"]), float(row["theta"])])
    return {k: np.array(v) for k, v in per.items()}


def to_pixel(occ: OccupancyMap, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Map frame [m] -> continuous (row, col); the image's lower-left corner is the origin."""
    ox, oy, yaw = occ.origin
    dx, dy = x - ox, y - oy
    u = math.cos(yaw) * dx + math.sin(yaw) * dy
    v = -math.sin(yaw) * dx + math.cos(yaw) * dy
    return occ.shape[0] - v / occ.resolution_m, u / occ.resolution_m


def colliding_points(occ: OccupancyMap, rows: np.ndarray, cols: np.ndarray,
                     radius_px: float) -> np.ndarray:
    """Bool per point: the disk overlaps a non-free pixel square (or leaves the image)."""
    blocked = np.pad(~occ.free, 1, constant_values=True)
    reach = math.ceil(radius_px) + 1
    hit = np.zeros(len(rows), dtype=bool)
    base_r = np.floor(rows).astype(int)
    base_c = np.floor(cols).astype(int)
    for di in range(-reach, reach + 1):
        for dj in range(-reach, reach + 1):
            i, j = base_r + di, base_c + dj
            ii = np.clip(i + 1, 0, blocked.shape[0] - 1)
            jj = np.clip(j + 1, 0, blocked.shape[1] - 1)
            b = blocked[ii, jj]
            dr = np.maximum.reduce([i - rows, np.zeros_like(rows), rows - (i + 1)])
            dc = np.maximum.reduce([j - cols, np.zeros_like(cols), cols - (j + 1)])
            hit |= b & (dr**2 + dc**2 < radius_px**2)
    return hit


def feasible_mask(occ: OccupancyMap, radius_px: float) -> np.ndarray:
    """Pixel centres farther than ``radius_px`` from every non-free square (exact kernel)."""
    reach = math.ceil(radius_px) + 1
    di, dj = np.mgrid[-reach:reach + 1, -reach:reach + 1]
    d = np.hypot(np.maximum(np.abs(di) - 0.5, 0), np.maximum(np.abs(dj) - 0.5, 0))
    kernel = d <= radius_px + 1e-9
    blocked = np.pad(~occ.free, reach + 1, constant_values=True)
    grown = ndimage.binary_dilation(blocked, structure=kernel)
    return ~grown[reach + 1:-reach - 1, reach + 1:-reach - 1]


def reachable_floor(occ: OccupancyMap, start_rc: tuple[float, float], radius_px: float,
                    cover_px: float, strict: bool = False) -> np.ndarray:
    feasible = feasible_mask(occ, radius_px)
    labels, _ = ndimage.label(feasible, structure=np.ones((3, 3)))
    r, c = int(start_rc[0]), int(start_rc[1])
    # The start may sit between pixel centres: take the areas of the pixels around it.
    around = np.unique(labels[max(r - 1, 0):r + 2, max(c - 1, 0):c + 2])
    around = around[around > 0]
    assert around.size, "no collision-free pixel centre next to the first trajectory point"
    reach = np.isin(labels, around)
    dist = ndimage.distance_transform_edt(~reach)
    return occ.free & ((dist < cover_px) if strict else (dist <= cover_px + 1e-9))


def disk_union(shape: tuple[int, int], rows: np.ndarray, cols: np.ndarray,
               cover_px: float, strict: bool = False) -> np.ndarray:
    """Pixels whose centre lies within ``cover_px`` of some point."""
    mask = np.zeros(shape, dtype=bool)
    reach = math.ceil(cover_px) + 1
    base_r = np.floor(rows).astype(int)
    base_c = np.floor(cols).astype(int)
    for di in range(-reach, reach + 1):
        for dj in range(-reach, reach + 1):
            i, j = base_r + di, base_c + dj
            ok = (i >= 0) & (i < shape[0]) & (j >= 0) & (j < shape[1])
            d2 = (i + 0.5 - rows) ** 2 + (j + 0.5 - cols) ** 2
            near = d2 < cover_px**2 if strict else d2 <= cover_px**2 + 1e-9
            sel = ok & near
            mask[i[sel], j[sel]] = True
    return mask


def recompute(occ: OccupancyMap, traj: np.ndarray, radius_m: float, width_m: float,
              strict: bool = False) -> dict:
    """coverage_pct, path_length_m and collisions of one robot's trajectory rows.

    The coverage radius is exactly w/2; ``strict`` counts distances < w/2 instead of <=.
    """
    rows, cols = to_pixel(occ, traj[:, 1], traj[:, 2])
    radius_px = radius_m / occ.resolution_m
    cover_px = width_m / 2 / occ.resolution_m
    floor = reachable_floor(occ, (rows[0], cols[0]), radius_px, cover_px, strict)
    swept = disk_union(occ.shape, rows, cols, cover_px, strict)
    steps = np.hypot(np.diff(traj[:, 1]), np.diff(traj[:, 2]))
    return {
        "coverage_pct": 100.0 * (swept & floor).sum() / floor.sum(),
        "path_length_m": float(steps.sum()),
        "collisions": int(colliding_points(occ, rows, cols, radius_px).sum()),
        "max_step_m": float(steps.max()) if len(steps) else 0.0,
        "max_dt_s": float(np.diff(traj[:, 0]).max()) if len(traj) > 1 else 0.0,
    }


def check_partition(mask: np.ndarray, lattice_labels: np.ndarray, k: int,
                    starts: np.ndarray | None = None) -> None:
    """Assert a partition's invariants: every cell of ``mask`` in exactly one of the k
    regions, nothing outside it, every region one 8-connected piece holding its start."""
    assert lattice_labels.shape == mask.shape
    assert (lattice_labels[~mask] == -1).all(), "labels outside the mask"
    assert ((lattice_labels[mask] >= 0) & (lattice_labels[mask] < k)).all(), "unlabelled cells"
    for r in range(k):
        region = lattice_labels == r
        assert region.any(), f"region {r} is empty"
        _, pieces = ndimage.label(region, structure=np.ones((3, 3)))
        assert pieces == 1, f"region {r} has {pieces} pieces"
        if starts is not None:
            assert lattice_labels[tuple(starts[r])] == r, f"robot {r} is not in its region"


def continuous_coverage(occ: OccupancyMap, trajectories: list[np.ndarray], radius_m: float,
                        width_m: float) -> tuple[float, float]:
    """(reachable floor [m^2], coverage [%]) in exact plane geometry (shapely), no grid.

    Obstacles are the non-free pixel squares and the outside of the image; the centres
    a robot may take are the points at least r from them, connected to the first
    point of a trajectory; the floor is the r-neighbourhood of those centres, the swept
    floor the w/2-neighbourhood of the trajectory polylines.  Frame: x = col, y = row
    [map px]."""
    from shapely.geometry import LineString, Point, box
    from shapely.ops import unary_union

    h, w = occ.shape
    blocked = ~occ.free
    squares = []
    for i in range(h):  # one rectangle per run of blocked pixels in a row
        row = np.concatenate([[False], blocked[i], [False]])
        edges = np.flatnonzero(row[1:] != row[:-1])
        squares += [box(a, i, b, i + 1) for a, b in zip(edges[::2], edges[1::2], strict=True)]
    outside = box(-10, -10, w + 10, h + 10).difference(box(0, 0, w, h))
    obstacles = unary_union([*squares, outside])
    r_px, cover_px = radius_m / occ.resolution_m, width_m / 2 / occ.resolution_m
    centres = box(0, 0, w, h).difference(obstacles.buffer(r_px, quad_segs=32))
    parts = list(getattr(centres, "geoms", [centres]))
    lines, reached = [], []
    for traj in trajectories:
        rows, cols = to_pixel(occ, traj[:, 1], traj[:, 2])
        start = Point(cols[0], rows[0])
        reached += [p for p in parts if p.distance(start) < 1e-3 and p not in reached]
        lines.append(LineString(np.column_stack([cols, rows])) if len(traj) > 1 else start)
    floor = unary_union(reached).buffer(r_px, quad_segs=32)
    swept = unary_union([g.buffer(cover_px, quad_segs=32) for g in lines])
    px_m2 = occ.resolution_m ** 2
    return floor.area * px_m2, 100.0 * floor.intersection(swept).area / floor.area
