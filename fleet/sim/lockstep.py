"""Event-driven lockstep: the simulator with one robot base per robot, advanced tick by
tick, stopping only where an agent or the coordinator must answer (pure, no I/O).

The same loop runs in the simulator process (agents and coordinator on the bus) and in
one process (``fleet.run.fleet_loop``: brains and policy called directly), so both give the
same run to the tick.  One tick, as a recipe:

1. record every robot's row (t, x, y, theta);
2. at a batch boundary (every ``batch_ticks``), apply the coordinator's ack of the
   previous batch (lost robots stop, robots whose work changed and who stand still get a
   ``news`` event), then hand it this batch: its answer takes effect one batch later,
   so the loop never stands still waiting for it unless it is late;
3. run every base's controller; collect the events due (route done, blocked, stuck,
   bumped, a hold that ran out, news);
4. ask the agents concerned one at a time in robot order; in lockstep wait for each
   answer and give the route to the base at once, so that it drives on in this tick
   (paced runs apply answers when they arrive);
5. step the simulator.

Each event carries the barrier (``seen``: answers had per robot, ``acked``: last ack
applied; see ``fleet.bus``), so an agent acting on it knows exactly what the loop knew.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np

from fleet.bus import MAX_CONTACTS, AckMsg, Contact, EventMsg, RouteMsg, TrajectoryMsg
from fleet.core.controller import ControllerParams
from fleet.core.robot_base import BaseParams, EventKind, RobotBase
from fleet.sim.simulator import Simulator

TRAJECTORY_BATCH_TICKS = 20  # the coordinator acts every 1 s of sim time
RETRY_TICKS = 20  # an agent that did not answer in time is asked again this much later


class AgentPort(Protocol):
    """Where the loop's questions to agents go."""

    def ask(self, event: EventMsg) -> None: ...

    def answer(self, event: EventMsg) -> RouteMsg | None:
        """The answer to ``event`` (lockstep: waits for it); None if none came."""

    def arrived(self) -> list[RouteMsg]:
        """Answers that came in since the last call (paced runs)."""

    def overdue(self) -> list[str]:
        """Robots whose latest question has had no answer for long (paced runs: it was
        lost, with a router that died); each is reported once per question."""

    def returned(self) -> list[str]:
        """Robots reported gone whose agents are back since the last call."""

    def gone(self) -> list[str]:
        """Robots whose agents have gone since the last call."""


class CoordinatorPort(Protocol):
    def send(self, msg: TrajectoryMsg) -> None:
        """Hand the coordinator a trajectory batch."""

    def ack(self, tick: int) -> AckMsg | None:
        """The coordinator's ack of the batch of ``tick`` (waits for it); None if none
        came."""


