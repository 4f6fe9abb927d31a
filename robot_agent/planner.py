"""Complete-coverage planning with the BINN landscape over a coverage grid.

The robot stands on a coverage cell, updates the activity around itself
(``robot_agent.binn``) and moves to an uncovered 8-neighbour chosen by one of three
rules:

* ``yang-luo`` (Yang & Luo 2004): argmax_j x_j + c y_j with y_j = 1 - |dpsi_j| / pi,
  the turn term favouring straight moves (it tends to spiral).
* ``heuristic`` (Lin 2019): the first uncovered neighbour in the fixed order
  left > bottom > top > right > right-bottom > right-top (then left-bottom, left-top,
  an extension so that these two never force an escape).
* ``zigzag`` (this project's default): boustrophedon lanes along a sweep axis,
  boundary first.  The score of an uncovered neighbour j is

      s_j = p(k) + x_j + b * n_j + q * [j has no other uncovered neighbour]

  with p(k) the preference of the move direction k (continue the lane > shift to the
  next lane in the current shift direction > reverse the lane > shift back >
  diagonal), the BINN activity x_j as tie-breaker, n_j the number of j's edge sides
  that are wall, covered or a peer (the frontier: cells there are taken before they
  become isolated islands that need an escape later), q a bonus for a cell that
  would otherwise be stranded, and a penalty for a cell whose entry would cut the
  uncovered area in two.  A shift at the end of a lane reverses the lane
  direction, which makes the zig-zag.  Weights: ``ZigzagWeights``.

Deadlock (no uncovered neighbour): the BINN landscape is the log-domain image of the
geodesic distance to the uncovered cells, but it underflows far from them, so the
robot escapes along a shortest collision-free path (Dijkstra on the cell graph) to
the nearest uncovered reachable cell.  A run therefore ends exactly when every
reachable cell is covered.  Peer robots enter as inhibitory input (-E) at their
cells, which are neither entered nor crossed.
"""

from __future__ import annotations

import heapq
import itertools
import time
from collections.abc import Iterable
from dataclasses import dataclass, field

import numba
import numpy as np

from fleet.core.choices import Rule
from fleet.core.coverage_grid import CoverageGrid, Direction
from fleet.core.geometry import shortcut_polyline
from robot_agent.binn import BinnParams, activity_step, external_input, local_step_inplace

RULES = tuple(Rule)
DIRECTION_ANGLES = np.arange(8) * (np.pi / 4)  # Direction k at k * pi / 4 (rows grow down)
D = Direction
LIN_2019_ORDER = (D.WEST, D.SOUTH, D.NORTH, D.EAST, D.SOUTH_EAST, D.NORTH_EAST, D.SOUTH_WEST,
                  D.NORTH_WEST)



@dataclass(frozen=True)
class ZigzagWeights:
    """Scores of the ``zigzag`` rule; the BINN activity x_j (< 1) breaks ties.

    Attributes:
        lane_continue: move on along the current lane.
        lane_shift: step to the next lane in the current shift direction.
        lane_reverse: move along the lane axis against the lane direction.
        lane_shift_back: step to the next lane against the shift direction.
        diagonal: any diagonal move.
        boundary: per side of the candidate (E, N, W, S; not the robot's own cell) that
            is wall, covered or a peer: keeps the sweep on the frontier of uncovered cells.
        stranded: bonus for a candidate with no other uncovered neighbour, which would
            otherwise be left for a later escape.
        split: penalty per extra run of uncovered cells around a candidate (entering a
            cell that has two separate uncovered sides cuts the uncovered area).
    """

    lane_continue: float = 4.0
    lane_shift: float = 3.0
    lane_reverse: float = 2.0
    lane_shift_back: float = 1.5
    diagonal: float = -2.0
    boundary: float = 3.0
    stranded: float = 4.0
    split: float = 1.0

    def as_array(self, c: float) -> np.ndarray:
        """[c, lane_continue, ..., split] for the compiled rules."""
        return np.array([c, self.lane_continue, self.lane_shift, self.lane_reverse,
                         self.lane_shift_back, self.diagonal, self.boundary, self.stranded,
                         self.split])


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
    lane_dir: int = Direction.EAST
    shift_dir: int = Direction.NORTH


@dataclass
class CoveragePlan:
    """A coverage plan: the cells visited in order (start first) and how it was made.

    ``escape_spans`` holds (i, j) index pairs into ``cells``: cells[i..j] is a deadlock
    escape from cells[i] to the uncovered cells[j] over covered cells.
    """

    cells: list[int]
    rule: Rule
    planning_s: float
    covered: np.ndarray = field(repr=False)
    escape_spans: list[tuple[int, int]] = field(default_factory=list)

    @property
    def escapes(self) -> int:
        return len(self.escape_spans)


