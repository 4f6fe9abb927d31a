"""The edge pass: the band along walls and obstacles, swept along the free space's boundary.

Lanes through cell anchors keep a robot centre at least half a cell from the walls, so
the floor next to a wall lies at the far edge of their coverage band or beyond it.  The
robot centres the footprint may take are C = {p : dist(p, obstacles) >= r}, and every
reachable floor point q outside C lies within r of C's boundary (its nearest point of
C is on the boundary).  A pass along the boundary of C (the offset curve of the free
space at the robot radius, which shapely's buffer computes) therefore sweeps the whole
wall band, corners and narrow places included, in one drive per boundary ring, where
visit points leave scallops.

The offset is taken ``margin_m`` beyond r and then simplified by ``simplify_m`` (1 mm:
the ring's small turns are driven as curves, not stops, so a close fit costs little),
so the ring keeps a clearance of r + margin - simplify; every segment is checked with
the planner's exact disk test (``fleet.core.geometry``) as well.  The floor strip lost
to the margin is about ``margin_m`` wide along the boundary.

Coordinates: lattice pixel units (row, col), as the planner's paths.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from shapely import Polygon, box, contains_xy, unary_union

from fleet.core.coverage_grid import CoverageGrid
from fleet.core.geometry import pixel_path, segment_is_clear, shortcut_polyline
from fleet.core.maps import OccupancyMap
from fleet.core.metrics import sweep_into

EDGE_MARGIN_M = 0.003  # the edge pass's clearance beyond the robot radius [m]
EDGE_SIMPLIFY_M = 0.001  # the rings' simplification: their chords cut in by at most this [m]
QUAD_SEGS = 8  # segments per quarter circle of the offset around convex corners
SWEPT_SHARE = 0.95  # a cell the edge pass sweeps this much of needs no lane


def obstacle_geometry(occ: OccupancyMap):
    """The non-free pixel squares and the outside of the image, in (x = col, y = row)
    pixel units: one rectangle per run of blocked pixels in a row, merged."""
    h, w = occ.shape
    blocked = ~occ.free
    padded = np.zeros((h, w + 2), dtype=bool)
    padded[:, 1:-1] = blocked
    edges = np.diff(padded.astype(np.int8), axis=1)
    rows, starts = np.nonzero(edges == 1)
    _, ends = np.nonzero(edges == -1)
    squares = [box(a, i, b, i + 1) for i, a, b in zip(rows, starts, ends, strict=True)]
    outside = box(-2, -2, w + 2, h + 2).difference(box(0, 0, w, h))
    return unary_union([*squares, outside])


def boundary_rings(occ: OccupancyMap, reachable: np.ndarray, scale: int, radius_m: float,
                   margin_m: float = EDGE_MARGIN_M,
                   simplify_m: float = EDGE_SIMPLIFY_M) -> list[np.ndarray]:
    """Closed rings (first vertex repeated last) along the boundary of the centres the
    robot can reach, ``radius_m + margin_m`` from every obstacle, in lattice px.

    ``reachable`` (lattice mask, ``scale`` lattice px per map px) picks the parts of the
    free space the robot can reach: a part counts when it holds a reachable pixel centre.
    """
    h, w = occ.shape
    offset_px = (radius_m + margin_m) / occ.resolution_m
    centres = box(0, 0, w, h).difference(
        obstacle_geometry(occ).buffer(offset_px, quad_segs=QUAD_SEGS))
    centres = centres.simplify(simplify_m / occ.resolution_m, preserve_topology=True)
    rows, cols = np.nonzero(reachable)
    if not len(rows):
        return []
    # Sample reachable centres (every lattice pixel would be millions on a large map).
    picks = np.linspace(0, len(rows) - 1, min(len(rows), 4000)).astype(np.int64)
    samples = np.column_stack([cols[picks] + 0.5, rows[picks] + 0.5]) / scale
    rings: list[np.ndarray] = []
    for part in getattr(centres, "geoms", [centres]):
        if not isinstance(part, Polygon) or part.is_empty:
            continue
        if not _holds_any(part, samples):
            continue
        for ring in [part.exterior, *part.interiors]:
            xy = np.asarray(ring.coords)
            rings.append(np.column_stack([xy[:, 1], xy[:, 0]]) * scale)
    return rings


def _holds_any(part: Polygon, samples: np.ndarray) -> bool:
    minx, miny, maxx, maxy = part.bounds
    near = samples[(samples[:, 0] >= minx) & (samples[:, 0] <= maxx)
                   & (samples[:, 1] >= miny) & (samples[:, 1] <= maxy)]
    return bool(len(near)) and bool(contains_xy(part, near[:, 0], near[:, 1]).any())


def clear_runs(ring: np.ndarray, blocked_padded: np.ndarray, radius_px: float
               ) -> list[np.ndarray]:
    """The ring cut at every segment the disk test refuses: open runs of >= 2 vertices,
    the one across the ring's seam joined up."""
    n = len(ring) - 1
    ok = np.array([segment_is_clear(blocked_padded, ring[k, 0], ring[k, 1], ring[k + 1, 0],
                                    ring[k + 1, 1], radius_px) for k in range(n)])
    if ok.all():
        return [ring]
    start = int(np.argmin(ok)) + 1  # just after a refused segment
    order = [(start + k) % n for k in range(n)]
    runs, current = [], [ring[order[0]]]
    for k in order:
        if ok[k]:
            current.append(ring[k + 1])
        else:
            if len(current) >= 2:
                runs.append(np.array(current))
            current = [ring[k + 1]]
    if len(current) >= 2:
        runs.append(np.array(current))
    return runs


