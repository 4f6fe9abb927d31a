"""Balanced connected partitions of cells among k robots: one typed verb, two methods.

``decompose(mask, starts, speeds, method)`` labels every cell of ``mask`` with the
robot that covers it, so that regions are connected and each robot's share is
proportional to its speed (all finish at about the same time).

* ``geodesic``: an additively weighted geodesic Voronoi partition.  Cell x goes to
  argmin_k d_k(x) - b_k, with d_k the shortest-path distance from robot k's cell over
  the passable cells; the biases b_k are adapted until the areas match their targets.
  Such regions are connected for any biases: with x in region k, every cell m on a
  shortest path from robot k to x has d_k(m) = d_k(x) - d(m, x) and
  d_j(m) >= d_j(x) - d(m, x), so m belongs to k too.
* ``darp``: in the manner of DARP (Kapoutsis et al. 2017): x goes to
  argmin_k m_k d_k(x), the multiplicative weights m_k follow the area errors, and in
  each iteration pieces cut off from their robot are handed to the neighbouring
  region whose robot is nearest.

Both finish with the same exact step: single boundary cells move from the region
that needs most time to an adjacent region that needs less, while the donor stays
connected (a local test on the cell's 8-ring), until the imbalance meets ``tolerance``.

The same call partitions what remains: pass the still-uncovered cells as ``mask``,
the alive robots' current cells as ``starts``, and the whole reachable floor as
``passable`` (robots may cross covered cells to reach their regions).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from enum import StrEnum

import numba
import numpy as np
from scipy import ndimage

from decomposition.cells import EIGHT, CellGraph, cell_graph
from decomposition.objectives import area_imbalance, region_cells


class Method(StrEnum):
    """How the floor is split between the robots."""

    GEODESIC = "geodesic"  # grow regions from the starts by geodesic distance, then balance
    DARP = "darp"  # DARP (Kapoutsis et al. 2017): iterate distance weights until balanced


METHODS = tuple(Method)
_RING = np.array([(0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1), (1, 0), (1, 1)])


class DecompositionError(ValueError):
    """Input that cannot be partitioned; the message says what to change."""


@dataclass
class Decomposition:
    """A partition of the cells of ``graph`` (see module docstring).

    Attributes:
        graph: the cells that were partitioned (the ``mask``).
        labels: int32 per cell, the robot (0..k-1) that covers it.
        starts: (k,) cell ids of the robots in ``graph`` (-1 where a robot stands off it).
        speeds: (k,) relative speeds.
        distances: (k, N) geodesic distance [cells] over the passable cells from each
            robot to each cell.
        method: the method name.
        runtime_s: wall time of the partition [s].
        iterations: iterations of the method before the exact step.
    """

    graph: CellGraph
    labels: np.ndarray
    starts: np.ndarray
    speeds: np.ndarray
    distances: np.ndarray
    method: str
    runtime_s: float
    iterations: int
    lattice: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.lattice = self.graph.labels_to_lattice(self.labels)

    @property
    def k(self) -> int:
        return len(self.speeds)

    @property
    def imbalance(self) -> float:
        return area_imbalance(self.labels, self.k, self.speeds)

    @property
    def cells_per_region(self) -> np.ndarray:
        return region_cells(self.labels, self.k)


def _check_inputs(mask, passable, starts, speeds):
    k = len(starts)
    if k < 1:
        raise DecompositionError("need at least one robot (k >= 1)")
    n_cells = int(mask.sum())
    if k > n_cells:
        raise DecompositionError(f"{k} robots but only {n_cells} cells to cover; use fewer robots")
    if len({tuple(s) for s in starts}) != k:
        raise DecompositionError("two robots start on the same cell; give distinct starts")
    h, w = passable.shape
    for i, (r, c) in enumerate(starts):
        if not (0 <= r < h and 0 <= c < w) or not passable[r, c]:
            raise DecompositionError(
                f"robot {i} starts at cell ({r}, {c}), outside the reachable floor")
    if speeds.shape != (k,) or not np.all(np.isfinite(speeds)) or np.any(speeds <= 0):
        raise DecompositionError(f"need {k} speeds, all > 0; got {speeds.tolist()}")


TIE_BREAK = 0.05  # cells of straight-line distance added per cell of geodesic distance


def decompose(mask: np.ndarray, starts: list[tuple[int, int]] | np.ndarray,
              speeds: list[float] | np.ndarray | None = None, method: str = Method.GEODESIC,
              passable: np.ndarray | None = None, tolerance: float = 1.01,
              max_iterations: int = 300) -> Decomposition:
    """Partition the cells of ``mask`` among robots at ``starts`` (lattice (row, col)).

    Args:
        mask: bool lattice of the cells to cover.
        starts: each robot's current cell.
        speeds: relative speeds (default all 1); region sizes follow them.
        method: ``geodesic`` or ``darp``.
        passable: bool lattice of cells robots may cross (default ``mask``); must hold
            every start and every cell of ``mask``.
        tolerance: the imbalance (see ``objectives.area_imbalance``) to reach.
        max_iterations: bound on the method's iterations.
    """
    t0 = time.perf_counter()
    if method not in METHODS:
        raise DecompositionError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    mask = np.asarray(mask, dtype=bool)
    passable = mask if passable is None else (np.asarray(passable, dtype=bool) | mask)
    starts = np.asarray(starts, dtype=np.int64).reshape(-1, 2)
    k = len(starts)
    speeds_arr = np.ones(k) if speeds is None else np.asarray(speeds, dtype=float)
    _check_inputs(mask, passable, starts, speeds_arr)

    world = cell_graph(passable)
    start_nodes = world.index[starts[:, 0], starts[:, 1]]
    dist_all = world.distances(start_nodes)
    work = world.index[mask]  # passable-graph ids of the cells to partition
    dist = dist_all[:, work]
    unreachable = ~np.isfinite(dist).any(axis=0)
    if unreachable.any():
        raise DecompositionError(
            f"{int(unreachable.sum())} cells cannot be reached from any robot; "
            "cover each separate area with a robot of its own")
    graph = cell_graph(mask)
    local_starts = graph.index[starts[:, 0], starts[:, 1]]  # -1 where a robot stands off mask
    targets = speeds_arr / speeds_arr.sum() * graph.n
    if method == Method.GEODESIC:
        # Ties (robots side by side see many cells at the same geodesic distance) are
        # broken by the straight-line distance, so that biases can split them.
        straight = np.hypot(*(graph.cells[None, :, :] - starts[:, None, :]).transpose(2, 0, 1))
        cost = dist + TIE_BREAK * straight
        labels, iterations = _geodesic(cost, targets, tolerance, max_iterations)
        neighbours = _ring_neighbours(graph)
        # The tie-break may cut a sliver off a region: hand it to the region it touches.
        labels = _reattach(graph, neighbours, labels, np.where(np.isfinite(cost), cost, np.inf))
    else:
        labels, iterations = _darp(graph, dist, targets, tolerance, max_iterations)
        neighbours = _ring_neighbours(graph)
    labels = _trade(neighbours, labels.astype(np.int64), dist, local_starts, targets,
                    tolerance, graph.n)
    return Decomposition(graph, labels.astype(np.int32), local_starts, speeds_arr, dist,
                         method, time.perf_counter() - t0, iterations)


def _geodesic(dist, targets, tolerance, max_iterations):
    """Adapt additive biases b_k until argmin_k d_k - b_k has the target areas.

    The step is the spread of the robots' distance differences (large for robots far
    apart, about a cell for robots side by side) over the iteration count, so the
    biases settle finely enough to split cells whose distances differ only by the
    tie-break; the best labels seen are kept."""
    k = dist.shape[0]
    bias = np.zeros(k)
    finite = np.where(np.isfinite(dist), dist, np.inf)
    spread = finite - np.min(finite, axis=0)
    spread = spread[np.isfinite(spread)]
    scale = max(float(np.percentile(spread, 90)) if spread.size else 1.0, 1.0)
    labels = best = np.argmin(finite, axis=0)
    best_error = np.inf
    iterations = 0
    for iterations in range(1, max_iterations + 1):
        labels = np.argmin(finite - bias[:, None], axis=0)
        counts = np.bincount(labels, minlength=k)
        error = float(np.max(counts / targets))
        if error < best_error:
            best, best_error = labels, error
        if error <= tolerance:
            break
        step = 0.5 * scale / iterations
        bias += step * (targets - counts) / targets
        bias -= bias.mean()
    return best, iterations


def _darp(graph, dist, targets, tolerance, max_iterations):
    """DARP-style: multiplicative weights on distances, cut-off pieces handed over."""
    k = dist.shape[0]
    weight = np.ones(k)
    finite = np.where(np.isfinite(dist), dist + 1.0, np.inf)  # +1: a robot's own cell
    neighbours = _ring_neighbours(graph)
    labels = np.argmin(finite, axis=0)
    iterations = 0
    for iterations in range(1, max_iterations + 1):
        labels = np.argmin(weight[:, None] * finite, axis=0)
        labels = _reattach(graph, neighbours, labels, finite * weight[:, None])
        counts = np.bincount(labels, minlength=k)
        if np.max(counts / targets) <= tolerance:
            break
        error = (counts - targets) / targets
        weight *= 1.0 + 0.3 * error / np.sqrt(iterations)
        weight /= weight.mean()
    return labels, iterations


def _reattach(graph: CellGraph, neighbours: np.ndarray, labels: np.ndarray,
              cost: np.ndarray) -> np.ndarray:
    """Hand every piece of a region that holds no cell of least cost for that region to
    the neighbouring region it touches with the least cost, until regions are whole."""
    k = cost.shape[0]
    for _ in range(4 * k):
        lattice = graph.labels_to_lattice(labels)
        moved = False
        for r in range(k):
            pieces, n = ndimage.label(lattice == r, structure=EIGHT)
            if n <= 1:
                continue
            piece = pieces[graph.cells[:, 0], graph.cells[:, 1]]
            mine = np.nonzero(labels == r)[0]
            keep = piece[mine[np.argmin(cost[r, mine])]]
            for p in range(1, n + 1):
                if p == keep:
                    continue
                members = np.nonzero(piece == p)[0]
                around = neighbours[members].ravel()
                around = around[around >= 0]
                touching = np.unique(labels[around])
                touching = touching[touching != r]
                if touching.size == 0:
                    continue
                best = touching[np.argmin([cost[t, members].min() for t in touching])]
                labels[members] = best
                moved = True
            lattice = graph.labels_to_lattice(labels)
        if not moved:
            break
    return labels


def _ring_neighbours(graph: CellGraph) -> np.ndarray:
    """(N, 8) node ids of each cell's 8-ring in the order E, NE, N, ..., SE (-1 if none)."""
    h, w = graph.mask.shape
    out = np.full((graph.n, 8), -1, dtype=np.int64)
    for d, (dr, dc) in enumerate(_RING):
        r, c = graph.cells[:, 0] + dr, graph.cells[:, 1] + dc
        ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        out[ok, d] = graph.index[r[ok], c[ok]]
    return out


