"""Cells of a lattice mask as a graph: 8-connected, edge lengths 1 and sqrt 2 [cells]."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

EIGHT = np.ones((3, 3), dtype=bool)
_STEPS = ((0, 1, 1.0), (1, -1, np.sqrt(2.0)), (1, 0, 1.0), (1, 1, np.sqrt(2.0)))


@dataclass(frozen=True)
class CellGraph:
    """The cells of ``mask`` (row-major order) and their 8-neighbour graph.

    Attributes:
        mask: bool (rows, cols) lattice of cells.
        index: int64 (rows, cols), node id of each cell or -1.
        cells: int64 (N, 2), (row, col) of each node.
        graph: (N, N) sparse symmetric matrix of edge lengths [cells].
    """

    mask: np.ndarray
    index: np.ndarray
    cells: np.ndarray
    graph: csr_matrix

    @property
    def n(self) -> int:
        return int(self.cells.shape[0])

    def distances(self, sources: np.ndarray) -> np.ndarray:
        """(len(sources), N) geodesic distances [cells] from the given nodes."""
        return dijkstra(self.graph, directed=False, indices=np.asarray(sources))

    def labels_to_lattice(self, labels: np.ndarray) -> np.ndarray:
        """Per-node labels -> int32 (rows, cols) lattice, -1 off the mask."""
        out = np.full(self.mask.shape, -1, dtype=np.int32)
        out[self.cells[:, 0], self.cells[:, 1]] = labels
        return out


def cell_graph(mask: np.ndarray) -> CellGraph:
    """Build the 8-neighbour graph of the True cells of ``mask``."""
    mask = np.asarray(mask, dtype=bool)
    rows, cols = np.nonzero(mask)
    index = np.full(mask.shape, -1, dtype=np.int64)
    index[rows, cols] = np.arange(len(rows))
    src, dst, length = [], [], []
    h, w = mask.shape
    for dr, dc, d in _STEPS:
        nr, nc = rows + dr, cols + dc
        ok = (nr >= 0) & (nr < h) & (nc >= 0) & (nc < w)
        ok[ok] = mask[nr[ok], nc[ok]]
        src.append(index[rows[ok], cols[ok]])
        dst.append(index[nr[ok], nc[ok]])
        length.append(np.full(int(ok.sum()), d))
    s, t, d = np.concatenate(src), np.concatenate(dst), np.concatenate(length)
    n = len(rows)
    graph = csr_matrix((np.r_[d, d], (np.r_[s, t], np.r_[t, s])), shape=(n, n))
    return CellGraph(mask, index, np.column_stack([rows, cols]), graph)


def is_connected(mask: np.ndarray) -> bool:
    """True when the True cells of ``mask`` form one 8-connected piece (or none)."""
    _, n = ndimage.label(mask, structure=EIGHT)
    return n <= 1


def spread_cells(mask: np.ndarray, k: int, first: tuple[int, int]) -> np.ndarray:
    """k cells of ``mask`` spread over it: ``first``, then each next cell the farthest
    (geodesically) from those chosen so far.  (k, 2) lattice (row, col)."""
    graph = cell_graph(mask)
    chosen = [int(graph.index[first])]
    if chosen[0] < 0:
        raise ValueError(f"cell {first} is not in the mask")
    nearest = np.full(graph.n, np.inf)
    for _ in range(k - 1):
        nearest = np.minimum(nearest, graph.distances(np.array([chosen[-1]]))[0])
        nearest[~np.isfinite(nearest)] = -1.0
        chosen.append(int(np.argmax(nearest)))
    return graph.cells[chosen]
