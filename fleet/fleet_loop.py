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

from fleet.completion_book import CompletionBook, completion_book
from fleet.coverage_book import CoverageBook
from fleet.fleet_world import FleetWorld
from fleet.simulator import Simulator
from robot_agent.brain import AgentBrain

REBALANCE_COOLDOWN_S = 5.0  # sim seconds between two re-partitions for idle robots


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


def run_fleet(world: FleetWorld, sim: Simulator, starts: dict[str, tuple[float, float, float]],
              seed: int = 0, max_sim_s: float = 36_000.0, rule: str = "zigzag",
              method: str = "geodesic", completion: bool = True) -> FleetResult:
    """Cover the world's floor with the simulator's robots; stop when done or at max_sim_s.

    With ``completion``, once every cell is covered the floor the paths missed is handed
    out as visit points (``fleet.completion``), and the run ends when they are done.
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
    visits: CompletionBook | None = None

    def hand_out_visits() -> None:
        for r in sorted(book.alive):
            brains[r].visit(visits.points_of(r))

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
                    brain.peer(other, ob.state.cell, ob.heading_to, ob.rank)
                else:  # a lost robot's body: a standing obstacle
                    brain.peer(other, world.cell_of(so.x, so.y), -1, ob.rank)
        if book.complete and completion and visits is None:
            visits = completion_book(world, rows, sorted(book.alive))
            hand_out_visits()
            events.append(f"t={t:.1f} cells covered; {len(visits.points)} "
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
                book.robot_lost(r, positions(), world.cell_of(states[r].x, states[r].y),
                                (states[r].x, states[r].y))
                hand_out()
                repartitions += 1
                events.append(f"t={sim.t:.1f} {r} lost; its cells handed to the others")
                if visits is not None and visits.robot_lost(r, world, {
                        o: np.array([states[o].x, states[o].y]) for o in sorted(book.alive)}):
                    hand_out_visits()
        idle = [r for r, b in brains.items()
                if r in book.alive and b.mode == "idle" and not b.visits]
        if visits is not None:
            here = {r: np.array([states[r].x, states[r].y]) for r in sorted(book.alive)}
            visits.passed(np.array(list(here.values())))
            if idle and sim.t - last_rebalance >= REBALANCE_COOLDOWN_S and \
                    visits.reshare_if_idle(world, here, idle):
                hand_out_visits()
                last_rebalance = sim.t
                events.append(f"t={sim.t:.1f} completion points re-shared for an idle robot")
        elif idle and sim.t - last_rebalance >= REBALANCE_COOLDOWN_S and \
                book.rebalance_if_idle(positions()):
            hand_out()
            repartitions += 1
            last_rebalance = sim.t
            events.append(f"t={sim.t:.1f} rebalanced for an idle robot")
    trajectories = {r: np.array(v) for r, v in rows.items()}
    return FleetResult(trajectories, book.complete, sim.t, time.perf_counter() - t0,
                       book.coverage_pct, len(sim.collisions), repartitions, events)
