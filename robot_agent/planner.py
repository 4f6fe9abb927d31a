"""Complete-coverage planning with the BINN landscape over a coverage grid.

The robot stands on a coverage cell, updates the activity around itself
(``robot_agent.binn``) and moves to an uncovered 8-neighbour chosen by one of three
rules:

* ``yang-luo`` (Yang & Luo 2004): argmax_j x_j + c y_j with y_j = 1 - |dpsi_j| / pi,
  the turn term favouring straight moves (it tends to spiral).
* ``heuristic`` (Lin 2019): the first uncovered neighbour in the fixed order
  left > bottom > top > right > right-bottom > right-top (then left-bottom, left-top,
  an extension so that these two never force an escape).
* ``zigzag`` (this project's default): boustrophedon lanes along a sweep axis.  The
  score of a neighbour is a direction preference (continue the lane > shift to the
  next lane in the current shift direction > reverse the lane > shift back >
  diagonal) plus the BINN activity x_j as tie-breaker, plus a large bonus for a
  neighbour that would otherwise be stranded (no other uncovered neighbour), a
  boundary-first choice that avoids later escapes to single cells.  After a lane
  shift the lane direction reverses, which makes the zig-zag.

Deadlock (no uncovered neighbour): the BINN landscape is the log-domain image of the
geodesic distance to the uncovered cells, but it underflows far from them, so the
robot escapes along a shortest collision-free path (Dijkstra on the cell graph) to
the nearest uncovered reachable cell.  A run therefore ends exactly when every
reachable cell is covered.  Peer robots enter as inhibitory input (-E) at their
cells, which are neither entered nor crossed.
"""

from __future__ import annotations

import heapq
import time
from collections.abc import Iterable
from dataclasses import dataclass, field

import numba
import numpy as np

from fleet.coverage_grid import CoverageGrid
from fleet.geometry import shortcut_polyline
from robot_agent.binn import BinnParams, activity_step, external_input, local_activity_step

RULES = ("zigzag", "yang-luo", "heuristic")
DIRECTION_ANGLES = np.arange(8) * (np.pi / 4)  # E=0, NE=pi/4, N=pi/2, ... (rows grow down)
E, NE, N, NW, W, SW, S, SE = range(8)
LIN_2019_ORDER = (W, S, N, E, SE, NE, SW, NW)

# zigzag direction preferences (see module docstring); activity x_j < 1 breaks ties.
LANE_CONTINUE = 4.0
LANE_SHIFT = 3.0
LANE_REVERSE = 2.0
LANE_SHIFT_BACK = 1.5
DIAGONAL = 1.0
STRANDED_BONUS = 4.0
BOUNDARY_WEIGHT = 3.0
BOUNDARY_DIRS = (E, N, W, S)


@dataclass
class PlannerState:
    """What one robot's planner knows between steps.

    Attributes:
        cell: current cell id.
        covered: bool (N,), cells covered so far (by anyone).
        activity: float (rows, cols) BINN activity over the block lattice.
        heading: direction index of the last move, or -1 before the first.
        lane_dir: direction index of the current zig-zag lane.
        shift_dir: direction index in which zig-zag lanes advance.
    """

    cell: int
    covered: np.ndarray
    activity: np.ndarray
    heading: int = -1
    lane_dir: int = E
    shift_dir: int = N


@dataclass
class CoveragePlan:
    """A coverage plan: the cells visited in order (start first) and how it was made.

    ``escape_spans`` holds (i, j) index pairs into ``cells``: cells[i..j] is a deadlock
    escape from cells[i] to the uncovered cells[j] over covered cells.
    """

    cells: list[int]
    rule: str
    planning_s: float
    covered: np.ndarray = field(repr=False)
    escape_spans: list[tuple[int, int]] = field(default_factory=list)

    @property
    def escapes(self) -> int:
        return len(self.escape_spans)


def sweep_axis(grid: CoverageGrid) -> int:
    """Lane direction (E for rows, S for columns) that needs fewer lanes over the cells."""
    occupied = grid.index >= 0
    row_runs = int((occupied[:, 1:] & ~occupied[:, :-1]).sum() + occupied[:, 0].sum())
    col_runs = int((occupied[1:, :] & ~occupied[:-1, :]).sum() + occupied[0, :].sum())
    return E if row_runs <= col_runs else S


