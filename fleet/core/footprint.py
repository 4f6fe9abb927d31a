"""Where a circular robot may be, and which floor its footprint can reach.

The robot is a disk of radius ``r`` [m] that sweeps a band of coverage width ``w``
[m] (default ``2 r``).  Geometry is exact against the map's pixel *squares*, not
just their centres: a robot centre ``p`` is collision-free when the open disk of
radius ``r`` around ``p`` meets no non-free pixel square (outside the image counts
as non-free).  Robot centres are planned on pixel centres.  Such a centre is called
*feasible* when its clearance exceeds ``r`` plus a small margin ``1 / (4 r_px)``
[px]: the margin bounds how far a straight move to an 8-adjacent feasible centre
can dip towards a wall corner (the sagitta of a chord of at most sqrt(2) px in an
arc of radius ``r_px``), so every move between 8-adjacent feasible centres is
collision-free too.

The *reachable floor* is the set of free pixels whose centre lies within ``w / 2``
(inclusive) of a feasible centre connected (8-adjacency) to the start: the floor that
the footprint can sweep at all.  Coverage percentages are measured on it.

A floor pixel counts as *swept* only when its centre lies within the coverage radius
``w / 2 - COVERAGE_TOLERANCE_M`` of the path.  Pixel centres lie on a lattice, so many
lie exactly ``w / 2`` from a robot centre; whether such a pixel counts would hinge on
rounding the trajectory and on how it is sampled.  The tolerance makes the swept set
one that every reasonable recomputation (a band or disks at trajectory points, ``<``
or ``<=``) also counts, and the planner is built to sweep the floor that way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from scipy import ndimage

from fleet.core.maps import MapError, OccupancyMap

MIN_RADIUS_M, MAX_RADIUS_M = 0.02, 2.0
MAX_WIDTH_RADII = 4.0  # a coverage width up to twice the robot's diameter (a wide sensor)


@dataclass(frozen=True)
class RobotSpec:
    """A circular robot.

    Attributes:
        radius_m: footprint radius [m].
        coverage_width_m: width of the swept band [m]; None means 2 * radius_m.
        max_speed_mps: nominal linear speed for timing offline plans [m/s].
        max_turn_rate_rps: nominal in-place turn rate for timing offline plans [rad/s].
    """

    radius_m: float = 0.15
    coverage_width_m: float | None = None
    max_speed_mps: float = 0.3
    max_turn_rate_rps: float = 1.5

    def __post_init__(self) -> None:
        if not MIN_RADIUS_M <= self.radius_m <= MAX_RADIUS_M:  # also refuses NaN
            raise ValueError(f"robot radius must be in [{MIN_RADIUS_M:g}, {MAX_RADIUS_M:g}] m, "
                             f"got {self.radius_m}")
        w = self.coverage_width_m
        if w is not None and not 0 < w <= MAX_WIDTH_RADII * self.radius_m:
            raise ValueError(f"coverage width must be > 0 m and at most {MAX_WIDTH_RADII:g} x "
                             f"the robot radius ({MAX_WIDTH_RADII * self.radius_m:g} m), got {w}")

    @property
    def width_m(self) -> float:
        """Coverage width w [m]."""
        return self.coverage_width_m if self.coverage_width_m is not None else 2 * self.radius_m


def blocked_with_border(free: np.ndarray) -> np.ndarray:
    """Non-free mask padded by one blocked pixel on every side (outside the image)."""
    return np.pad(~free, 1, constant_values=True)


@numba.njit(cache=True)
def _square_clearance_ok(blocked_padded, rows, cols, offsets_r, offsets_c, offsets_d, limit):
    """For each candidate pixel, True when no blocked square lies closer than ``limit``."""
    out = np.ones(rows.shape[0], dtype=np.bool_)
    h, w = blocked_padded.shape
    for k in range(rows.shape[0]):
        r = rows[k] + 1
        c = cols[k] + 1
        for m in range(offsets_r.shape[0]):
            if offsets_d[m] >= limit:
                break
            rr = r + offsets_r[m]
            cc = c + offsets_c[m]
            if rr < 0 or cc < 0 or rr >= h or cc >= w or blocked_padded[rr, cc]:
                out[k] = False
                break
    return out


def clearance_margin_px(radius_px: float) -> float:
    """Extra clearance [px] that makes moves between 8-adjacent feasible centres safe."""
    return 1.0 / (4.0 * radius_px) + 0.01


def feasible_centres(occ: OccupancyMap, radius_m: float) -> np.ndarray:
    """Boolean (H, W): pixel centres where the robot disk (plus margin) meets no blocked square.

    Exact against pixel squares: the distance from a pixel centre to the square of a
    pixel offset by (di, dj) is hypot(max(|di| - 1/2, 0), max(|dj| - 1/2, 0)) [px].
    """
    radius_px = radius_m / occ.resolution_m
    limit = radius_px + clearance_margin_px(radius_px)
    free = occ.free
    blocked = blocked_with_border(free)
    # Centre-to-centre distance d bounds the square distance: d - sqrt(2)/2 <= ds <= d - 1/2.
    centre_dist = ndimage.distance_transform_edt(~blocked)[1:-1, 1:-1]
    sure = centre_dist - np.sqrt(0.5) >= limit
    maybe = free & ~sure & (centre_dist - 0.5 >= limit)
    reach = int(np.ceil(limit + 1))
    di, dj = np.mgrid[-reach : reach + 1, -reach : reach + 1]
    dist = np.hypot(np.maximum(np.abs(di) - 0.5, 0), np.maximum(np.abs(dj) - 0.5, 0))
    order = np.argsort(dist, axis=None, kind="stable")
    rows, cols = np.nonzero(maybe)
    ok = _square_clearance_ok(
        blocked,
        rows.astype(np.int64),
        cols.astype(np.int64),
        di.ravel()[order].astype(np.int64),
        dj.ravel()[order].astype(np.int64),
        dist.ravel()[order],
        limit,
    )
    feasible = sure & free
    feasible[rows[ok], cols[ok]] = True
    return feasible


COVERAGE_TOLERANCE_M = 0.0015


def coverage_radius_px(width_m: float, resolution_m: float) -> float:
    """Radius [px] within which a pixel centre counts as swept: w/2 - tolerance."""
    return (width_m / 2 - COVERAGE_TOLERANCE_M) / resolution_m


EIGHT = np.ones((3, 3), dtype=bool)


def component_of(mask: np.ndarray, pixel: tuple[int, int]) -> np.ndarray:
    """The 8-connected component of ``mask`` that contains ``pixel``."""
    labels, _ = ndimage.label(mask, structure=EIGHT)
    label = labels[pixel]
    if label == 0:
        return np.zeros_like(mask)
    return labels == label


def largest_component(mask: np.ndarray) -> np.ndarray:
    """The largest 8-connected component of ``mask`` (empty if mask is empty)."""
    labels, n = ndimage.label(mask, structure=EIGHT)
    if n == 0:
        return np.zeros_like(mask)
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    return labels == int(np.argmax(sizes))


def reachable_floor(occ: OccupancyMap, reachable: np.ndarray, width_m: float) -> np.ndarray:
    """Free pixels whose centre lies within w/2 (inclusive) of a reachable centre."""
    dist_px = ndimage.distance_transform_edt(~reachable)
    return occ.free & (dist_px * occ.resolution_m <= width_m / 2 + 1e-9)


def resolve_start(
    occ: OccupancyMap, feasible: np.ndarray, start: str | tuple[float, float], radius_m: float
) -> tuple[int, int]:
    """A start keyword (``corner``/``center``) or map-frame (x, y) [m] -> a feasible pixel.

    ``center`` is the feasible pixel of the largest free area nearest its centroid;
    ``corner`` the one nearest the lower-left corner of that area's bounding box.
    """
    if isinstance(start, str):
        floor = largest_component(feasible)
        rows, cols = np.nonzero(floor)
        if rows.size == 0:
            raise MapError(
                f"{occ.source}: no place on the map fits a robot of radius {radius_m} m"
            )
        if start == "center":
            target = (rows.mean(), cols.mean())
        elif start == "corner":
            target = (rows.max(), cols.min())
        else:
            raise MapError(f"start must be 'corner', 'center' or 'x,y' in metres, got {start!r}")
        k = int(np.argmin((rows - target[0]) ** 2 + (cols - target[1]) ** 2))
        return int(rows[k]), int(cols[k])
    x, y = start
    row_f, col_f = occ.world_to_pixel(np.array(x), np.array(y))
    row, col = int(np.floor(row_f)), int(np.floor(col_f))
    h, w = occ.shape
    if not (0 <= row < h and 0 <= col < w):
        raise MapError(f"{occ.source}: start ({x}, {y}) m lies outside the map")
    if not occ.free[row, col]:
        raise MapError(f"{occ.source}: start ({x}, {y}) m lies inside an obstacle or unknown space")
    if not feasible[row, col]:
        raise MapError(
            f"{occ.source}: start ({x}, {y}) m is too close to an obstacle for a robot of "
            f"radius {radius_m} m"
        )
    return row, col
