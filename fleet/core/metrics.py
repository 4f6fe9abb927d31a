"""Coverage metrics, one definition each, shared by every command.

All of them can be recomputed from the map and a trajectory alone:

* ``coverage_pct``: share of the reachable floor (``fleet.core.footprint``) swept by the
  coverage disk of diameter w along the path: a floor pixel counts as swept when its
  centre lies within the coverage radius (w/2 less 1.5 mm, see
  ``fleet.core.footprint.coverage_radius_px``) of the polyline through the trajectory
  points [%].
* ``cell_coverage_pct``: share of the reachable coverage cells whose anchor the
  robot visited [%].
* ``path_length_m``: summed length of the trajectory's straight segments [m].
* ``turns``: vertices of the path (collinear points merged) where the heading changes
  by more than ``TURN_THRESHOLD_RAD``.
* ``rotation_rad``: summed absolute heading change at those vertices [rad]; for a run
  whose trajectory records the robot's heading (fleet runs), what the robot turned:
  the summed absolute change of that heading (``heading_rotation``).  A robot backing
  up out of a dead end turns its path round without turning itself.
* ``overlap_pct``: repeated cell visits, 100 * (visits - distinct cells) / distinct cells.
* ``redundancy``: repeated floor, path length x w / swept floor area - 1 (0 for a
  perfect lawnmower without any re-swept floor).
* ``makespan_s``: time until the floor is covered [s] (for offline plans, the timed
  trajectory at the robot's nominal speed and turn rate).
* ``planning_s``: wall time spent planning [s].

The same figures against the continuous truth (floor, coverage, T*, makespan / T*,
redundancy, rotation per m^2), on a grid of about 1 cm, are in
``fleet.core.fine_coverage``.
"""

from __future__ import annotations

import numba
import numpy as np

from fleet.core.footprint import coverage_radius_px

TURN_THRESHOLD_RAD = np.deg2rad(1.0)


@numba.njit(cache=True)
def _sweep(mask, points, radius):
    h, w = mask.shape
    r2 = radius * radius
    n = points.shape[0]
    for k in range(max(n - 1, 1)):
        ar, ac = points[k, 0], points[k, 1]
        br, bc = points[min(k + 1, n - 1), 0], points[min(k + 1, n - 1), 1]
        vr, vc = br - ar, bc - ac
        len2 = vr * vr + vc * vc
        i0 = max(int(np.floor(min(ar, br) - radius)), 0)
        i1 = min(int(np.ceil(max(ar, br) + radius)), h - 1)
        j0 = max(int(np.floor(min(ac, bc) - radius)), 0)
        j1 = min(int(np.ceil(max(ac, bc) + radius)), w - 1)
        for i in range(i0, i1 + 1):
            pr = i + 0.5
            for j in range(j0, j1 + 1):
                if mask[i, j]:
                    continue
                pc = j + 0.5
                t = 0.0
                if len2 > 0.0:
                    t = ((pr - ar) * vr + (pc - ac) * vc) / len2
                    t = min(1.0, max(0.0, t))
                dr = ar + t * vr - pr
                dc = ac + t * vc - pc
                if dr * dr + dc * dc <= r2:
                    mask[i, j] = True


def swept_mask(shape: tuple[int, int], points_px: np.ndarray, radius_px: float) -> np.ndarray:
    """Pixels whose centre lies within ``radius_px`` of the polyline ``points_px`` (row, col)."""
    mask = np.zeros(shape, dtype=bool)
    sweep_into(mask, points_px, radius_px)
    return mask


def sweep_into(mask: np.ndarray, points_px: np.ndarray, radius_px: float) -> None:
    """Set, in place, the pixels ``swept_mask`` would return (for growing a sweep)."""
    if len(points_px):
        _sweep(mask, np.ascontiguousarray(points_px, dtype=np.float64), float(radius_px) + 1e-9)


def path_length(points: np.ndarray) -> float:
    """Summed segment length of an (N, 2) polyline, in its own units."""
    if len(points) < 2:
        return 0.0
    return float(np.hypot(*np.diff(points, axis=0).T).sum())


def heading_changes(points_xy: np.ndarray) -> np.ndarray:
    """Absolute heading changes [rad] at the vertices of a map-frame polyline."""
    steps = np.diff(points_xy, axis=0)
    steps = steps[np.hypot(*steps.T) > 1e-9]
    if len(steps) < 2:
        return np.zeros(0)
    heading = np.arctan2(steps[:, 1], steps[:, 0])
    change = np.abs(np.angle(np.exp(1j * np.diff(heading))))
    return change


def turns_and_rotation(points_xy: np.ndarray) -> tuple[int, float]:
    """(turns, total rotation [rad]) along a polyline, by the definitions above."""
    change = heading_changes(points_xy)
    turning = change > TURN_THRESHOLD_RAD
    return int(turning.sum()), float(change[turning].sum())


def heading_rotation(theta: np.ndarray) -> float:
    """What a robot turned [rad]: the summed absolute change of its recorded heading
    ``theta`` (N,) [rad], each step wrapped to [-pi, pi]."""
    if len(theta) < 2:
        return 0.0
    return float(np.abs(np.angle(np.exp(1j * np.diff(theta)))).sum())


def overlap_pct(visits: list[int] | np.ndarray) -> float:
    """100 * (visits - distinct cells) / distinct cells."""
    visits = np.asarray(visits)
    distinct = len(np.unique(visits))
    return 100.0 * (len(visits) - distinct) / distinct if distinct else 0.0


def coverage_metrics(
    floor: np.ndarray,
    points_px: np.ndarray,
    resolution_m: float,
    width_m: float,
    points_xy: np.ndarray,
) -> dict[str, float]:
    """coverage_pct, path_length_m, turns, rotation_rad and redundancy of one path.

    Args:
        floor: bool (H, W) reachable floor.
        points_px: (N, 2) path in pixel units (row, col).
        resolution_m: pixel size [m].
        width_m: coverage width w [m].
        points_xy: the same path in map-frame metres (for turns).
    """
    swept = swept_mask(floor.shape, points_px, coverage_radius_px(width_m, resolution_m)) & floor
    covered_m2 = float(swept.sum()) * resolution_m**2
    length_m = path_length(points_px) * resolution_m
    turns, rotation = turns_and_rotation(points_xy)
    return {
        "coverage_pct": 100.0 * float(swept.sum()) / max(int(floor.sum()), 1),
        "path_length_m": length_m,
        "turns": turns,
        "rotation_rad": rotation,
        "redundancy": length_m * width_m / covered_m2 - 1.0 if covered_m2 > 0 else 0.0,
        "covered_area_m2": covered_m2,
        "floor_area_m2": float(floor.sum()) * resolution_m**2,
    }