def new_state(grid: CoverageGrid, start_cell: int, params: BinnParams,
              covered: np.ndarray | None = None, lane_axis: int | None = None) -> PlannerState:
    """Planner state at ``start_cell`` (marked covered) with a settled landscape.

    ``lane_axis`` (E for lanes along rows, S along columns) defaults to ``sweep_axis``.
    """
    covered = np.zeros(grid.n_cells, dtype=bool) if covered is None else covered.copy()
    covered[start_cell] = True
    lane = sweep_axis(grid) if lane_axis is None else lane_axis
    state = PlannerState(
        cell=start_cell,
        covered=covered,
        activity=np.zeros(grid.shape),
        lane_dir=lane,
        shift_dir=N if lane == E else E,
    )
    inputs = lattice_inputs(grid, covered, (), params)
    for _ in range(3):
        state.activity = activity_step(state.activity, inputs, params)
    return state


def lattice_inputs(grid: CoverageGrid, covered: np.ndarray, peers: Iterable[int],
                   params: BinnParams) -> np.ndarray:
    """External input over the lattice: +E uncovered, 0 covered, -E obstacle or peer."""
    blocked = grid.index < 0
    covered_lattice = np.zeros(grid.shape, dtype=bool)
    covered_lattice[grid.blocks[:, 0], grid.blocks[:, 1]] = covered
    for p in peers:
        blocked[grid.blocks[p, 0], grid.blocks[p, 1]] = True
    return external_input(blocked, covered_lattice, params.E)


def _turn_term(heading: int, k: int) -> float:
    """y_j = 1 - |dpsi_j| / pi for a move in direction k after a move in ``heading``."""
    if heading < 0:
        return 1.0
    d = abs(k - heading) % 8
    return 1.0 - min(d, 8 - d) / 4.0


def _zigzag_preference(state: PlannerState, k: int) -> float:
    lane, shift = state.lane_dir, state.shift_dir
    if k == lane:
        return LANE_CONTINUE
    if k == shift:
        return LANE_SHIFT
    if k == (lane + 4) % 8:
        return LANE_REVERSE
    if k == (shift + 4) % 8:
        return LANE_SHIFT_BACK
    return DIAGONAL


def choose_next(grid: CoverageGrid, state: PlannerState, rule: str, params: BinnParams,
                peer_cells: frozenset[int] = frozenset()) -> int:
    """The neighbour cell to enter next by ``rule``, or -1 when no neighbour is uncovered."""
    best, best_score = -1, -np.inf
    order = LIN_2019_ORDER if rule == "heuristic" else range(8)
    for k in order:
        j = int(grid.neighbours[state.cell, k])
        if j < 0 or state.covered[j] or j in peer_cells:
            continue
        br, bc = grid.blocks[j]
        x_j = float(state.activity[br, bc])
        if rule == "heuristic":
            return j  # the first uncovered neighbour in Lin's order
        if rule == "yang-luo":
            score = x_j + params.c * _turn_term(state.heading, k)
        else:
            free_around = _uncovered_neighbours(grid, state, j, peer_cells, BOUNDARY_DIRS)
            score = _zigzag_preference(state, k) + x_j
            score += BOUNDARY_WEIGHT * (len(BOUNDARY_DIRS) - free_around)
            if _uncovered_neighbours(grid, state, j, peer_cells, range(8)) == 0:
                score += STRANDED_BONUS
        if score > best_score:
            best, best_score = j, score
    return best


def _uncovered_neighbours(grid: CoverageGrid, state: PlannerState, j: int,
                          peer_cells: frozenset[int], dirs: Iterable[int]) -> int:
    """Uncovered neighbours of cell j in ``dirs``, other than the robot's own cell."""
    count = 0
    for d in dirs:
        m = grid.neighbours[j, d]
        if m >= 0 and m != state.cell and not state.covered[m] and m not in peer_cells:
            count += 1
    return count


def move_direction(grid: CoverageGrid, a: int, b: int) -> int:
    """Direction index of the lattice step a -> b (nearest of the 8 for longer moves)."""
    d = grid.blocks[b] - grid.blocks[a]
    angle = np.arctan2(-d[0], d[1])
    return int(np.rint(angle / (np.pi / 4))) % 8