def sweep_axis(grid: CoverageGrid) -> Direction:
    """Lane direction (EAST for rows, SOUTH for columns) that needs fewer lanes."""
    occupied = grid.index >= 0
    row_runs = int((occupied[:, 1:] & ~occupied[:, :-1]).sum() + occupied[:, 0].sum())
    col_runs = int((occupied[1:, :] & ~occupied[:-1, :]).sum() + occupied[0, :].sum())
    return Direction.EAST if row_runs <= col_runs else Direction.SOUTH


def new_state(grid: CoverageGrid, start_cell: int, params: BinnParams,
              covered: np.ndarray | None = None,
              lane_axis: Direction | None = None) -> PlannerState:
    """Planner state at ``start_cell`` (marked covered) with a settled landscape.

    ``lane_axis`` (EAST: lanes along rows, SOUTH: along columns) defaults to ``sweep_axis``.
    """
    covered = np.zeros(grid.n_cells, dtype=bool) if covered is None else covered.copy()
    covered[start_cell] = True
    lane = sweep_axis(grid) if lane_axis is None else lane_axis
    state = PlannerState(
        cell=start_cell,
        covered=covered,
        activity=np.zeros(grid.shape),
        lane_dir=lane,
        shift_dir=Direction.NORTH if lane == Direction.EAST else Direction.EAST,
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


RULE_IDS = {Rule.ZIGZAG: 0, Rule.YANG_LUO: 1, Rule.HEURISTIC: 2}  # the numba kernels' ids
_ZIGZAG, _YANG_LUO, _HEURISTIC = 0, 1, 2
_LIN_ORDER = np.array(LIN_2019_ORDER, dtype=np.int64)
_ALL_DIRS = np.arange(8, dtype=np.int64)


@numba.njit(cache=True)
def _turn_term(heading, k):
    """y_j = 1 - |dpsi_j| / pi for a move in direction k after a move in ``heading``."""
    if heading < 0:
        return 1.0
    d = abs(k - heading) % 8
    return 1.0 - min(d, 8 - d) / 4.0


@numba.njit(cache=True)
def _zigzag_preference(lane, shift, k, weights):
    if k == lane:
        return weights[1]
    if k == shift:
        return weights[2]
    if k == (lane + 4) % 8:
        return weights[3]
    if k == (shift + 4) % 8:
        return weights[4]
    return weights[5]


@numba.njit(cache=True)
def _uncovered_around(neighbours, covered, blocked, j, own, dirs):
    """Uncovered, unblocked neighbours of cell j in ``dirs``, other than cell ``own``."""
    count = 0
    for d in dirs:
        m = neighbours[j, d]
        if m >= 0 and m != own and not covered[m] and not blocked[m]:
            count += 1
    return count


@numba.njit(cache=True)
def _boundary_count(neighbours, covered, blocked, j, own):
    """Edge sides (E, N, W, S) of cell j that are wall, covered or a peer; the robot's own
    cell is not counted, so every candidate is judged by the frontier it would follow."""
    count = 0
    for d in range(0, 8, 2):
        m = neighbours[j, d]
        if m == own:
            continue
        if m < 0 or covered[m] or blocked[m]:
            count += 1
    return count


@numba.njit(cache=True)
def _uncovered_arcs(neighbours, covered, blocked, j, own):
    """Separate runs of uncovered cells around cell j (its 8-ring, own cell excluded).

    Two or more runs mean that entering j cuts the uncovered area locally."""
    arcs = 0
    last = neighbours[j, 7]
    prev = last >= 0 and last != own and not covered[last] and not blocked[last]
    for d in range(8):
        m = neighbours[j, d]
        cur = m >= 0 and m != own and not covered[m] and not blocked[m]
        if cur and not prev:
            arcs += 1
        prev = cur
    return arcs


@numba.njit(cache=True)
def _choose(neighbours, blocks, activity, covered, blocked, memory, rule, weights):
    cell, heading, lane, shift = memory[0], memory[1], memory[2], memory[3]
    best = -1
    best_score = -np.inf
    for rank in range(8):
        k = _LIN_ORDER[rank] if rule == _HEURISTIC else rank
        j = neighbours[cell, k]
        if j < 0 or covered[j] or blocked[j]:
            continue
        if rule == _HEURISTIC:
            return j  # the first uncovered neighbour in Lin's order
        x_j = activity[blocks[j, 0], blocks[j, 1]]
        if rule == _YANG_LUO:
            score = x_j + weights[0] * _turn_term(heading, k)
        else:
            score = _zigzag_preference(lane, shift, k, weights) + x_j
            score += weights[6] * _boundary_count(neighbours, covered, blocked, j, cell)
            if _uncovered_around(neighbours, covered, blocked, j, cell, _ALL_DIRS) == 0:
                score += weights[7]
            arcs = _uncovered_arcs(neighbours, covered, blocked, j, cell)
            if arcs > 1:
                score -= weights[8] * (arcs - 1)
        if score > best_score:
            best = j
            best_score = score
    return best


@numba.njit(cache=True)
def _direction(blocks, a, b):
    """Direction index of the lattice step a -> b (nearest of the 8 for longer moves)."""
    angle = np.arctan2(-(blocks[b, 0] - blocks[a, 0]), blocks[b, 1] - blocks[a, 1])
    return int(np.rint(angle / (np.pi / 4))) % 8


@numba.njit(cache=True)
def _advance(blocks, activity, inputs, covered, memory, nxt, A, B, D, mu, dt, window):
    k = _direction(blocks, memory[0], nxt)
    lane, shift = memory[2], memory[3]
    if k == lane or k == (lane + 4) % 8:
        memory[2] = k
    elif k == shift or k == (shift + 4) % 8:
        previous = memory[1]
        memory[3] = k
        if previous == lane or previous == (lane + 4) % 8:
            memory[2] = (lane + 4) % 8  # a shift at a lane's end reverses it: the zig-zag
    memory[1] = k
    memory[0] = nxt
    r, c = blocks[nxt, 0], blocks[nxt, 1]
    if not covered[nxt]:
        covered[nxt] = True
        inputs[r, c] = 0.0
    local_step_inplace(activity, inputs, r, c, window, A, B, D, mu, dt)


@numba.njit(cache=True)
def _nearest_target(indptr, indices, lengths, source, wanted, passable):
    """Dijkstra from ``source`` until the first ``wanted`` cell: (target or -1, parents)."""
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


@numba.njit(cache=True)
def _escape(indptr, indices, lengths, covered, blocked, source):
    """Cells of a shortest path to the nearest uncovered cell, source excluded."""
    wanted = ~covered & ~blocked
    target, parent = _nearest_target(indptr, indices, lengths, source, wanted, ~blocked)
    if target < 0:
        return np.zeros(0, dtype=np.int64)
    rev = [target]
    while rev[-1] != source:
        rev.append(parent[rev[-1]])
    out = np.empty(len(rev) - 1, dtype=np.int64)
    for i in range(len(rev) - 1):
        out[i] = rev[len(rev) - 2 - i]
    return out


@numba.njit(cache=True)
def _plan_loop(neighbours, blocks, activity, inputs, covered, blocked, memory, rule, weights,
               A, B, D, mu, dt, window, indptr, indices, lengths):
    cells = [memory[0]]
    span_from = [0]
    span_to = [0]
    while True:
        nxt = _choose(neighbours, blocks, activity, covered, blocked, memory, rule, weights)
        if nxt >= 0:
            _advance(blocks, activity, inputs, covered, memory, nxt, A, B, D, mu, dt, window)
            cells.append(nxt)
            continue
        path = _escape(indptr, indices, lengths, covered, blocked, memory[0])
        if path.shape[0] == 0:
            break
        span_from.append(len(cells) - 1)
        span_to.append(len(cells) - 1 + path.shape[0])
        for cell in path:
            _advance(blocks, activity, inputs, covered, memory, cell, A, B, D, mu, dt, window)
            cells.append(cell)
    return np.array(cells), np.array(span_from[1:]), np.array(span_to[1:])


def _peer_mask(grid: CoverageGrid, peer_cells: Iterable[int]) -> np.ndarray:
    blocked = np.zeros(grid.n_cells, dtype=bool)
    blocked[list(peer_cells)] = True
    return blocked


def _memory(state: PlannerState) -> np.ndarray:
    return np.array([state.cell, state.heading, state.lane_dir, state.shift_dir],
                    dtype=np.int64)


def _store(state: PlannerState, memory: np.ndarray) -> None:
    state.cell, state.heading, state.lane_dir, state.shift_dir = (int(v) for v in memory)


def choose_next(grid: CoverageGrid, state: PlannerState, rule: Rule, params: BinnParams,
                peer_cells: Iterable[int] = (), weights: ZigzagWeights | None = None) -> int:
    """The neighbour cell to enter next by ``rule``, or -1 when no neighbour is uncovered."""
    weights = ZigzagWeights() if weights is None else weights
    return int(_choose(grid.neighbours, grid.blocks, state.activity, state.covered,
                       _peer_mask(grid, peer_cells), _memory(state), RULE_IDS[rule],
                       weights.as_array(params.c)))


def advance(grid: CoverageGrid, state: PlannerState, nxt: int, params: BinnParams,
            inputs: np.ndarray) -> None:
    """Move to ``nxt``, mark it covered, update zig-zag memory and the local landscape."""
    memory = _memory(state)
    _advance(grid.blocks, state.activity, inputs, state.covered, memory, nxt, params.A,
             params.B, params.D, params.mu, params.dt, params.window)
    _store(state, memory)


def escape_path(grid: CoverageGrid, csr: tuple[np.ndarray, np.ndarray, np.ndarray],
                state: PlannerState, peer_cells: Iterable[int] = ()) -> list[int]:
    """Cells of a shortest path to the nearest uncovered cell (excluding the start), or []."""
    path = _escape(*csr, state.covered, _peer_mask(grid, peer_cells), np.int64(state.cell))
    return [int(v) for v in path]


def plan_coverage(grid: CoverageGrid, start_cell: int, rule: Rule = Rule.ZIGZAG,
                  params: BinnParams | None = None, peer_cells: Iterable[int] = (),
                  lane_axis: Direction | None = None,
                  weights: ZigzagWeights | None = None,
                  covered: np.ndarray | None = None) -> CoveragePlan:
    """Plan until every reachable cell is covered (or only peer-blocked cells remain);
    ``covered`` marks cells that need no visit (swept otherwise)."""
    weights = ZigzagWeights() if weights is None else weights
    if rule not in RULES:
        raise ValueError(f"unknown rule {rule!r}; choose one of {', '.join(RULES)}")
    params = BinnParams() if params is None else params
    t0 = time.perf_counter()
    peers = list(peer_cells)
    state = new_state(grid, start_cell, params, covered, lane_axis=lane_axis)
    inputs = lattice_inputs(grid, state.covered, peers, params)
    memory = _memory(state)
    cells, span_from, span_to = _plan_loop(
        grid.neighbours, grid.blocks, state.activity, inputs, state.covered,
        _peer_mask(grid, peers), memory, RULE_IDS[rule], weights.as_array(params.c),
        params.A, params.B,
        params.D, params.mu, params.dt, params.window, *grid.graph_csr())
    _store(state, memory)
    spans = [(int(a), int(b)) for a, b in zip(span_from, span_to, strict=True)]
    return CoveragePlan([int(v) for v in cells], rule, time.perf_counter() - t0,
                        state.covered, spans)


def plan_polyline(grid: CoverageGrid, plan: CoveragePlan,
                  blocked_padded: np.ndarray | None = None, radius_px: float = 0.0) -> np.ndarray:
    """The plan as one (M, 2) polyline in pixel units through the moves' points.

    With ``blocked_padded`` the escapes are string-pulled: they cross only covered
    cells, so they may leave the anchors wherever the straight line is collision-free.
    """
    cells = np.asarray(plan.cells)
    pieces: list[np.ndarray] = []
    # Escape spans to string-pull, and bent moves to splice in, by start index.
    pulls = {i: j for i, j in plan.escape_spans} if blocked_padded is not None else {}
    bent = {i for i, (a, b) in enumerate(itertools.pairwise(cells))
            if (int(a), int(b)) in grid.edge_paths}
    special = sorted(set(pulls) | bent)
    done = 0  # cells[:done + 1] are in the polyline
    pieces.append(grid.anchors[cells[:1]])
    for i in special:
        if i < done:
            continue
        pieces.append(grid.anchors[cells[done + 1:i + 1]])
        j = pulls.get(i, i + 1)
        moves = [grid.move_polyline(int(a), int(b))[1:]
                 for a, b in zip(cells[i:j], cells[i + 1:j + 1], strict=True)]
        if j > i + 1:
            points = np.concatenate([grid.anchors[cells[i]][None, :], *moves])
            moves = [shortcut_polyline(blocked_padded, points, radius_px)[1:]]
        pieces.extend(moves)
        done = j
    pieces.append(grid.anchors[cells[done + 1:]])
    return np.concatenate(pieces)
