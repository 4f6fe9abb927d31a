"""Objectives of a partition, kept apart from the methods that make one.

``labels`` is one int per node of a ``CellGraph`` (region 0..k-1, -1 for none).
"""

from __future__ import annotations

import numpy as np

from decomposition.cells import CellGraph, is_connected


def region_cells(labels: np.ndarray, k: int) -> np.ndarray:
    """Number of cells in each of the k regions."""
    return np.bincount(labels[labels >= 0], minlength=k)[:k]


def area_imbalance(labels: np.ndarray, k: int, speeds: np.ndarray | None = None) -> float:
    """Largest speed-weighted region over the mean: max_k (n_k / s_k) / (sum n / sum s).

    1.0 is perfect balance: every robot needs the same time for its region.
    """
    s = np.ones(k) if speeds is None else np.asarray(speeds, dtype=float)
    n = region_cells(labels, k).astype(float)
    return float(np.max(n / s) / (n.sum() / s.sum()))


def regions_connected(graph: CellGraph, labels: np.ndarray, k: int) -> list[bool]:
    """Per region: is it one 8-connected piece of the lattice?"""
    lattice = graph.labels_to_lattice(labels)
    return [is_connected(lattice == r) for r in range(k)]


def boundary_length(graph: CellGraph, labels: np.ndarray, cell_size_m: float = 1.0) -> float:
    """Length [m] of the borders between regions (edge-adjacent cell pairs, unlike labels)."""
    lattice = graph.labels_to_lattice(labels)
    horiz = (lattice[:, 1:] >= 0) & (lattice[:, :-1] >= 0) & (lattice[:, 1:] != lattice[:, :-1])
    vert = (lattice[1:, :] >= 0) & (lattice[:-1, :] >= 0) & (lattice[1:, :] != lattice[:-1, :])
    return float(horiz.sum() + vert.sum()) * cell_size_m


def start_distances(distances: np.ndarray, labels: np.ndarray,
                    cell_size_m: float = 1.0) -> np.ndarray:
    """Per robot: distance [m] from its cell to the nearest cell of its region.

    ``distances`` (k, N) holds each robot's geodesic distance [cells] to every cell
    (``Decomposition.distances``); 0 when the robot stands in its region.
    """
    k = distances.shape[0]
    out = np.full(k, np.inf)
    for r in range(k):
        mine = labels == r
        if mine.any():
            out[r] = float(distances[r, mine].min()) * cell_size_m
    return out
