"""Coverage against the continuous truth, on a grid finer than the map (about 1 cm).

Map pixel centres flatter cluttered maps (a thin strip along a wall holds few centres),
so the figures every run reports are measured on sub-pixels:

* the reachable floor is the union of every collision-free footprint disk (radius r)
  whose centre is connected to a robot's start; obstacles are the map's non-free pixel
  squares, and outside the image is blocked;
* the swept floor is the union of the disks of radius w/2 along the trajectories
  (the polyline through the recorded points, swept exactly);
* both are evaluated on the centres of sub-pixels ``scale`` times finer than the map
  (``scale`` = ceil(resolution / FINE_PX_M)), within the free area's bounding box.

From them come the fleet's lower bound T* = A / (k w v_max) (A the reachable floor
[m^2], k robots, w the coverage width, v_max the drive limit): no fleet can cover the
floor faster.  Centre clearances come from a Euclidean distance transform between
sub-pixel centres, less half a sub-pixel (exact towards a wall along the grid, a few
millimetres generous at corners).  Along the floor's edge, where an edge pass sweeps
parallel to a wall a few millimetres off, the sub-pixels the sweep's boundary crosses
count their swept share (from the centre's distance to the paths), not all or nothing:
counted by centres, a bundled map plan's figure was 0.30 pp above the exact one.
Against exact plane geometry (the tests' shapely checker) the coverage agrees within
0.13 pp on every shared map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from fleet.core.maps import OccupancyMap
from fleet.core.metrics import sweep_into

FINE_PX_M = 0.01  # the evaluation grid's pixel, at most [m]


@dataclass(frozen=True)
class FineCoverage:
    """Reachable and swept floor on the fine grid.

    Attributes:
        floor_m2: the footprint-reachable floor A [m^2].
        covered_m2: the part of it the trajectories swept [m^2].
        scale: sub-pixels per map pixel along an axis.
    """

    floor_m2: float
    covered_m2: float
    scale: int

    @property
    def coverage_pct(self) -> float:
        return 100.0 * self.covered_m2 / self.floor_m2 if self.floor_m2 > 0 else 0.0


def lower_bound_s(floor_m2: float, robots: int, width_m: float, max_speed_mps: float) -> float:
    """T* = A / (k w v_max) [s]: the time no fleet of ``robots`` can beat."""
    return floor_m2 / (robots * width_m * max_speed_mps)


def fine_scale(resolution_m: float) -> int:
    return max(1, math.ceil(resolution_m / FINE_PX_M - 1e-9))


@dataclass(frozen=True)
class FineFloor:
    """The footprint-reachable floor on sub-pixels ``scale`` times finer than the map,
    over the free area's bounding box with one blocked sub-pixel round it: sub-pixel
    (i, j) is map pixel ((i - 1) / scale + top, (j - 1) / scale + left)."""

    floor: np.ndarray
    scale: int
    top: int
    left: int

    def to_fine(self, occ: OccupancyMap, xy: np.ndarray) -> np.ndarray:
        """(N, 2) points [m] as continuous sub-pixel coordinates (row, col)."""
        r, c = occ.world_to_pixel(xy[:, 0], xy[:, 1])
        return np.column_stack([(r - self.top) * self.scale + 1,
                                (c - self.left) * self.scale + 1])

    def at_pixel_centres(self, shape: tuple[int, int]) -> np.ndarray:
        """Map pixels (of ``shape``) whose centre's sub-pixel is floor."""
        out = np.zeros(shape, dtype=bool)
        s, mid = self.scale, self.scale // 2
        centres = self.floor[1 + mid:-1:s, 1 + mid:-1:s]
        h, w = centres.shape
        out[self.top:self.top + h, self.left:self.left + w] = centres
        return out


