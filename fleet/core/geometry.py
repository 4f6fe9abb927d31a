"""Exact disk-against-pixel geometry and shortest paths on the pixel grid.

Coordinates are continuous pixel units (row, col); pixel (i, j) is the square
[i, i+1] x [j, j+1], its centre at (i + 0.5, j + 0.5).
"""

from __future__ import annotations

import heapq

import numba
import numpy as np


@numba.njit(cache=True)
def _point_box_dist2(pr, pc, r0, c0):
    dr = max(r0 - pr, 0.0, pr - (r0 + 1.0))
    dc = max(c0 - pc, 0.0, pc - (c0 + 1.0))
    return dr * dr + dc * dc


@numba.njit(cache=True)
def _point_segment_dist2(pr, pc, ar, ac, br, bc):
    vr = br - ar
    vc = bc - ac
    len2 = vr * vr + vc * vc
    t = 0.0
    if len2 > 0.0:
        t = ((pr - ar) * vr + (pc - ac) * vc) / len2
        t = min(1.0, max(0.0, t))
    qr = ar + t * vr - pr
    qc = ac + t * vc - pc
    return qr * qr + qc * qc


@numba.njit(cache=True)
def segment_is_clear(blocked_padded, ar, ac, br, bc, radius_px):
    """True when a disk of ``radius_px`` moved along a->b meets no blocked pixel square.

    ``blocked_padded`` is the non-free mask padded by one blocked pixel (so index
    (i + 1, j + 1) is pixel (i, j)); points are in unpadded pixel units.  The distance
    between a segment and a square is the least of the endpoint-to-square and
    corner-to-segment distances; a crossing puts a corner within sqrt(2)/2 px.
    """
    h, w = blocked_padded.shape
    lim2 = radius_px * radius_px
    rmin = int(np.floor(min(ar, br) - radius_px)) - 1
    rmax = int(np.floor(max(ar, br) + radius_px)) + 1
    cmin = int(np.floor(min(ac, bc) - radius_px)) - 1
    cmax = int(np.floor(max(ac, bc) + radius_px)) + 1
    for i in range(rmin, rmax + 1):
        for j in range(cmin, cmax + 1):
            pi = i + 1
            pj = j + 1
            is_blocked = True
            if 0 <= pi < h and 0 <= pj < w:
                is_blocked = blocked_padded[pi, pj]
            if not is_blocked:
                continue
            r0 = float(i)
            c0 = float(j)
            if _point_box_dist2(ar, ac, r0, c0) < lim2 or _point_box_dist2(br, bc, r0, c0) < lim2:
                return False
            for k in range(4):
                cr = r0 + (k // 2)
                cc = c0 + (k % 2)
                if _point_segment_dist2(cr, cc, ar, ac, br, bc) < lim2:
                    return False
    return True


@numba.njit(cache=True)
def polyline_is_clear(blocked_padded, points, radius_px):
    """True when every segment of an (N, 2) polyline is clear (see segment_is_clear)."""
    for k in range(points.shape[0] - 1):
        if not segment_is_clear(
            blocked_padded,
            points[k, 0],
            points[k, 1],
            points[k + 1, 0],
            points[k + 1, 1],
            radius_px,
        ):
            return False
    return True


@numba.njit(cache=True)
def blocked_segments(blocked_padded, points, radius_px):
    """Per segment of an (N, 2) polyline: True where it is not clear (see
    segment_is_clear)."""
    out = np.zeros(max(points.shape[0] - 1, 0), dtype=np.bool_)
    for k in range(points.shape[0] - 1):
        out[k] = not segment_is_clear(blocked_padded, points[k, 0], points[k, 1],
                                      points[k + 1, 0], points[k + 1, 1], radius_px)
    return out


@numba.njit(cache=True)
def _window_dijkstra(passable, goals, start_r, start_c):
    """8-connected Dijkstra on a window; returns the flat index path start -> first goal."""
    h, w = passable.shape
    dist = np.full(h * w, np.inf)
    parent = np.full(h * w, -1, dtype=np.int64)
    source = start_r * w + start_c
    dist[source] = 0.0
    heap = [(0.0, source)]
    sqrt2 = np.sqrt(2.0)
    while len(heap) > 0:
        d, u = heapq.heappop(heap)
        if d > dist[u]:
            continue
        r, c = u // w, u % w
        if goals[r, c]:
            rev = [u]
            while rev[-1] != source:
                rev.append(parent[rev[-1]])
            return np.array(rev[::-1])
        for dr in range(-1, 2):
            for dc in range(-1, 2):
                if dr == 0 and dc == 0:
                    continue
                nr, nc = r + dr, c + dc
                if nr < 0 or nc < 0 or nr >= h or nc >= w or not passable[nr, nc]:
                    continue
                nd = d + (sqrt2 if dr != 0 and dc != 0 else 1.0)
                v = nr * w + nc
                if nd < dist[v]:
                    dist[v] = nd
                    parent[v] = u
                    heapq.heappush(heap, (nd, v))
    return np.zeros(0, dtype=np.int64)


def pixel_path(
    passable: np.ndarray,
    start: tuple[int, int],
    goals: np.ndarray,
    window: tuple[int, int, int, int] | None = None,
) -> list[tuple[int, int]] | None:
    """Shortest 8-connected path (steps of 1 and sqrt 2 px) over ``passable`` pixels.

    ``goals`` is a boolean mask of target pixels; the search stops at the first one.
    ``window`` = (r0, r1, c0, c1) limits the search to rows r0:r1 and cols c0:c1.
    Returns the pixel sequence from start to a goal, or None.
    """
    h, w = passable.shape
    r0, r1, c0, c1 = window if window is not None else (0, h, 0, w)
    if not (r0 <= start[0] < r1 and c0 <= start[1] < c1):
        return None
    flat = _window_dijkstra(np.ascontiguousarray(passable[r0:r1, c0:c1]),
                            np.ascontiguousarray(goals[r0:r1, c0:c1]),
                            start[0] - r0, start[1] - c0)
    if flat.size == 0:
        return None
    ww = c1 - c0
    return [(int(v // ww) + r0, int(v % ww) + c0) for v in flat]


def shortcut_polyline(
    blocked_padded: np.ndarray, points: np.ndarray, radius_px: float
) -> np.ndarray:
    """Greedy string pulling: drop vertices while the straight shortcut stays clear."""
    if len(points) <= 2:
        return points
    kept = [points[0]]
    i = 0
    n = len(points)
    while i < n - 1:
        j = i + 1
        while j + 1 < n and segment_is_clear(
            blocked_padded, points[i, 0], points[i, 1], points[j + 1, 0], points[j + 1, 1],
            radius_px,
        ):
            j += 1
        kept.append(points[j])
        i = j
    return np.array(kept)