def transit(reachable: np.ndarray, blocked_padded: np.ndarray, radius_px: float,
            a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """A collision-free polyline [lattice px] from ``a`` to ``b``, both clear robot
    centres: straight when clear, else along the reachable pixels, string-pulled; None
    when no such route is found.  The search runs in a window around both ends first
    (most transits are short), then over the whole lattice."""
    if segment_is_clear(blocked_padded, a[0], a[1], b[0], b[1], radius_px):
        return np.stack([a, b])
    ends = [_entry_pixel(reachable, blocked_padded, radius_px, p) for p in (a, b)]
    if ends[0] is None or ends[1] is None:
        return None
    goal = np.zeros_like(reachable)
    goal[ends[1]] = True
    h, w = reachable.shape
    pad = int(np.hypot(*(a - b))) + 20
    window = (max(min(ends[0][0], ends[1][0]) - pad, 0), min(max(ends[0][0], ends[1][0]) + pad, h),
              max(min(ends[0][1], ends[1][1]) - pad, 0), min(max(ends[0][1], ends[1][1]) + pad, w))
    pixels = pixel_path(reachable, ends[0], goal, window)
    if pixels is None:
        pixels = pixel_path(reachable, ends[0], goal)
    if pixels is None:
        return None
    points = np.concatenate([a[None], np.array(pixels, dtype=float) + 0.5, b[None]])
    return shortcut_polyline(blocked_padded, points, radius_px)


def _entry_pixel(reachable: np.ndarray, blocked_padded: np.ndarray, radius_px: float,
                 p: np.ndarray, search_px: int = 6) -> tuple[int, int] | None:
    """The nearest reachable lattice pixel joined to ``p`` by a clear straight move."""
    r0, c0 = int(p[0]), int(p[1])
    h, w = reachable.shape
    top, left = max(r0 - search_px, 0), max(c0 - search_px, 0)
    rows, cols = np.nonzero(reachable[top:min(r0 + search_px + 1, h),
                                      left:min(c0 + search_px + 1, w)])
    goals = np.column_stack([rows + top + 0.5, cols + left + 0.5])
    for k in np.argsort(np.hypot(*(goals - p).T))[:32]:
        if segment_is_clear(blocked_padded, p[0], p[1], goals[k, 0], goals[k, 1], radius_px):
            return int(goals[k, 0]), int(goals[k, 1])
    return None


def edge_tour(start: np.ndarray, runs: list[np.ndarray], reachable: np.ndarray,
              blocked_padded: np.ndarray, radius_px: float) -> np.ndarray:
    """One polyline [lattice px] from ``start`` through every run: nearest run next,
    entered at its vertex nearest to where the robot stands (a closed ring is driven
    round from there, an open run from its nearer end); runs no transit reaches are
    left out."""
    here = np.asarray(start, dtype=float)
    out = [here[None]]
    closed = [len(r) > 2 and bool(np.allclose(r[0], r[-1])) for r in runs]
    entries = [r[:-1] if c else r[[0, -1]] for r, c in zip(runs, closed, strict=True)]
    left = list(range(len(runs)))
    while left:
        gaps = [np.hypot(*(entries[k] - here).T) for k in left]
        pick = int(np.argmin([g.min() for g in gaps]))
        k, at = left.pop(pick), int(np.argmin(gaps[pick]))
        run = runs[k]
        if closed[k]:
            body = np.concatenate([run[at:-1], run[:at + 1]])
        else:
            body = run if at == 0 else run[::-1]
        leg = transit(reachable, blocked_padded, radius_px, here, body[0])
        if leg is None:
            continue
        out += [leg[1:], body[1:]]
        here = body[-1]
    return np.concatenate(out)


def extend_lane_ends(path: np.ndarray, blocked_padded: np.ndarray, radius_px: float,
                     cell_px: float) -> np.ndarray:
    """The path with each U-turn between lanes pushed out to the free space's boundary.

    A zig-zag turns from one lane to the next through two cell anchors (p -> a -> b -> q,
    a -> b one cell across, q -> b against p -> a).  The lanes' round ends leave a cusp
    of floor between two lanes that are not joined at that end, up to half a cell
    beyond the anchors, which the edge pass (r from the boundary) misses when the
    anchors stand farther in.  Both lanes are driven on along their axis as far as
    the footprint stays clear (at most a cell) and the turn is made there.
    """
    from fleet.core.completion import _push

    if len(path) < 4:
        return path
    out = [path[0], path[1]]
    k = 1
    while k < len(path) - 2:
        p, a, b, q = path[k - 1], path[k], path[k + 1], path[k + 2]
        lane_in, across, lane_out = a - p, b - a, q - b
        n_in, n_across, n_out = (float(np.hypot(*v)) for v in (lane_in, across, lane_out))
        if min(n_in, n_out) > 0.5 * cell_px and 0 < n_across <= 1.5 * cell_px:
            d = lane_in / n_in
            if (float(np.dot(d, lane_out)) < -0.95 * n_out
                    and abs(float(np.dot(d, across))) < 0.3 * n_across):
                ends = _push(blocked_padded, np.stack([a, b]), np.stack([d, d]), radius_px,
                             cell_px)
                if (np.hypot(*(ends - np.stack([a, b])).T) > 0.1 * cell_px).all() and \
                        segment_is_clear(blocked_padded, ends[0, 0], ends[0, 1], ends[1, 0],
                                         ends[1, 1], radius_px):
                    out += [ends[0], ends[1], b]
                    k += 1
                    continue
        out.append(b)
        k += 1
    out += list(path[k + 1:])
    return np.array(out)


def ways_in(pieces: list[np.ndarray], blocked_padded: np.ndarray, reachable: np.ndarray,
            radius_px: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per run or piece [lattice px], per vertex: its origin (the nearest reachable
    lattice pixel, (n, 2)) and whether a straight move from there to it keeps the disk
    of ``radius_px`` clear (a robot can set out for it; the others it reaches only by
    driving on along the run)."""
    _, (ir, ic) = ndimage.distance_transform_edt(~reachable, return_indices=True)
    h, w = reachable.shape
    out = []
    for piece in pieces:
        r = np.clip(piece[:, 0].astype(np.int64), 0, h - 1)
        c = np.clip(piece[:, 1].astype(np.int64), 0, w - 1)
        origin = np.column_stack([ir[r, c], ic[r, c]])
        ok = np.array([segment_is_clear(blocked_padded, o[0] + 0.5, o[1] + 0.5, p[0], p[1],
                                        radius_px)
                       for o, p in zip(origin, piece, strict=True)], dtype=bool)
        out.append((origin, ok))
    return out


def edge_swept(floor: np.ndarray, runs: list[np.ndarray], scale: int,
               cover_radius_px: float) -> np.ndarray:
    """Map pixels (the shape of ``floor``) the runs [lattice px] sweep."""
    swept = np.zeros(floor.shape, dtype=bool)
    for run in runs:
        sweep_into(swept, run / scale, cover_radius_px)
    return swept


def cells_swept(grid: CoverageGrid, floor: np.ndarray, swept: np.ndarray, scale: int,
                share: float = SWEPT_SHARE) -> np.ndarray:
    """Per cell: True when at least ``share`` of its floor pixels (map mask ``floor``)
    are in ``swept``: the lanes can leave it to the edge pass."""
    rows, cols = np.nonzero(floor)
    br = np.floor(((rows + 0.5) * scale - grid.origin_px[0]) / grid.cell_px).astype(np.int64)
    bc = np.floor(((cols + 0.5) * scale - grid.origin_px[1]) / grid.cell_px).astype(np.int64)
    inside = (br >= 0) & (br < grid.shape[0]) & (bc >= 0) & (bc < grid.shape[1])
    cell = np.full(len(rows), -1, dtype=np.int64)
    cell[inside] = grid.index[br[inside], bc[inside]]
    ok = cell >= 0
    total = np.bincount(cell[ok], minlength=grid.n_cells)
    hit = np.bincount(cell[ok], weights=swept[rows[ok], cols[ok]], minlength=grid.n_cells)
    return (total > 0) & (hit >= share * np.maximum(total, 1))



def _sweeping_missed(runs: list[np.ndarray], missed: np.ndarray, scale: int,
                     cover_radius_px: float) -> list[np.ndarray]:
    """Per run [lattice px]: the indices of its vertices within the coverage radius of a
    missed pixel (map mask ``missed``; to the pixel's far corner)."""
    near = ndimage.distance_transform_edt(~missed)
    h, w = missed.shape
    out = []
    for run in runs:
        rows = np.clip((run[:, 0] / scale).astype(np.int64), 0, h - 1)
        cols = np.clip((run[:, 1] / scale).astype(np.int64), 0, w - 1)
        out.append(np.flatnonzero(near[rows, cols] <= cover_radius_px + 0.71))
    return out


def needed_runs(runs: list[np.ndarray], missed: np.ndarray, scale: int,
                cover_radius_px: float) -> list[np.ndarray]:
    """The runs [lattice px] that sweep some floor still ``missed`` (map mask), whole:
    cutting a run into the pieces that are needed costs more in transits between them
    than it saves (bundled map: 709 -> 804 m of path)."""
    if not missed.any():
        return []
    hits = _sweeping_missed(runs, missed, scale, cover_radius_px)
    return [run for run, idx in zip(runs, hits, strict=True) if len(idx)]


def needed_pieces(runs: list[np.ndarray], missed: np.ndarray, scale: int,
                  cover_radius_px: float, join_px: float) -> list[np.ndarray]:
    """The parts of ``runs`` [lattice px] that sweep floor still ``missed`` (map mask), as
    open runs: the vertices within the coverage radius of a missed pixel, one vertex
    more at either end, and parts fewer than ``join_px`` apart along a run joined
    (driving on is cheaper than a second approach).  For a fleet whose lanes swept most
    of the band already; a closed ring needed all round comes back whole."""
    if not missed.any():
        return []
    out: list[np.ndarray] = []
    for run, idx in zip(runs, _sweeping_missed(runs, missed, scale, cover_radius_px),
                        strict=True):
        if not len(idx):
            continue
        along = np.r_[0.0, np.cumsum(np.hypot(*np.diff(run, axis=0).T))]
        parts = [[int(idx[0]), int(idx[0])]]
        for k in idx[1:]:
            if along[k] - along[parts[-1][1]] <= join_px:
                parts[-1][1] = int(k)
            else:
                parts.append([int(k), int(k)])
        closed = len(run) > 2 and bool(np.allclose(run[0], run[-1]))
        if closed and along[-1] - along[parts[-1][1]] + along[parts[0][0]] <= join_px:
            if len(parts) == 1:
                out.append(run)  # needed all round
                continue
            last, first = parts.pop(), parts.pop(0)  # across the seam: one part
            out.append(np.concatenate([run[max(last[0] - 1, 0):-1], run[:first[1] + 2]]))
        out += [run[max(a - 1, 0):b + 2] for a, b in parts]
    return [piece for piece in out if len(piece) >= 2]

