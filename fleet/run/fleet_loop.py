"""The fleet in one process: simulator, coordinator policy and agent brains.

It runs the very loop the simulator process runs (``fleet.sim.lockstep.run_lockstep``) with
the agents and the coordinator called directly instead of over the bus: an agent's
intent reaches its peers and the coordinator before the next question, as the lockstep
barrier guarantees on the bus.  So a run here and the same ``fleet up`` run give the
same trajectories to the tick; the tests use this loop.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from decomposition import Method
from fleet.bus import AckMsg, EventMsg, RouteMsg, TrajectoryMsg
from fleet.coordinator.coordinator_policy import CoordinatorPolicy
from fleet.core.choices import Rule
from fleet.core.fleet_world import FleetWorld
from fleet.sim.lockstep import FleetStepper, run_lockstep
from fleet.sim.simulator import Simulator
from robot_agent.answer import apply_ack, apply_intent, respond
from robot_agent.brain import AgentBrain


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
    asked: int = 0  # questions to agents over the run


class BrainsInProcess:
    """The agents of this process (AgentPort): each brain answers at once."""

    def __init__(self, brains: dict[str, AgentBrain], policy: CoordinatorPolicy) -> None:
        self.brains = brains
        self.policy = policy
        self.ranks = {r: b.rank for r, b in brains.items()}
        self.last: RouteMsg | None = None

    def ask(self, event: EventMsg) -> None:
        intent, self.last = respond(self.brains[event.robot], event)
        for other, brain in self.brains.items():
            if other != event.robot:
                apply_intent(brain, intent, self.ranks[event.robot])
        self.policy.on_intent(intent)

    def answer(self, event: EventMsg) -> RouteMsg | None:
        return self.last

    def arrived(self) -> list[RouteMsg]:
        return []

    def overdue(self) -> list[str]:
        return []

    def returned(self) -> list[str]:
        return []

    def gone(self) -> list[str]:
        return []


class PolicyInProcess:
    """The coordinator of this process (CoordinatorPort): it acts on a batch at once;
    its ack reaches every brain when the loop applies it."""

    def __init__(self, policy: CoordinatorPolicy, brains: dict[str, AgentBrain]) -> None:
        self.policy = policy
        self.brains = brains
        self.acks: dict[int, AckMsg] = {}

    def send(self, msg: TrajectoryMsg) -> None:
        self.acks[msg.tick] = self.policy.on_batch(msg)

    def ack(self, tick: int) -> AckMsg | None:
        ack = self.acks.pop(tick, None)
        if ack is not None:
            for brain in self.brains.values():
                apply_ack(brain, ack)
        return ack


def run_fleet(world: FleetWorld, sim: Simulator, starts: dict[str, tuple[float, float, float]],
              seed: int = 0, max_sim_s: float = 36_000.0, rule: Rule = Rule.ZIGZAG,
              method: Method = Method.GEODESIC, edge_pass: bool = True) -> FleetResult:
    """Cover the world's floor with the simulator's robots; stop when done or at max_sim_s.

    Once every cell is covered the floor the paths missed is handed out as edge-pass
    pieces (unless not ``edge_pass``) and visit points
    (``fleet.coordinator.completion_book``), and the run ends when they are done."""
    t0 = time.perf_counter()
    robots = sorted(starts)
    policy = CoordinatorPolicy(world, robots, starts, method, max_sim_s, edge_pass)
    brains = {r: AgentBrain(world, r, rank=i, rule=rule) for i, r in enumerate(robots)}
    for r, brain in brains.items():
        brain.assign(policy.book.cells_of(r), policy.book.revision)
    stepper = FleetStepper(sim, starts, seed)
    trajectories: dict[str, list] = {r: [] for r in robots}
    agents = BrainsInProcess(brains, policy)
    end = run_lockstep(stepper, agents, PolicyInProcess(policy, brains), lockstep=True,
                       stopped=lambda: False)
    for r, rows in policy.rows.items():
        trajectories[r] = np.array(rows, dtype=float).reshape(-1, 4)
    return FleetResult(trajectories, end == "complete", policy.t, time.perf_counter() - t0,
                       policy.book.coverage_pct, len(sim.collisions), policy.repartitions,
                       policy.log, sum(stepper.asked.values()))
