"""The fleet in one process: simulator, coordinator book and agent brains in lockstep.

This is the reference loop of the fleet runtime (the distributed version runs the
same calls in separate processes over the bus): per tick every alive agent turns its
robot's state into a command and coverage, the book merges the coverage, the peers
see each other's cells and intents, and the simulator steps.  A robot that dies hands
its uncovered cells to the survivors; one that runs out of work while others still
have some gets part of it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from decomposition import DecompositionError, decompose
from fleet.coverage_book import CoverageBook, distinct_cells
from fleet.fleet_world import FleetWorld
from fleet.footprint import coverage_radius_px
from fleet.metrics import sweep_into
from fleet.simulator import Simulator
from robot_agent.brain import AgentBrain
from robot_agent.completion import choose_visit_points, completion_candidates

REBALANCE_COOLDOWN_S = 5.0  # sim seconds between two re-partitions for idle robots
# Floor completion after the sweep costs a stop and two turns per point: hand out only
# points that sweep at least this share of a cell.
FLEET_MIN_GAIN_CELLS = 0.1


@dataclass
class FleetResult:
    """Trajectories (t, x, y, theta) per robot [s, m, rad], and how the run went."""

    trajectories: dict[str, np.ndarray]
    completed: bool
    makespan_s: float
    wall_s: float
    coverage_pct: float
    collisions: int
    repartitions: int
    events: list[str] = field(default_factory=list)


def completion_points(world: FleetWorld, rows: dict[str, list], book: CoverageBook
                      ) -> dict[str, np.ndarray]:
    """Floor the fleet's paths missed, as visit points per alive robot (balanced, see
    ``share_points``): rows (x [m], y [m], origin row, origin col [lattice px]), see
    ``AgentBrain.visit``."""
    fl = world.floor
    cover_px = coverage_radius_px(fl.robot.width_m, fl.occ.resolution_m)
    swept = np.zeros(fl.occ.shape, dtype=bool)
    for traj in rows.values():
        if len(traj) < 2:
            continue
        xy = np.array(traj)[:, 1:3]
        r, c = fl.occ.world_to_pixel(xy[:, 0], xy[:, 1])
        sweep_into(swept, np.column_stack([r, c]), cover_px)
    missed = world.measured_floor & ~swept
    candidates, origins = completion_candidates(fl.reachable, fl.blocked_padded,
                                                fl.clear_radius_px)
    chosen = choose_visit_points(missed, candidates / fl.scale, cover_px,
                                 FLEET_MIN_GAIN_CELLS * (fl.cell_px / fl.scale) ** 2)
    alive = [r for r in book.robots if r in book.alive and rows[r]]
    if not alive:
        return {}
    points = []
    for row, col, _, index in chosen:
        x, y = fl.lattice.pixel_to_world(np.array(row * fl.scale), np.array(col * fl.scale))
        origin = origins[int(index)]
        points.append(np.array([float(x), float(y), origin[0], origin[1]]))
    here = {r: np.array(rows[r][-1][1:3]) for r in alive}
    owners = share_points(world, np.array(points).reshape(-1, 4), here)
    plan = {r: np.array([p for p, o in zip(points, owners, strict=True) if o == r]).reshape(-1, 4)
            for r in alive}
    return plan


def share_points(world: FleetWorld, points: np.ndarray, here: dict[str, np.ndarray]
                 ) -> list[str]:
    """The robot that visits each point (x [m], y [m], ...): a balanced geodesic split of
    the cells that hold points among the robots where they stand (``decompose`` over the
    point cells, crossing any cell), so the robots finish their tours together; a point
    without a cell, or every point when the split fails, goes to the nearest robot."""
    robots = sorted(here)
    nearest = [min(robots, key=lambda r: float(np.hypot(*(here[r] - p[:2])))) for p in points]
    if len(robots) < 2 or len(points) == 0:
        return nearest
    grid = world.grid
    cells = world.cells_of(points[:, :2])
    with_points = np.unique(cells[cells >= 0])
    robot_cells = distinct_cells([world.cell_of(*here[r]) for r in robots], world)
    if len(with_points) < len(robots) or (robot_cells < 0).any():
        return nearest
    mask = np.zeros(grid.shape, dtype=bool)
    mask[grid.blocks[with_points, 0], grid.blocks[with_points, 1]] = True
    try:
        result = decompose(mask, grid.blocks[robot_cells], passable=grid.index >= 0)
    except DecompositionError:
        return nearest
    labels = result.lattice[grid.blocks[:, 0], grid.blocks[:, 1]]
    return [robots[int(labels[c])] if c >= 0 and labels[c] >= 0 else n
            for c, n in zip(cells.tolist(), nearest, strict=True)]


def run_fleet(world: FleetWorld, sim: Simulator, starts: dict[str, tuple[float, float, float]],
              seed: int = 0, max_sim_s: float = 36_000.0, rule: str = "zigzag",
              method: str = "geodesic", completion: bool = True) -> FleetResult:
    """Cover the world's floor with the simulator's robots; stop when done or at max_sim_s.

    With ``completion``, once every cell is covered the floor the paths missed is handed
    out as visit points (``robot_agent.completion``), and the run ends when they are done.
    """
    t0 = time.perf_counter()
    robots = sorted(starts)
    states = sim.reset(seed, starts)
    book = CoverageBook(world, robots, method)
    brains = {r: AgentBrain(world, r, rank=i, rule=rule) for i, r in enumerate(robots)}
    rows: dict[str, list[tuple[float, float, float, float]]] = {r: [] for r in robots}

    def positions() -> dict[str, int]:
        return {r: (b.state.cell if b.state.cell >= 0 else world.cell_of(states[r].x,
                                                                          states[r].y))
                for r, b in brains.items() if r in book.alive}

    def hand_out() -> None:
        for r, b in brains.items():
            if r in book.alive:
                b.assign(book.cells_of(r), book.revision)

    book.partition(positions())
    hand_out()
    events = [f"t=0.0 regions for {len(robots)} robots"]
    repartitions = 0
    last_rebalance = -np.inf
    completing = False
    while True:
        t = sim.t
        for r in robots:
            st = states[r]
            rows[r].append((st.t, st.x, st.y, st.theta))
        commands = {}
        newly: list[int] = []
        for r, brain in brains.items():
            st = states[r]
            if r not in book.alive:
                continue
            command, covered = brain.tick(st.x, st.y, st.theta, st.v, st.omega, st.collisions,
                                          st.nearest)
            commands[r] = command
            newly += covered
        fresh = book.merge(newly)
        for brain in brains.values():
            brain.merge_coverage(fresh)
            for other, ob in brains.items():
                so = states[other]
                if other in book.alive:
                    brain.peer(other, ob.state.cell, ob.heading_to, ob.rank, so.x, so.y)
                else:  # a lost robot's body: a standing obstacle
                    brain.peer(other, world.cell_of(so.x, so.y), -1, ob.rank, so.x, so.y)
        if book.complete and completion and not completing:
            completing = True
            plan = completion_points(world, rows, book)
            for r, points in plan.items():
                brains[r].visit(points)
            events.append(f"t={t:.1f} cells covered; {sum(len(p) for p in plan.values())} "
                          "floor-completion points handed out")
        finished = book.complete and (not completion or all(
            not b.visits and b.follower is None for r, b in brains.items() if r in book.alive))
        if finished or t >= max_sim_s:
            if not book.complete:
                for r, b in brains.items():
                    events.append(f"t={t:.1f} unfinished: {r} {b.mode} at cell {b.state.cell}, "
                                  f"{book.remaining(r)} cells left")
            break
        states = sim.step(commands)
        for r in robots:
            if not states[r].alive and r in book.alive:
                book.robot_lost(r, positions(), world.cell_of(states[r].x, states[r].y))
                hand_out()
                repartitions += 1
                events.append(f"t={sim.t:.1f} {r} lost; its cells handed to the others")
        idle = any(b.mode == "idle" for r, b in brains.items() if r in book.alive)
        if idle and sim.t - last_rebalance >= REBALANCE_COOLDOWN_S and \
                book.rebalance_if_idle(positions()):
            hand_out()
            repartitions += 1
            last_rebalance = sim.t
            events.append(f"t={sim.t:.1f} rebalanced for an idle robot")
    trajectories = {r: np.array(v) for r, v in rows.items()}
    return FleetResult(trajectories, book.complete, sim.t, time.perf_counter() - t0,
                       book.coverage_pct, len(sim.collisions), repartitions, events)
