"""Floor completion: short detours to the reachable floor that the cell plan misses.

A plan through cell anchors sweeps a band of width w, but floor near walls, in
corners and beside clutter can lie outside every band although the footprint
reaches it (the loss that left the reference study at 56-82 % of real floors).
This step finds that floor on the fine map and adds visit points for it:

1. missed = reachable floor - floor swept by the path.
2. Greedy set cover with lazy gains: the robot centre whose coverage disk holds the
   most missed pixels is chosen, its disk counts as swept, and so on while a choice
   still gains at least ``min_gain_px`` pixels.  Candidates are the reachable pixel
   centres and, for the reachable pixels on the edge of the reachable area, the same
   centres pushed towards the nearest wall as far as the footprint stays clear: the
   row of floor next to a wall lies exactly w/2 from the nearest lattice centre and is
   swept for sure only from such an off-lattice centre.
3. Each visit point is inserted into the path segment where it lengthens the path
   least (cheapest insertion), in order along the segment, so a point at a lane's end
   becomes a swing into the corner on the way to the next lane.  An insertion is kept
   only when both new segments are collision-free.
"""

from __future__ import annotations

import heapq

import numba
import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from fleet.core.geometry import segment_is_clear
from fleet.core.metrics import swept_mask

REACH_M = 0.03  # a robot centre this close to a visit point has visited it [m]
NO_WAY_IN = -1  # the origin of an edge-pass point no straight move reaches (fleet completion)


@numba.njit(cache=True)
def _disk_count(missed, pr, pc, radius, clear):
    """Missed pixels whose centre lies within ``radius`` of (pr, pc); cleared if ``clear``."""
    h, w = missed.shape
    r2 = radius * radius + 1e-9
    i0 = max(int(np.floor(pr - radius)), 0)
    i1 = min(int(np.ceil(pr + radius)), h - 1)
    j0 = max(int(np.floor(pc - radius)), 0)
    j1 = min(int(np.ceil(pc + radius)), w - 1)
    count = 0
    for i in range(i0, i1 + 1):
        for j in range(j0, j1 + 1):
            if missed[i, j]:
                d2 = (i + 0.5 - pr) ** 2 + (j + 0.5 - pc) ** 2
                if d2 <= r2:
                    count += 1
                    if clear:
                        missed[i, j] = False
    return count


@numba.njit(cache=True)
def _lazy_greedy(missed, points, gains, radius, min_gain):
    """Greedy set cover with lazy gain updates; returns chosen indices and their gains."""
    heap = [(-gains[0], 0)]
    heap.pop()
    for k in range(points.shape[0]):
        if gains[k] >= min_gain:
            heap.append((-gains[k], k))
    heapq.heapify(heap)
    chosen = []
    chosen_gain = []
    while len(heap) > 0:
        neg, k = heapq.heappop(heap)
        current = float(_disk_count(missed, points[k, 0], points[k, 1], radius, False))
        if current < min_gain:
            continue
        if current < -neg:
            heapq.heappush(heap, (-current, k))
            continue
        _disk_count(missed, points[k, 0], points[k, 1], radius, True)
        chosen.append(k)
        chosen_gain.append(current)
    return np.array(chosen, dtype=np.int64), np.array(chosen_gain)


@numba.njit(cache=True)
def _push(blocked_padded, points, dirs, radius, max_step):
    """Move each point along its direction as far as a clear straight move allows."""
    out = points.copy()
    for k in range(points.shape[0]):
        lo, hi = 0.0, max_step
        for _ in range(10):
            mid = 0.5 * (lo + hi)
            qr = points[k, 0] + mid * dirs[k, 0]
            qc = points[k, 1] + mid * dirs[k, 1]
            if segment_is_clear(blocked_padded, points[k, 0], points[k, 1], qr, qc, radius):
                lo = mid
            else:
                hi = mid
        out[k, 0] = points[k, 0] + lo * dirs[k, 0]
        out[k, 1] = points[k, 1] + lo * dirs[k, 1]
    return out


def wall_hugging_points(reachable: np.ndarray, blocked_padded: np.ndarray,
                        clear_radius_px: float) -> np.ndarray:
    """Robot centres between the pixel lattice and the walls, (K, 2) in pixel units.

    Each reachable pixel on the edge of the reachable area is pushed towards its nearest
    blocked pixel as far as the footprint stays clear (at most one pixel): these centres
    sweep the row of floor next to a wall that lattice centres only touch at w/2.
    """
    edge = reachable & ~ndimage.binary_erosion(reachable, structure=np.ones((3, 3)))
    rows, cols = np.nonzero(edge)
    if rows.size == 0:
        return np.zeros((0, 2))
    _, (ir, ic) = ndimage.distance_transform_edt(~blocked_padded, return_indices=True)
    near = np.stack([ir[rows + 1, cols + 1] - 1, ic[rows + 1, cols + 1] - 1], axis=1)
    start = np.stack([rows, cols], axis=1) + 0.5
    direction = near + 0.5 - start
    direction /= np.maximum(np.hypot(*direction.T), 1e-12)[:, None]
    return _push(blocked_padded, start, direction, clear_radius_px, 1.0)


@numba.njit(cache=True)
def _disk_counts(missed, points, radius):
    out = np.empty(points.shape[0])
    for k in range(points.shape[0]):
        out[k] = _disk_count(missed, points[k, 0], points[k, 1], radius, False)
    return out