class FleetStepper:
    """The simulator and the robot bases; the loop's state between ticks."""

    def __init__(self, sim: Simulator, starts: dict[str, tuple[float, float, float]],
                 seed: int = 0, batch_ticks: int = TRAJECTORY_BATCH_TICKS,
                 counts_answers: bool = True) -> None:
        self.sim = sim
        # False: the robots' agents drive them over ROS 2 (fleet.sim.ros_view); the loop
        # never sees their answers, so batches count none (``seen`` empty).
        self.counts_answers = counts_answers
        self.robots = sorted(starts)
        self.batch_ticks = batch_ticks
        self.states = sim.reset(seed, starts)
        self.bases = {r: RobotBase(BaseParams(
            ControllerParams(limits=sim.robots[r].limits, dt_s=sim.config.dt_s),
            radius_m=sim.robots[r].radius_m)) for r in self.robots}
        self.tick = 0
        self.asked = dict.fromkeys(self.robots, 0)  # events sent per robot
        self.seen = dict.fromkeys(self.robots, 0)  # answers had per robot
        self.acked = -1
        self.awaiting: int | None = None  # the batch whose ack is to be applied next
        self.lost: set[str] = set()
        self.back: set[str] = set()  # lost robots whose agents are back, for the coordinator
        self.cut_off: list[str] = []  # agents heard only on the body link, for the coordinator
        self.news: set[str] = set()
        self.carry: dict[str, EventKind] = {}  # found right after an answer: next tick
        self.commands: dict[str, tuple[float, float]] = {}
        self.rows: dict[str, list[tuple[float, float, float, float]]] = {r: [] for r in
                                                                          self.robots}

    @property
    def batch_due(self) -> bool:
        return self.tick % self.batch_ticks == 0

    def record(self) -> None:
        for r in self.robots:
            st = self.states[r]
            self.rows[r].append((st.t, st.x, st.y, st.theta))

    def take_batch(self, final: bool = False) -> TrajectoryMsg:
        """The rows since the last batch; the final one also says the run's contacts."""
        seen = dict(self.seen) if self.counts_answers else {}
        hits = self.sim.collisions
        contacts = [Contact(t=c.t, robot=c.robot, with_what=c.with_what)
                    for c in hits[:MAX_CONTACTS]] if final else None
        msg = TrajectoryMsg(tick=self.tick, rows=self.rows, final=final, seen=seen,
                            lost=sorted(self.lost), rejoined=sorted(self.back),
                            cut_off=list(self.cut_off),
                            contacts=contacts, contacts_total=len(hits) if final else 0)
        self.rows = {r: [] for r in self.robots}
        return msg

    def apply_ack(self, ack: AckMsg) -> None:
        self.acked = max(self.acked, ack.tick)
        self.news |= set(ack.assignments) | set(ack.visits)
        for r in ack.lost:
            self.mark_lost(r)
        for r in ack.rejoined:
            self.rejoin(r)

    def agent_back(self, robot: str) -> None:
        """A lost robot's agent is back: tell the coordinator (the robot takes part
        again once it has split the work anew); a dead body stays lost."""
        if robot in self.lost and self.states[robot].alive:
            self.back.add(robot)

    def rejoin(self, robot: str) -> None:
        """The coordinator has taken the robot back: ask its agent afresh."""
        if robot in self.back:
            self.back.discard(robot)
            self.lost.discard(robot)
            self.carry[robot] = EventKind.REJOINED

    def mark_lost(self, robot: str) -> None:
        if robot in self.bases:
            self.lost.add(robot)
            self.bases[robot].cancel()  # the body stops where it is

    def due(self) -> list[tuple[str, EventKind]]:
        """Run every base's controller for this tick; the events due, in robot order."""
        out = []
        for r in self.robots:
            st = self.states[r]
            if not st.alive:
                self.mark_lost(r)
            if r in self.lost:
                self.commands[r] = (0.0, 0.0)
                continue
            base = self.bases[r]
            command, kind = base.control(self.tick, st.x, st.y, st.theta, st.v, st.omega,
                                         st.collisions, st.nearest, st.bodies)
            kind = self.carry.pop(r, None) or kind
            if kind is None and r in self.news and base.follower is None:
                kind = EventKind.NEWS
            self.commands[r] = command
            if kind is not None:
                out.append((r, kind))
        self.news.clear()
        return out

    def event(self, robot: str, kind: EventKind) -> EventMsg:
        st = self.states[robot]
        self.asked[robot] += 1
        self.bases[robot].wake_tick = None  # asked now: its answer says when to ask again
        return EventMsg(robot=robot, seq=self.asked[robot], tick=self.tick, t=st.t, kind=kind,
                        route_id=self.bases[robot].route_id, x=st.x, y=st.y, theta=st.theta,
                        seen=dict(self.seen), acked=self.acked)

    def take(self, route: RouteMsg, now: bool) -> None:
        """Give an agent's answer to its base; ``now``: within the tick it was asked in,
        so the base drives on at once."""
        r = route.robot
        if r not in self.bases or r in self.lost:
            return
        self.seen[r] = max(self.seen[r], route.seq)
        base = self.bases[r]
        base.follow(route.route_id, np.array(route.waypoints, dtype=float), self.tick,
                    route.wake_ticks, route.append, route.lookahead_m, tuple(route.flow),
                    route.tolerance_m)
        if now:
            st = self.states[r]
            self.commands[r], kind = base.control(self.tick, st.x, st.y, st.theta, st.v,
                                                  st.omega, st.collisions, st.nearest,
                                                  st.bodies)
            if kind is not None:
                self.carry[r] = kind

    def no_answer(self, robot: str) -> None:
        """The agent did not answer: the robot stands still and is asked again later."""
        self.bases[robot].follow(self.bases[robot].route_id, np.zeros((0, 2)), self.tick,
                                 RETRY_TICKS)

    def step(self) -> None:
        self.sim.advance(self.commands)
        self.states = self.sim.states  # live: read within the tick, never kept
        self.tick += 1


def batch_boundary(stepper: FleetStepper, coordinator: CoordinatorPort) -> str:
    """(2) At a batch boundary: apply the coordinator's ack of the previous batch and
    hand it this one; the coordinator's end of the run ('' while it goes on)."""
    if not stepper.batch_due:
        return ""
    if stepper.awaiting is not None:
        ack = coordinator.ack(stepper.awaiting)
        if ack is not None:
            stepper.apply_ack(ack)
            if ack.end:
                return ack.end
    coordinator.send(stepper.take_batch())
    stepper.awaiting = stepper.tick
    return ""


def run_lockstep(stepper: FleetStepper, agents: AgentPort, coordinator: CoordinatorPort,
                 lockstep: bool, stopped: Callable[[], bool],
                 after_tick: Callable[[FleetStepper], None] | None = None) -> str:
    """Run the loop until the coordinator ends the run (its reason) or ``stopped()``."""
    while not stopped():
        stepper.record()  # (1)
        end = batch_boundary(stepper, coordinator)  # (2)
        if end:
            return end
        for r in agents.gone():
            stepper.mark_lost(r)
        for r in agents.returned():
            stepper.agent_back(r)
        if not lockstep:
            for route in agents.arrived():
                stepper.take(route, now=False)
            for r in agents.overdue():
                if r not in stepper.lost:
                    stepper.no_answer(r)  # it stands and asks again
        for r, kind in stepper.due():  # (3)
            event = stepper.event(r, kind)
            agents.ask(event)  # (4)
            if lockstep:
                route = agents.answer(event)
                if route is not None:
                    stepper.take(route, now=True)
                elif r not in stepper.lost:
                    stepper.no_answer(r)
        stepper.step()  # (5)
        if after_tick is not None:
            after_tick(stepper)
    return "stopped"