def fine_floor(occ: OccupancyMap, radius_m: float, starts_xy: np.ndarray,
               bodies_xy: np.ndarray | None = None) -> FineFloor | None:
    """The floor a robot of ``radius_m`` reaches from any of ``starts_xy`` (N, 2) [m]
    (see the module), or None on a map without free pixels.  ``bodies_xy`` (M, 2) [m]:
    robots lost where they stand, disks of ``radius_m`` that are obstacles like the
    walls (the floor under them and what they wall off is not the others' to reach)."""
    s = fine_scale(occ.resolution_m)
    px_m = occ.resolution_m / s
    rows, cols = np.nonzero(occ.free)
    if not len(rows):
        return None
    top, left = int(rows.min()), int(cols.min())
    free = occ.free[top:int(rows.max()) + 1, left:int(cols.max()) + 1]
    # One blocked sub-pixel around the box: outside it the map is non-free or not there.
    fine = np.pad(np.repeat(np.repeat(free, s, axis=0), s, axis=1), 1)
    out = FineFloor(fine, s, top, left)
    if bodies_xy is not None and len(bodies_xy):
        rr, cc = np.ogrid[:fine.shape[0], :fine.shape[1]]
        for r0, c0 in out.to_fine(occ, np.asarray(bodies_xy, dtype=float).reshape(-1, 2)):
            fine[(rr + 0.5 - r0) ** 2 + (cc + 0.5 - c0) ** 2 <= (radius_m / px_m) ** 2] = False
    clearance = ndimage.distance_transform_edt(fine) - 0.5  # [sub-px] to a blocked square
    feasible = clearance * px_m >= radius_m - 1e-9
    del clearance
    labels, _ = ndimage.label(feasible, structure=np.ones((3, 3), dtype=bool))
    starts = set()
    for r0, c0 in np.floor(out.to_fine(occ, np.asarray(starts_xy, dtype=float).reshape(-1, 2))):
        r0, c0 = int(r0), int(c0)
        window = labels[max(r0 - 2, 0):r0 + 3, max(c0 - 2, 0):c0 + 3]  # a start may touch
        starts.update(int(v) for v in np.unique(window[window > 0]))
    reach = np.isin(labels, sorted(starts))
    del labels
    # Feasible centres are samples 1 sub-pixel apart, so the nearest one to an edge of
    # the true centre set lies half a sub-pixel inside it on average: reach that much
    # farther, and the floor's edge is where it should be on average.
    floor = ndimage.distance_transform_edt(~reach) <= radius_m / px_m + 0.5
    floor &= fine
    return FineFloor(floor, s, top, left)


def missed_pixels(ff: FineFloor, occ: OccupancyMap, paths_xy: list[np.ndarray],
                  cover_m: float) -> np.ndarray:
    """Map pixels holding at least a strip of floor the disks of radius ``cover_m``
    [m] along ``paths_xy`` ((N, 2) [m] each) missed: ``scale`` unswept floor
    sub-pixels or more, as many as a strip one sub-pixel wide along a side.  On pixel
    centres a strip along a wall is never missed: lanes a few centimetres farther out
    sweep the centres next to it (turtlebot3_world: 0.15 of the 0.21 m^2 missed lay
    within 5 cm of a wall, much in strips 1 cm wide and up to 0.8 m long)."""
    s = ff.scale
    swept = np.zeros(ff.floor.shape, dtype=bool)
    for xy in paths_xy:
        if len(xy):
            sweep_into(swept, ff.to_fine(occ, np.asarray(xy, dtype=float)),
                       cover_m * s / occ.resolution_m)
    missed = ff.floor & ~swept
    inner = missed[1:-1, 1:-1]
    h, w = inner.shape[0] // s, inner.shape[1] // s
    counts = inner[:h * s, :w * s].reshape(h, s, w, s).sum(axis=(1, 3))
    out = np.zeros(occ.shape, dtype=bool)
    out[ff.top:ff.top + h, ff.left:ff.left + w] = counts >= s
    return out