@numba.njit(cache=True)
def _removable(neighbours, labels, x, region):
    """Removing x keeps its region connected: its ring cells of that region form one
    8-connected group (ring neighbours, and edge cells two apart, touch)."""
    members = np.zeros(8, dtype=np.bool_)
    count = 0
    for d in range(8):
        m = neighbours[x, d]
        if m >= 0 and labels[m] == region:
            members[d] = True
            count += 1
    if count == 0:
        return False
    group = np.full(8, -1, dtype=np.int64)
    groups = 0
    for d in range(8):
        if not members[d] or group[d] >= 0:
            continue
        groups += 1
        stack = [d]
        group[d] = groups
        while len(stack) > 0:
            u = stack.pop()
            for v in ((u + 1) % 8, (u + 7) % 8, (u + 2) % 8, (u + 6) % 8):
                if (v - u) % 2 == 0 and u % 2 == 1:
                    continue  # corner cells touch only their ring neighbours
                if members[v] and group[v] < 0:
                    group[v] = groups
                    stack.append(v)
    return groups == 1


@numba.njit(cache=True)
def _trade(neighbours, labels, dist, starts, targets, tolerance, max_moves):
    """Move single boundary cells from slow to faster adjacent regions (see docstring)."""
    k = targets.shape[0]
    n = labels.shape[0]
    counts = np.zeros(k)
    for x in range(n):
        counts[labels[x]] += 1
    is_start = np.zeros(n, dtype=np.bool_)
    for s in starts:
        if s >= 0:
            is_start[s] = True
    for _ in range(max_moves):
        ratio = counts / targets
        if ratio.max() <= tolerance:
            break
        best, best_to = -1, -1
        best_score = -np.inf
        for x in range(n):
            a = labels[x]
            if is_start[x]:
                continue
            for d in range(8):
                m = neighbours[x, d]
                if m < 0:
                    continue
                b = labels[m]
                if b == a:
                    continue
                after_a = (counts[a] - 1) / targets[a]
                after_b = (counts[b] + 1) / targets[b]
                if max(after_a, after_b) >= ratio[a]:
                    continue  # no gain for the slower of the two
                # Same pair, same gain: prefer cells that b holds on more sides (compact
                # borders, no diagonal chequerboards), then cells far from robot a.
                sides = 0
                for e in range(0, 8, 2):
                    o = neighbours[x, e]
                    if o >= 0 and labels[o] == b:
                        sides += 1
                score = ratio[a] - ratio[b] + 1e-3 * sides + 1e-7 * (dist[a, x] - dist[b, x])
                if score > best_score and _removable(neighbours, labels, x, a):
                    best, best_to, best_score = x, b, score
        if best < 0:
            break
        counts[labels[best]] -= 1
        counts[best_to] += 1
        labels[best] = best_to
    return labels
