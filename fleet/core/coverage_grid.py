"""The coverage grid: cells about one coverage width wide over the reachable floor.

Cells are square blocks of ``w / resolution`` pixels laid over the bounding box of
the reachable floor.  A block is a coverage cell when it holds at least one
reachable robot centre; its *anchor* is the reachable centre nearest the block's
middle, so a cell that a wall cuts still gets a visit point, pushed as far into the
floor as the footprint allows.  This keeps the floor near walls and in narrow
places, which a grid of fully free robot-sized cells loses.

Two cells are *adjacent* (8-neighbours in the block lattice) when the robot can
move between their anchors: on a straight collision-free segment, or, for edge
neighbours, along a short path found on the pixel grid near the two blocks.  Parts
of the reachable floor that no such move joins get *bridge* edges along pixel-grid
shortest paths, so the cell graph is connected whenever the floor is.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numba
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from fleet.core.geometry import pixel_path, segment_is_clear, shortcut_polyline


class Direction(IntEnum):
    """The 8 lattice moves, counter-clockwise from east in 45 degree steps (k * pi / 4);
    the value indexes ``DIRECTIONS`` and ``CoverageGrid.neighbours``."""

    EAST = 0
    NORTH_EAST = 1
    NORTH = 2
    NORTH_WEST = 3
    WEST = 4
    SOUTH_WEST = 5
    SOUTH = 6
    SOUTH_EAST = 7


# Direction k -> (d_row, d_col) in the block lattice; image rows grow downwards.
DIRECTIONS = np.array(
    [(0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1), (1, 0), (1, 1)], dtype=np.int64
)
DIRECTION_NAMES = ("E", "NE", "N", "NW", "W", "SW", "S", "SE")


@dataclass
class CoverageGrid:
    """Coverage cells, their anchors and the moves between them.

    Attributes:
        cell_px: edge length of a cell [px].
        origin_px: (row, col) pixel coordinates of the lattice's top-left corner.
        shape: (rows, cols) of the block lattice.
        index: int32 (rows, cols), the cell id of each block or -1.
        blocks: int64 (N, 2), the lattice (row, col) of each cell.
        anchors: float64 (N, 2), the visit point of each cell in pixel units (a pixel centre).
        neighbours: int32 (N, 8), the adjacent cell in each DIRECTIONS entry or -1.
        edge_paths: polylines (pixel units, anchors included) of adjacent moves that are
            not a straight segment, keyed by (from, to) cell ids.
        bridges: (a, b, polyline) long moves that join otherwise separate cell groups.
    """

    cell_px: float
    origin_px: tuple[float, float]
    shape: tuple[int, int]
    index: np.ndarray
    blocks: np.ndarray
    anchors: np.ndarray
    neighbours: np.ndarray
    edge_paths: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)
    bridges: list[tuple[int, int, np.ndarray]] = field(default_factory=list)
    _csr: tuple[np.ndarray, np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    @property
    def n_cells(self) -> int:
        return int(self.anchors.shape[0])

    def move_polyline(self, a: int, b: int) -> np.ndarray:
        """The pixel-unit polyline of the move from cell a to cell b (adjacent or bridged)."""
        path = self.edge_paths.get((a, b))
        if path is not None:
            return path
        return np.stack([self.anchors[a], self.anchors[b]])

    def graph_csr(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(indptr, indices, lengths [px]) of all moves, for shortest-path searches."""
        if self._csr is None:
            self._csr = self._build_csr()
        return self._csr

    def _build_csr(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        has = self.neighbours >= 0
        src = np.repeat(np.arange(self.n_cells), has.sum(axis=1))
        dst = self.neighbours[has].astype(np.int64)
        length = np.hypot(*(self.anchors[dst] - self.anchors[src]).T)
        bent = {(a, b): _polyline_length(p) for (a, b), p in self.edge_paths.items()}
        if bent:
            key = dict(zip(zip(src.tolist(), dst.tolist(), strict=True), range(len(src)),
                           strict=True))
            for ab, d in bent.items():
                if ab in key:
                    length[key[ab]] = d
        extra = [(a, b, _polyline_length(p)) for a, b, p in self.bridges]
        extra += [(b, a, d) for a, b, d in extra]
        if extra:
            ea, eb, ed = (np.array(v) for v in zip(*extra, strict=True))
            src = np.concatenate([src, ea.astype(np.int64)])
            dst = np.concatenate([dst, eb.astype(np.int64)])
            length = np.concatenate([length, ed.astype(np.float64)])
        order = np.lexsort((dst, src))
        src, dst, length = src[order], dst[order], length[order]
        indptr = np.zeros(self.n_cells + 1, dtype=np.int64)
        np.add.at(indptr, src + 1, 1)
        return np.cumsum(indptr), dst, length


def _polyline_length(points: np.ndarray) -> float:
    return float(np.hypot(*np.diff(points, axis=0).T).sum())


@numba.njit(cache=True)
def _segments_clear(blocked_padded, a, b, radius_px):
    out = np.empty(a.shape[0], dtype=np.bool_)
    for k in range(a.shape[0]):
        out[k] = segment_is_clear(blocked_padded, a[k, 0], a[k, 1], b[k, 0], b[k, 1], radius_px)
    return out


def build_coverage_grid(
    reachable: np.ndarray,
    corner: tuple[float, float],
    blocked_padded: np.ndarray,
    cell_px: float,
    radius_px: float,
    shift: tuple[float, float] = (0.0, 0.0),
) -> CoverageGrid:
    """Lay coverage cells over ``reachable`` robot centres (see module docstring).

    Args:
        reachable: bool (H, W) pixel centres the robot can reach.
        corner: (row, col) [px] of the reachable floor's top-left corner, where the
            block lattice starts (before ``shift``).
        blocked_padded: non-free mask padded by one blocked pixel.
        cell_px: cell edge [px], normally coverage width / resolution.
        radius_px: robot radius [px] for move checks.
        shift: lattice offset as fractions of a cell (row, col), in [0, 1).
    """
    origin = np.array(corner, dtype=float) - np.asarray(shift, dtype=float) * cell_px
    rows, cols = np.nonzero(reachable)
    blk_r = np.floor((rows + 0.5 - origin[0]) / cell_px).astype(np.int64)
    blk_c = np.floor((cols + 0.5 - origin[1]) / cell_px).astype(np.int64)
    shape = (int(blk_r.max()) + 1, int(blk_c.max()) + 1)
    centre_r = origin[0] + (blk_r + 0.5) * cell_px
    centre_c = origin[1] + (blk_c + 0.5) * cell_px
    d2 = (rows + 0.5 - centre_r) ** 2 + (cols + 0.5 - centre_c) ** 2
    block_id = blk_r * shape[1] + blk_c
    order = np.lexsort((d2, block_id))
    first = order[np.r_[True, block_id[order][1:] != block_id[order][:-1]]]
    blocks = np.stack([blk_r[first], blk_c[first]], axis=1)
    anchors = np.stack([rows[first] + 0.5, cols[first] + 0.5], axis=1).astype(np.float64)
    # Prefer the exact block centre, so that lanes lie exactly one cell apart.
    centres = origin + (blocks + 0.5) * cell_px
    own = np.floor(centres).astype(np.int64)
    h, w = reachable.shape
    inside = (own[:, 0] < h) & (own[:, 1] < w)
    candidate = np.zeros(len(first), dtype=bool)
    candidate[inside] = reachable[own[inside, 0], own[inside, 1]]
    centred = np.nonzero(candidate)[0]
    clear = _segments_clear(blocked_padded, centres[centred], own[centred] + 0.5, radius_px)
    anchors[centred[clear]] = centres[centred[clear]]
    n = len(first)
    index = np.full(shape, -1, dtype=np.int32)
    index[blocks[:, 0], blocks[:, 1]] = np.arange(n, dtype=np.int32)

    neighbours = np.full((n, 8), -1, dtype=np.int32)
    edge_paths: dict[tuple[int, int], np.ndarray] = {}
    for k, (dr, dc) in enumerate(DIRECTIONS):
        nr, nc = blocks[:, 0] + dr, blocks[:, 1] + dc
        inside = (nr >= 0) & (nr < shape[0]) & (nc >= 0) & (nc < shape[1])
        other = np.full(n, -1, dtype=np.int64)
        other[inside] = index[nr[inside], nc[inside]]
        has = np.nonzero(other >= 0)[0]
        clear = _segments_clear(blocked_padded, anchors[has], anchors[other[has]], radius_px)
        neighbours[has[clear], k] = other[has[clear]]
        if dr != 0 and dc != 0:
            continue  # diagonal moves must be straight; edge moves may bend
        for a in has[~clear]:
            b = int(other[a])
            if (b, a) in edge_paths:
                poly = edge_paths[(b, a)][::-1]
            else:
                poly = _local_path(reachable, blocked_padded, anchors, blocks, a, b, cell_px,
                                   origin, radius_px)
            if poly is not None:
                neighbours[a, k] = b
                edge_paths[(int(a), b)] = poly

    grid = CoverageGrid(cell_px, (float(origin[0]), float(origin[1])), shape, index, blocks,
                        anchors, neighbours, edge_paths)
    _bridge_components(grid, reachable, blocked_padded, radius_px)
    return grid


def _local_path(reachable, blocked_padded, anchors, blocks, a, b, cell_px, origin, radius_px):
    """A pixel path between the anchors of two edge-adjacent cells, near those cells."""
    lo = np.minimum(blocks[a], blocks[b]) - 1
    hi = np.maximum(blocks[a], blocks[b]) + 2
    h, w = reachable.shape
    r0 = max(int(origin[0] + lo[0] * cell_px), 0)
    r1 = min(int(np.ceil(origin[0] + hi[0] * cell_px)), h)
    c0 = max(int(origin[1] + lo[1] * cell_px), 0)
    c1 = min(int(np.ceil(origin[1] + hi[1] * cell_px)), w)
    start = (int(anchors[a, 0]), int(anchors[a, 1]))
    goal = np.zeros((r1 - r0, c1 - c0), dtype=bool)
    goal[int(anchors[b, 0]) - r0, int(anchors[b, 1]) - c0] = True
    path = pixel_path(reachable[r0:r1, c0:c1], (start[0] - r0, start[1] - c0), goal)
    if path is None:
        return None
    pixels = np.array(path, dtype=np.float64) + np.array([r0 + 0.5, c0 + 0.5])
    points = np.concatenate([anchors[a][None], pixels, anchors[b][None]])
    return shortcut_polyline(blocked_padded, points, radius_px)


def _bridge_components(grid: CoverageGrid, reachable, blocked_padded, radius_px) -> None:
    """Join cell groups that no adjacent move connects with pixel-grid shortest paths."""
    while True:
        indptr, indices, _ = grid.graph_csr()
        n = grid.n_cells
        adjacency = coo_matrix(
            (np.ones(len(indices)), (np.repeat(np.arange(n), np.diff(indptr)), indices)),
            shape=(n, n),
        )
        n_comp, labels = connected_components(adjacency, directed=False)
        if n_comp <= 1:
            return
        sizes = np.bincount(labels)
        small = int(np.argmin(sizes))
        members = np.nonzero(labels == small)[0]
        goal = np.zeros_like(reachable)
        others = np.nonzero(labels != small)[0]
        goal[grid.anchors[others, 0].astype(int), grid.anchors[others, 1].astype(int)] = True
        a = int(members[0])
        path = pixel_path(reachable, (int(grid.anchors[a, 0]), int(grid.anchors[a, 1])), goal)
        if path is None:  # cannot happen for cells of one reachable component
            raise RuntimeError("coverage cells of one reachable area are not connected")
        end = path[-1]
        b = int(np.nonzero((grid.anchors[:, 0].astype(int) == end[0])
                           & (grid.anchors[:, 1].astype(int) == end[1]))[0][0])
        points = np.concatenate([grid.anchors[a][None], np.array(path, dtype=np.float64) + 0.5,
                                 grid.anchors[b][None]])
        poly = shortcut_polyline(blocked_padded, points, radius_px)
        grid.bridges.append((a, b, poly))
        grid._csr = None
        grid.edge_paths[(a, b)] = poly
        grid.edge_paths[(b, a)] = poly[::-1]
