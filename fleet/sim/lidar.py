"""A simulated 2D lidar: exact rays against pixel squares and discs.

Rays against the map walk the pixel grid cell by cell (Amanatides & Woo 1987) and stop
at the first blocked pixel square (outside the image counts as blocked), so a range is
the exact distance to the square's edge.  Rays against robots and moving obstacles
(discs) are solved in closed form.  Noise, if any, comes from a generator passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from fleet.core.maps import OccupancyMap


@dataclass(frozen=True)
class LidarSpec:
    """A 2D lidar.

    Attributes:
        beams: number of beams, evenly spread over ``fov_rad`` (first at -fov/2).
        fov_rad: field of view [rad]; 2 pi for all around.
        range_m: maximum range [m]; beyond it a beam reports inf.
        noise_std_m: standard deviation of Gaussian range noise [m].
    """

    beams: int = 180
    fov_rad: float = 2 * math.pi
    range_m: float = 8.0
    noise_std_m: float = 0.0

    def __post_init__(self) -> None:
        if self.beams < 1:
            raise ValueError(f"lidar beams must be >= 1, got {self.beams}")
        if not 0 < self.fov_rad <= 2 * math.pi:
            raise ValueError(f"lidar fov must be in (0, 2 pi], got {self.fov_rad}")
        if not self.range_m > 0 or self.noise_std_m < 0:
            raise ValueError("lidar range must be > 0 m and noise >= 0 m")

    def angles(self) -> np.ndarray:
        """Beam angles relative to the robot heading [rad]."""
        if self.fov_rad >= 2 * math.pi - 1e-12:
            return -math.pi + np.arange(self.beams) * (2 * math.pi / self.beams)
        if self.beams == 1:
            return np.zeros(1)
        return np.linspace(-self.fov_rad / 2, self.fov_rad / 2, self.beams)


@numba.njit(cache=True)
def _grid_ray(blocked_padded, r0, c0, dr, dc, max_t):
    """Distance [px] along (dr, dc) (unit) from (r0, c0) to the first blocked square."""
    h, w = blocked_padded.shape
    i = int(np.floor(r0))
    j = int(np.floor(c0))
    if i + 1 < 0 or j + 1 < 0 or i + 1 >= h or j + 1 >= w or blocked_padded[i + 1, j + 1]:
        return 0.0
    step_i = 1 if dr > 0 else -1
    step_j = 1 if dc > 0 else -1
    inf = 1e300
    t_max_i = ((i + 1 - r0) / dr if dr > 0 else (r0 - i) / -dr) if dr != 0 else inf
    t_max_j = ((j + 1 - c0) / dc if dc > 0 else (c0 - j) / -dc) if dc != 0 else inf
    t_delta_i = 1.0 / abs(dr) if dr != 0 else inf
    t_delta_j = 1.0 / abs(dc) if dc != 0 else inf
    while True:
        if t_max_i < t_max_j:
            t = t_max_i
            i += step_i
            t_max_i += t_delta_i
        else:
            t = t_max_j
            j += step_j
            t_max_j += t_delta_j
        if t > max_t:
            return inf
        if i + 1 < 0 or j + 1 < 0 or i + 1 >= h or j + 1 >= w or blocked_padded[i + 1, j + 1]:
            return t


@numba.njit(cache=True)
def _grid_rays(blocked_padded, r0, c0, dirs, max_t):
    out = np.empty(dirs.shape[0])
    for k in range(dirs.shape[0]):
        out[k] = _grid_ray(blocked_padded, r0, c0, dirs[k, 0], dirs[k, 1], max_t)
    return out


def ray_disc_distances(origin: np.ndarray, directions: np.ndarray, centres: np.ndarray,
                       radii: np.ndarray) -> np.ndarray:
    """Per ray, distance [m] to the nearest disc it enters (inf if none).

    ``directions`` (B, 2) are unit vectors; a ray starting inside a disc reports 0.
    """
    if len(centres) == 0:
        return np.full(len(directions), np.inf)
    rel = centres[None, :, :] - origin[None, None, :]  # (1, D, 2)
    proj = np.einsum("bk,bdk->bd", directions, np.broadcast_to(rel, (len(directions),
                                                                     *rel.shape[1:])))
    dist2 = np.sum(rel**2, axis=-1) - proj**2  # squared distance of centre from ray line
    half = np.sqrt(np.maximum(radii[None, :] ** 2 - dist2, 0.0))
    t = proj - half
    inside = np.sum(rel**2, axis=-1) <= radii[None, :] ** 2
    t = np.where(inside, 0.0, t)
    hit = (dist2 <= radii[None, :] ** 2) & (proj + half >= 0)
    return np.where(hit, np.maximum(t, 0.0), np.inf).min(axis=1)


def scan(occ: OccupancyMap, blocked_padded: np.ndarray, pose: tuple[float, float, float],
         spec: LidarSpec, discs: np.ndarray, disc_radii: np.ndarray,
         rng: np.random.Generator | None = None) -> np.ndarray:
    """Ranges [m] of one scan from ``pose`` (map frame); inf where nothing is in range.

    ``discs`` (D, 2) and ``disc_radii`` (D,) are other robots and moving obstacles [m].
    """
    x, y, theta = pose
    world_angles = theta + spec.angles()
    dirs_xy = np.column_stack([np.cos(world_angles), np.sin(world_angles)])
    yaw = occ.origin[2]
    c, s = math.cos(yaw), math.sin(yaw)
    # Map-frame direction -> pixel (row, col) direction (rows grow downwards).
    dirs_px = np.column_stack([-(-s * dirs_xy[:, 0] + c * dirs_xy[:, 1]),
                               c * dirs_xy[:, 0] + s * dirs_xy[:, 1]])
    row, col = occ.world_to_pixel(np.array(x), np.array(y))
    max_t = spec.range_m / occ.resolution_m
    walls = _grid_rays(blocked_padded, float(row), float(col), dirs_px, max_t)
    ranges = walls * occ.resolution_m
    others = ray_disc_distances(np.array([x, y]), dirs_xy, discs, disc_radii)
    ranges = np.minimum(ranges, others)
    if spec.noise_std_m > 0 and rng is not None:
        ranges = ranges + rng.normal(0.0, spec.noise_std_m, len(ranges))
        ranges = np.maximum(ranges, 0.0)
    ranges[ranges > spec.range_m] = np.inf
    return ranges
