"""Floor completion: short detours to the reachable floor that the cell plan misses.

A plan through cell anchors sweeps a band of width w, but floor near walls, in
corners and beside clutter can lie outside every band although the footprint
reaches it (the loss that left the reference study at 56-82 % of real floors).
This step finds that floor on the fine map and adds visit points for it:

1. missed = reachable floor - floor swept by the path.
2. Greedy set cover with lazy gains: the reachable robot centre whose coverage disk
   (radius w/2) holds the most missed pixels is chosen, its disk counts as swept, and
   so on while a choice still gains at least ``min_gain_m2`` of floor.
3. Each visit point is inserted into the path segment where it lengthens the path
   least (cheapest insertion), in order along the segment, so a point at a lane's end
   becomes a swing into the corner on the way to the next lane.  An insertion is kept
   only when both new segments are collision-free.
"""

from __future__ import annotations

import heapq

import numpy as np
from scipy.signal import fftconvolve
from scipy.spatial import cKDTree

from fleet.geometry import segment_is_clear
from fleet.metrics import swept_mask


def disk_offsets(radius_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Integer (d_row, d_col) offsets whose pixel centres lie within ``radius_px``."""
    reach = int(np.floor(radius_px))
    di, dj = np.mgrid[-reach : reach + 1, -reach : reach + 1]
    inside = di**2 + dj**2 <= radius_px**2 + 1e-9
    return di[inside], dj[inside]


def choose_visit_points(missed: np.ndarray, reachable: np.ndarray, radius_px: float,
                        min_gain_px: float) -> list[tuple[int, int]]:
    """Greedy set cover of ``missed`` pixels by coverage disks at reachable pixel centres."""
    if not missed.any():
        return []
    di, dj = disk_offsets(radius_px)
    reach = int(np.floor(radius_px))
    kernel = np.zeros((2 * reach + 1, 2 * reach + 1))
    kernel[di + reach, dj + reach] = 1.0
    gain = np.rint(fftconvolve(missed.astype(np.float64), kernel, mode="same"))
    gain[~reachable] = 0
    rows, cols = np.nonzero(gain >= min_gain_px)
    heap = [(-gain[r, c], int(r), int(c)) for r, c in zip(rows, cols, strict=True)]
    heapq.heapify(heap)
    missed = missed.copy()
    h, w = missed.shape
    chosen = []
    while heap:
        neg, r, c = heapq.heappop(heap)
        rr, cc = r + di, c + dj
        ok = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
        current = int(missed[rr[ok], cc[ok]].sum())
        if current < min_gain_px:
            continue
        if current < -neg:
            heapq.heappush(heap, (-current, r, c))
            continue
        chosen.append((r, c))
        missed[rr[ok], cc[ok]] = False
    return chosen


def insert_visits(path: np.ndarray, visits: np.ndarray, blocked_padded: np.ndarray,
                  radius_px: float, candidates: int = 8) -> np.ndarray:
    """Insert visit points (pixel units) into the polyline by cheapest collision-free insertion."""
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
    best = seg[np.arange(len(visits)), np.argmin(cost, axis=1)]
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


def complete_floor(path: np.ndarray, floor: np.ndarray, reachable: np.ndarray,
                   blocked_padded: np.ndarray, radius_px: float, cover_radius_px: float,
                   min_gain_px: float) -> tuple[np.ndarray, int]:
    """The path with detours to missed floor, and the number of visit points added."""
    swept = swept_mask(floor.shape, path, cover_radius_px)
    missed = floor & ~swept
    points = choose_visit_points(missed, reachable, cover_radius_px, min_gain_px)
    if not points:
        return path, 0
    visits = np.array(points, dtype=np.float64) + 0.5
    new_path = insert_visits(path, visits, blocked_padded, radius_px)
    return new_path, len(new_path) - len(path)
