"""The coordinator's pure core: the shared coverage map and the region assignments.

Coverage is a grow-only set: merging is a union, so duplicated, late or reordered
deltas never lose or invent coverage.  Regions come from ``decomposition.decompose``
over the cells still uncovered, among the robots still alive, from where they are; the
book re-partitions when a robot is lost and when one runs out of work while others
still have some.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from decomposition import decompose
from fleet.core.fleet_world import FleetWorld

FEW_CELLS_PER_ROBOT = 2  # this few cells left a robot: those beside a robot are its own


@dataclass
class CoverageBook:
    """Covered cells, alive robots and who covers what (cell ids of ``world.grid``)."""

    world: FleetWorld
    robots: list[str]
    method: str = "geodesic"
    covered: np.ndarray = field(init=False)
    owner: np.ndarray = field(init=False)  # robot index per cell, -1 none
    alive: set[str] = field(init=False)
    revision: int = 0

    def __post_init__(self) -> None:
        self.covered = np.zeros(self.world.n_cells, dtype=bool)
        self.blocked = np.zeros(self.world.n_cells, dtype=bool)  # under a lost robot
        self.owner = np.full(self.world.n_cells, -1, dtype=np.int64)
        self.alive = set(self.robots)
        self.bodies: dict[str, np.ndarray] = {}  # cells each lost robot's body blocks

    # -- coverage -------------------------------------------------------------------
    def merge(self, cells: list[int] | np.ndarray) -> list[int]:
        """Union in covered cells; returns the ones that were new (ids out of range dropped)."""
        ids = np.asarray(cells, dtype=np.int64)
        ids = ids[(ids >= 0) & (ids < self.world.n_cells)]
        new = ids[~self.covered[ids]]
        self.covered[new] = True
        return [int(c) for c in np.unique(new)]

    @property
    def complete(self) -> bool:
        """Every cell covered, but for those a lost robot's body blocks."""
        return bool((self.covered | self.blocked).all())

    @property
    def coverage_pct(self) -> float:
        return 100.0 * float(self.covered.mean())

    def remaining(self, robot: str) -> int:
        """Uncovered cells assigned to ``robot``."""
        k = self.robots.index(robot)
        return int(((self.owner == k) & ~self.covered & ~self.blocked).sum())

    def cells_of(self, robot: str) -> list[int]:
        k = self.robots.index(robot)
        return [int(c) for c in np.nonzero((self.owner == k) & ~self.covered & ~self.blocked)[0]]

    # -- regions --------------------------------------------------------------------
    def partition(self, positions: dict[str, int], held: frozenset[str] = frozenset()) -> None:
        """Split the uncovered cells among the alive robots at ``positions`` (cell ids);
        the cells of the ``held`` robots stay theirs, and they get no others."""
        grid = self.world.grid
        robots = [r for r in self.robots if r in self.alive and positions.get(r, -1) >= 0
                  and r not in held]
        kept = np.isin(self.owner, [self.robots.index(r) for r in held])
        self.owner[~kept] = -1
        self.revision += 1
        todo = ~self.covered & ~self.blocked & ~kept
        if not robots or not todo.any():
            return
        cells = distinct_cells([positions[r] for r in robots], self.world)
        blocks = grid.blocks[cells]
        if todo.sum() < len(robots):
            # Fewer cells than robots: each cell to its nearest robot along the moves
            # between cells.  The nearest in a straight line stood across a wall, 167 px
            # round, and waited for good behind an idle peer parked 14 px from the cell
            # (freiburg079, 3 robots from other starts: stalled, 1 cell left).
            way = self._ways_from(cells)
            for c in np.nonzero(todo)[0]:
                d = np.where(np.isfinite(way[:, c]), way[:, c],
                             np.inf if np.isfinite(way[:, c]).any()
                             else np.hypot(*(blocks - grid.blocks[c]).T))
                self.owner[c] = self.robots.index(robots[int(np.argmin(d))])
            return
        mask = np.zeros(grid.shape, dtype=bool)
        mask[grid.blocks[todo, 0], grid.blocks[todo, 1]] = True
        passable = grid.index >= 0
        passable[grid.blocks[self.blocked, 0], grid.blocks[self.blocked, 1]] = False
        passable[blocks[:, 0], blocks[:, 1]] = True
        result = decompose(mask, blocks, method=self.method, passable=passable)
        labels = result.lattice[grid.blocks[:, 0], grid.blocks[:, 1]]
        for i, robot in enumerate(robots):
            self.owner[labels == i] = self.robots.index(robot)
        if todo.sum() <= FEW_CELLS_PER_ROBOT * len(robots):
            # The last few cells beside a robot are its own: its peers may not enter a
            # robot's edge neighbours.  Balanced regions gave the four cells round an
            # idle robot to two robots waiting just outside, which held its way out
            # while it held their cells (freiburg079, 3 robots: stalled, 4 cells left).
            for robot, cell in zip(robots, cells, strict=True):
                beside = [int(c) for c in grid.neighbours[cell, ::2] if c >= 0 and todo[c]]
                self.owner[beside] = self.robots.index(robot)

    def _ways_from(self, cells: np.ndarray) -> np.ndarray:
        """Shortest ways [lattice px] from each of ``cells`` to every cell over the moves
        between cells, blocked cells left out but ``cells`` (inf: none)."""
        open_ = ~self.blocked
        open_[cells] = True  # a robot beside a body still stands where it stands
        return dijkstra(self._moves_between(open_), indices=cells)

    def _moves_between(self, open_: np.ndarray) -> csr_matrix:
        """The moves between cells [lattice px] whose two ends are ``open_`` (a mask)."""
        indptr, indices, lengths = self.world.grid.graph_csr()
        n = self.world.n_cells
        src = np.repeat(np.arange(n), np.diff(indptr))
        keep = open_[src] & open_[indices]
        return csr_matrix((lengths[keep], (src[keep], indices[keep])), shape=(n, n))

    def robot_lost(self, robot: str, positions: dict[str, int],
                   body_cells: int | list[int] = -1,
                   body_xy: tuple[float, float] | None = None) -> None:
        """Hand a lost robot's work to the survivors: re-partition what remains.

        The cells its body may stand on (``body_cells``: where it was and where it was
        heading) and their edge neighbours, whose anchors are closer than two radii,
        cannot be covered any more; nor can, when the body's position ``body_xy`` [m]
        is known, every cell whose anchor lies within two radii and a guard of it.
        """
        if robot in self.alive:
            self.alive.discard(robot)
            body = np.zeros(self.world.n_cells, dtype=bool)  # what its body blocks
            cells = [body_cells] if isinstance(body_cells, int) else list(body_cells)
            for cell in cells:
                if cell < 0:
                    continue
                zone = [cell] + [int(m) for m in self.world.grid.neighbours[cell, ::2] if m >= 0]
                self.blocked[zone] = ~self.covered[zone]
                body[zone] = True
            if body_xy is not None:
                under = self.world.cells_under_body(body_xy)
                self.blocked |= under & ~self.covered
                body |= under
            self.bodies[robot] = body
            self.blocked |= self.cut_off(positions) & ~self.covered
            self.partition(positions)

    def robot_back(self, robot: str, positions: dict[str, int]) -> bool:
        """A lost robot takes part again: its body no longer blocks anything, and what
        remains is split among the alive robots, it included.  False if it was not lost."""
        if robot in self.alive or robot not in self.bodies:
            return False
        self.alive.add(robot)
        del self.bodies[robot]
        self.blocked[:] = False
        for zone in self.bodies.values():
            self.blocked |= zone & ~self.covered
        self.blocked |= self.cut_off(positions) & ~self.covered
        self.partition(positions)
        return True

    def cut_off(self, positions: dict[str, int]) -> np.ndarray:
        """Cells no alive robot can reach without crossing a blocked cell (a lost body
        walls them off), as a bool mask."""
        starts = [positions[r] for r in self.robots
                  if r in self.alive and 0 <= positions.get(r, -1) < self.world.n_cells]
        if not starts:
            return np.zeros(self.world.n_cells, dtype=bool)
        open_ = ~self.blocked
        open_[starts] = True  # a robot beside the body still stands where it stands
        _, labels = connected_components(self._moves_between(open_), directed=False)
        return ~np.isin(labels, labels[starts]) & open_

    def rebalance_if_idle(self, positions: dict[str, int], min_cells: int = 1,
                          held: frozenset[str] = frozenset()) -> bool:
        """Re-partition when an alive robot has no work left but others have some; the
        ``held`` robots' cells are not shared (robots out of touch, sweeping them)."""
        alive = [r for r in self.robots if r in self.alive]
        idle = [r for r in alive if self.remaining(r) == 0 and r not in held]
        busy = sum(self.remaining(r) for r in alive if r not in held)
        if idle and busy >= min_cells:
            self.partition(positions, held)
            return True
        return False


def distinct_cells(cells: list[int], world: FleetWorld) -> np.ndarray:
    """Robot cells, with a robot that shares a cell moved to a free neighbouring cell."""
    out: list[int] = []
    for c in cells:
        if c in out:
            free = [n for n in world.neighbours_of(c) if n not in out]
            c = free[0] if free else next(i for i in range(world.n_cells) if i not in out)
        out.append(c)
    return np.array(out, dtype=np.int64)