def choose_visit_points(missed: np.ndarray, candidates: np.ndarray, radius_px: float,
                        min_gain_px: float) -> np.ndarray:
    """Greedy set cover of ``missed`` pixels by coverage disks of ``radius_px``.

    ``candidates`` (K, 2) are robot centres in the pixel units of ``missed``.
    Returns (row, col, gain [px], candidate index) rows, in the order chosen.
    """
    if not missed.any() or len(candidates) == 0:
        return np.zeros((0, 4))
    points = np.ascontiguousarray(candidates, dtype=np.float64)
    gains = _disk_counts(missed, points, radius_px)
    chosen, chosen_gain = _lazy_greedy(missed.copy(), points, gains, radius_px,
                                       float(min_gain_px))
    if not len(chosen):
        return np.zeros((0, 4))
    return np.column_stack([points[chosen], chosen_gain, chosen])


def insert_visits(path: np.ndarray, visits: np.ndarray, blocked_padded: np.ndarray,
                  radius_px: float, candidates: int = 8,
                  worth: np.ndarray | None = None) -> np.ndarray:
    """Insert visit points (pixel units) into the polyline by cheapest collision-free insertion.

    With ``worth`` (one value [px] per visit), a visit is dropped when its insertion
    would lengthen the path by more than that.
    """
    if len(visits) == 0 or len(path) < 2:
        return path
    k = min(candidates, len(path))
    _, near = cKDTree(path).query(visits, k=k)
    near = near.reshape(len(visits), k)
    # Candidate segments: the ones before and after each nearby vertex.
    seg = np.clip(np.concatenate([near - 1, near], axis=1), 0, len(path) - 2)
    a, b = path[seg], path[seg + 1]
    q = visits[:, None, :]
    cost = (np.hypot(*(q - a).transpose(2, 0, 1)) + np.hypot(*(b - q).transpose(2, 0, 1))
            - np.hypot(*(b - a).transpose(2, 0, 1)))
    pick = np.argmin(cost, axis=1)
    best = seg[np.arange(len(visits)), pick]
    if worth is not None:
        keep = cost[np.arange(len(visits)), pick] <= worth
        visits, best = visits[keep], best[keep]
    ab = path[best + 1] - path[best]
    t = np.einsum("ij,ij->i", visits - path[best], ab) / np.maximum(
        np.einsum("ij,ij->i", ab, ab), 1e-12)
    order = np.lexsort((t, best))
    out = [path[0]]
    pos = 0
    for s in range(len(path) - 1):
        last = out[-1]
        nxt = path[s + 1]
        while pos < len(order) and best[order[pos]] == s:
            q = visits[order[pos]]
            pos += 1
            if segment_is_clear(blocked_padded, last[0], last[1], q[0], q[1], radius_px) and \
                    segment_is_clear(blocked_padded, q[0], q[1], nxt[0], nxt[1], radius_px):
                out.append(q)
                last = q
        out.append(nxt)
    return np.array(out)


def completion_candidates(reachable: np.ndarray, blocked_padded: np.ndarray,
                          radius_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Robot centres [lattice px] for detours, and the reachable pixel each comes from.

    The centres are the reachable pixel centres and the wall-hugging points (see
    ``wall_hugging_points``); a straight move from a centre's origin pixel centre to the
    centre is collision-free.
    """
    rows, cols = np.nonzero(reachable)
    lattice = np.column_stack([rows, cols])
    edge = reachable & ~ndimage.binary_erosion(reachable, structure=np.ones((3, 3)))
    er, ec = np.nonzero(edge)
    hugging = wall_hugging_points(reachable, blocked_padded, radius_px)
    points = np.concatenate([lattice + 0.5, hugging])
    origins = np.concatenate([lattice, np.column_stack([er, ec])]).astype(np.int64)
    return points, origins


def complete_floor(path: np.ndarray, floor: np.ndarray, candidates: np.ndarray,
                   blocked_padded: np.ndarray, radius_px: float, cover_radius_px: float,
                   min_gain_px: float, min_yield: float = 0.0,
                   scale: int = 1) -> tuple[np.ndarray, int]:
    """The path with detours to missed floor, and the number of visit points added.

    ``path``, ``candidates`` (see ``completion_candidates``), ``blocked_padded`` and
    ``radius_px`` (move checks) are in lattice pixels; ``floor``, ``cover_radius_px``
    and ``min_gain_px`` in map pixels, with ``scale`` lattice pixels per map pixel.
    ``min_yield`` drops a detour whose new floor is less than min_yield x the band it
    adds (extra path length x coverage width).
    """
    swept = swept_mask(floor.shape, path / scale, cover_radius_px)
    missed = floor & ~swept
    if not missed.any():
        return path, 0
    # Only centres within reach of missed floor can gain anything.
    near = ndimage.binary_dilation(missed, iterations=int(np.ceil(cover_radius_px)) + 1)
    map_pos = np.floor(candidates / scale).astype(np.int64)
    inside = near[np.clip(map_pos[:, 0], 0, near.shape[0] - 1),
                  np.clip(map_pos[:, 1], 0, near.shape[1] - 1)]
    chosen = choose_visit_points(missed, candidates[inside] / scale, cover_radius_px,
                                 min_gain_px)
    if not len(chosen):
        return path, 0
    worth = None
    if min_yield > 0:
        worth = scale * chosen[:, 2] / (min_yield * 2 * cover_radius_px)
    new_path = insert_visits(path, chosen[:, :2] * scale, blocked_padded, radius_px,
                             worth=worth)
    return new_path, len(new_path) - len(path)