def fine_coverage(occ: OccupancyMap, radius_m: float, width_m: float,
                  trajectories: list[np.ndarray],
                  bodies_xy: np.ndarray | None = None) -> FineCoverage:
    """The reachable floor of a robot of ``radius_m`` connected to the first point of
    any trajectory, and what disks of diameter ``width_m`` along the trajectories
    ((t, x, y, ...) rows [s, m]) swept of it; with ``bodies_xy`` (lost robots where
    they stand [m]), the floor their bodies do not occupy or wall off."""
    s = fine_scale(occ.resolution_m)
    px_m = occ.resolution_m / s
    trajectories = [np.asarray(t, dtype=float) for t in trajectories if len(t)]
    ff = fine_floor(occ, radius_m, np.array([t[0, 1:3] for t in trajectories]),
                    bodies_xy) if trajectories else None
    if ff is None:
        return FineCoverage(0.0, 0.0, s)
    floor = ff.floor
    paths = [ff.to_fine(occ, t[:, 1:3]) for t in trajectories]
    swept = np.zeros(floor.shape, dtype=bool)
    for path in paths:
        sweep_into(swept, path, width_m / 2 / px_m)
    area = px_m * px_m
    covered = float((floor & swept).sum()) + _edge_correction(floor, swept, paths,
                                                              width_m / 2 / px_m)
    return FineCoverage(float(floor.sum()) * area, covered * area, s)


def _edge_correction(floor: np.ndarray, swept: np.ndarray, paths_fine: list[np.ndarray],
                     cover_px: float) -> float:
    """Sub-pixels to add to the swept count for the floor's edge (may be negative).

    The floor's edge runs along sub-pixel sides (walls are map pixel squares), and an
    edge pass runs parallel to it a few millimetres off: a sub-pixel there counts all
    swept or all missed by its centre, by up to half a sub-pixel times the wall's
    length.  At the edge sub-pixels the sweep's boundary crosses (swept next to missed),
    the swept share is taken from the centre's distance D to the paths instead:
    clip(1/2 + (w/2 - D) / px, 0, 1), exact for a boundary parallel to a side."""
    edge = floor & ~ndimage.binary_erosion(floor, border_value=0)
    near = ndimage.binary_dilation(swept) & ~ndimage.binary_erosion(swept, border_value=0)
    rows, cols = np.nonzero(edge & near)
    if not len(rows):
        return 0.0
    points = []
    for path in paths_fine:  # vertices at most 0.2 sub-pixel apart: the nearest is exact
        if len(path) < 2:
            points.append(path)
            continue
        steps = np.diff(path, axis=0)
        n = np.maximum(np.ceil(np.hypot(*steps.T) / 0.2).astype(np.int64), 1)
        k = np.repeat(np.arange(len(steps)), n)
        frac = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
        points.append(np.vstack([path[k] + frac[:, None] * steps[k], path[-1:]]))
    d, _ = cKDTree(np.vstack(points)).query(np.column_stack([rows + 0.5, cols + 0.5]))
    share = np.clip(0.5 + (cover_px - d), 0.0, 1.0)
    return float(share.sum() - swept[rows, cols].sum())


def floor_figures(occ: OccupancyMap, radius_m: float, width_m: float, max_speed_mps: float,
                  trajectories: list[np.ndarray], robots: int, makespan_s: float,
                  path_length_m: float, rotation_rad: float) -> dict[str, float]:
    """The run record's figures against the continuous truth: floor A [m^2], coverage
    [%], T* [s], makespan / T*, redundancy (path x w / covered area - 1) and rotation
    per covered m^2 [rad/m^2]."""
    fc = fine_coverage(occ, radius_m, width_m, trajectories)
    t_star = lower_bound_s(fc.floor_m2, max(robots, 1), width_m, max_speed_mps)
    covered = fc.covered_m2
    return {
        "floor_m2": fc.floor_m2,
        "fine_coverage_pct": fc.coverage_pct,
        "lower_bound_s": t_star,
        "makespan_over_lower_bound": makespan_s / t_star if t_star > 0 else 0.0,
        "fine_redundancy": path_length_m * width_m / covered - 1.0 if covered > 0 else 0.0,
        "rotation_rad_per_m2": rotation_rad / covered if covered > 0 else 0.0,
    }