def advance(grid: CoverageGrid, state: PlannerState, nxt: int, params: BinnParams,
            inputs: np.ndarray) -> None:
    """Move to ``nxt``, mark it covered, update zig-zag memory and the local landscape."""
    k = move_direction(grid, state.cell, nxt)
    lane_axis = {state.lane_dir, (state.lane_dir + 4) % 8}
    shift_axis = {state.shift_dir, (state.shift_dir + 4) % 8}
    if k in lane_axis:
        state.lane_dir = k
    elif k in shift_axis:
        state.shift_dir = k
        state.lane_dir = (state.lane_dir + 4) % 8
    state.heading = k
    state.cell = nxt
    if not state.covered[nxt]:
        state.covered[nxt] = True
        br, bc = grid.blocks[nxt]
        inputs[br, bc] = 0.0
    local_activity_step(state.activity, inputs, params, tuple(grid.blocks[nxt]))


@numba.njit(cache=True)
def _nearest_target(indptr, indices, lengths, source, wanted, passable):
    n = indptr.shape[0] - 1
    dist = np.full(n, np.inf)
    parent = np.full(n, -1, dtype=np.int64)
    dist[source] = 0.0
    heap = [(0.0, source)]
    while len(heap) > 0:
        d, u = heapq.heappop(heap)
        if d > dist[u]:
            continue
        if wanted[u] and u != source:
            return u, parent
        for e in range(indptr[u], indptr[u + 1]):
            v = indices[e]
            if not passable[v]:
                continue
            nd = d + lengths[e]
            if nd < dist[v]:
                dist[v] = nd
                parent[v] = u
                heapq.heappush(heap, (nd, v))
    return -1, parent


def escape_path(grid: CoverageGrid, csr: tuple[np.ndarray, np.ndarray, np.ndarray],
                state: PlannerState, peer_cells: frozenset[int] = frozenset()) -> list[int]:
    """Cells of a shortest path to the nearest uncovered cell (excluding the start), or []."""
    passable = np.ones(grid.n_cells, dtype=bool)
    for p in peer_cells:
        passable[p] = False
    wanted = ~state.covered & passable
    if not wanted.any():
        return []
    target, parent = _nearest_target(*csr, np.int64(state.cell), wanted, passable)
    if target < 0:
        return []
    path = [int(target)]
    while path[-1] != state.cell:
        path.append(int(parent[path[-1]]))
    return path[::-1][1:]


def plan_coverage(grid: CoverageGrid, start_cell: int, rule: str = "zigzag",
                  params: BinnParams | None = None, peer_cells: Iterable[int] = (),
                  lane_axis: int | None = None) -> CoveragePlan:
    """Plan until every reachable cell is covered (or only peer-blocked cells remain)."""
    if rule not in RULES:
        raise ValueError(f"unknown rule {rule!r}; choose one of {', '.join(RULES)}")
    params = BinnParams() if params is None else params
    t0 = time.perf_counter()
    peers = frozenset(int(p) for p in peer_cells)
    state = new_state(grid, start_cell, params, lane_axis=lane_axis)
    inputs = lattice_inputs(grid, state.covered, peers, params)
    csr = grid.graph_csr()
    cells = [start_cell]
    spans: list[tuple[int, int]] = []
    while True:
        nxt = choose_next(grid, state, rule, params, peers)
        if nxt >= 0:
            advance(grid, state, nxt, params, inputs)
            cells.append(nxt)
            continue
        path = escape_path(grid, csr, state, peers)
        if not path:
            break
        spans.append((len(cells) - 1, len(cells) - 1 + len(path)))
        for cell in path:
            advance(grid, state, cell, params, inputs)
            cells.append(cell)
    return CoveragePlan(cells, rule, time.perf_counter() - t0, state.covered, spans)



def plan_polyline(grid: CoverageGrid, plan: CoveragePlan,
                  blocked_padded: np.ndarray | None = None, radius_px: float = 0.0) -> np.ndarray:
    """The plan as one (M, 2) polyline in pixel units through the moves' points.

    With ``blocked_padded`` the escapes are string-pulled: they cross only covered
    cells, so they may leave the anchors wherever the straight line is collision-free.
    """
    cells = plan.cells
    starts = {i: j for i, j in plan.escape_spans} if blocked_padded is not None else {}
    parts = [grid.anchors[cells[0]][None, :]]
    i = 0
    while i < len(cells) - 1:
        j = starts.get(i, i + 1)
        moves = [grid.move_polyline(a, b)[1:] for a, b in zip(cells[i:j], cells[i + 1:j + 1],
                                                               strict=True)]
        if j > i + 1:
            points = np.concatenate([grid.anchors[cells[i]][None, :], *moves])
            moves = [shortcut_polyline(blocked_padded, points, radius_px)[1:]]
        parts.extend(moves)
        i = j
    return np.concatenate(parts)
