"""The fleet's processes on the bus: coordinator (zenoh router) and simulator.

Both are thin shells: callbacks decode and validate every message (a bad one is logged
and dropped) and hand it, under one lock, to a pure core: the coordinator to
``fleet.coordinator_policy.CoordinatorPolicy``, the simulator to the event-driven loop
of ``fleet.lockstep`` (robot bases inside, agents and coordinator behind ports).

Coordinator recipe: (1) load map and scenario, lay the world, make the policy (it
splits the floor) (2) serve assignments, the coverage map and the trajectory history
(3) hear intents (4) for each trajectory batch: wait for the intents it counts, let the
policy act, publish its ack (5) publish progress, then the end (6) write the run record.

Simulator recipe: (1) load map and scenario (2) wait for the coordinator and the agents
(3) run the loop, asking agents on their event keys and the coordinator on the
trajectory key (4) send the final batch.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque

import numpy as np
import zenoh

from fleet import bus
from fleet.coordinator_policy import CoordinatorPolicy
from fleet.fleet_scenario import FleetScenario
from fleet.fleet_world import build_world
from fleet.lockstep import FleetStepper, run_lockstep
from fleet.maps import load_map
from fleet.scenario import sim_config_from_dict
from fleet.sim_clock import SimClock
from fleet.simulator import SimRobot, Simulator

log = logging.getLogger("fleet")
# An agent that has not answered an event after this long is asked again later.  Long:
# a dead or frozen agent is dropped by its liveliness lease (3 s) well before, and a
# timeout under load (a lazy numba compile on a busy machine) would break lockstep.
REPLY_TIMEOUT_S = 30.0
ACK_TIMEOUT_S = 60.0  # completion points on a big map take a while; beyond this, go on
BARRIER_TIMEOUT_S = 10.0  # how long to wait for messages a batch or event counts
JOIN_TIMEOUT_S = 60.0  # agents that have not joined by then count as lost
PROGRESS_EVERY_S = 0.2  # wall seconds between progress messages
BLOCK = zenoh.CongestionControl.BLOCK


def wait_for_token(session, key: str, deadline_s: float) -> bool:
    """Wait until a liveliness token on ``key`` exists (history included)."""
    seen = threading.Event()

    def on_token(sample):
        if sample.kind == zenoh.SampleKind.PUT:
            seen.set()

    sub = session.liveliness().declare_subscriber(key, on_token, history=True)
    try:
        return seen.wait(deadline_s)
    finally:
        sub.undeclare()


def publisher(session, key: str):
    """A publisher for what must arrive, in order, without batching delay."""
    return session.declare_publisher(key, congestion_control=BLOCK, express=True)


def run_coordinator(scenario: FleetScenario, listen: list[str], stop: threading.Event,
                    write_record) -> int:
    """Coordinate a fleet until completion, ``stop`` or the sim-time limit; 0 when complete."""
    f = scenario.fleet
    occ = load_map(scenario.map)  # (1)
    first = scenario.start(scenario.robot_ids[0])
    world = build_world(occ, scenario.robot, (first[0], first[1]))
    robots = scenario.robot_ids
    policy = CoordinatorPolicy(world, robots, {r: scenario.start(r) for r in robots},
                               scenario.method, scenario.max_sim_s)
    lock = threading.Condition()
    heard = dict.fromkeys(robots, 0)  # intents heard per robot (their seq)
    batches: deque[bus.TrajectoryMsg] = deque()
    final = threading.Event()
    with zenoh.open(bus.session_config("router", listen=listen)) as session:
        assign_pubs = {r: publisher(session, bus.assign_key(f, r)) for r in robots}
        ack_pub = publisher(session, bus.key(f, "sim", "ack"))
        map_pub = session.declare_publisher(bus.key(f, "coverage", "map"))
        progress_pub = session.declare_publisher(bus.key(f, "progress"))
        done_pub = session.declare_publisher(bus.key(f, "done"), congestion_control=BLOCK)

        def assignment(r: str) -> bus.AssignmentMsg:
            return bus.AssignmentMsg(robot=r, revision=policy.book.revision,
                                     cells=policy.book.cells_of(r))

        def snapshot() -> bus.CoverageMapMsg:
            return bus.CoverageMapMsg(n_cells=world.n_cells,
                                      cells=np.nonzero(policy.book.covered)[0].tolist(),
                                      t=policy.t)

        def on_assign_query(query) -> None:  # (2)
            try:
                r = bus.robot_of(str(query.key_expr))
            except bus.MessageError:
                return
            with lock:
                if r in robots:
                    query.reply(bus.assign_key(f, r), assignment(r).encode())

        def on_map_query(query) -> None:
            with lock:
                query.reply(bus.key(f, "coverage", "map"), snapshot().encode())

        def on_history_query(query) -> None:
            """Every trajectory row so far, so a late viewer catches up."""
            with lock:
                reply = bus.TrajectoryMsg(tick=0, rows={r: list(v) for r, v in
                                                        policy.rows.items()})
            query.reply(bus.key(f, "sim", "history"), reply.encode())

        def on_intent(sample) -> None:  # (3)
            msg = bus.decode_sample(sample, bus.IntentMsg, log)
            if msg is None or msg.robot not in heard:
                return
            with lock:
                heard[msg.robot] = max(heard[msg.robot], msg.seq)
                policy.on_intent(msg)
                lock.notify_all()

        sim_gone = threading.Event()

        def on_sim_alive(sample) -> None:
            if sample.kind == zenoh.SampleKind.DELETE:
                with lock:
                    sim_gone.set()
                    lock.notify_all()

        def on_trajectory(sample) -> None:
            msg = bus.decode_sample(sample, bus.TrajectoryMsg, log)
            if msg is None:
                return
            if msg.final:
                final.set()
                return
            with lock:
                batches.append(msg)
                lock.notify_all()

        subs = [
            session.declare_queryable(bus.key(f, "assign", "*"), on_assign_query),
            session.declare_queryable(bus.key(f, "coverage", "map"), on_map_query),
            session.declare_queryable(bus.key(f, "sim", "history"), on_history_query),
            session.declare_subscriber(bus.key(f, "robot", "*", "intent"), on_intent),
            session.declare_subscriber(bus.key(f, "sim", "trajectory"), on_trajectory),
            session.liveliness().declare_subscriber(bus.alive_key(f, "sim"), on_sim_alive),
        ]
        ready = session.liveliness().declare_token(bus.alive_key(f, "coordinator"))
        log.info("coordinator ready: %d cells, %d robots", world.n_cells, len(robots))
        reason = "stopped"
        last_progress = 0.0
        logged = 0
        while not stop.is_set():
            if sim_gone.is_set() and not batches:
                reason = "simulator lost"
                log.error("the simulator is gone")
                break
            with lock:
                lock.wait_for(lambda: batches or stop.is_set() or sim_gone.is_set(),
                              timeout=PROGRESS_EVERY_S)
                batch = batches.popleft() if batches else None
                ack = None
                if batch is not None:  # (4)
                    counted = lambda b=batch: all(  # noqa: E731
                        heard[r] >= n for r, n in b.seen.items() if r in heard
                        and r not in b.lost)
                    if not lock.wait_for(counted, timeout=BARRIER_TIMEOUT_S):
                        log.warning("tick %d: intents the batch counts did not come in %.0f s",
                                    batch.tick, BARRIER_TIMEOUT_S)
                    ack = policy.on_batch(batch)
                for line in policy.log[logged:]:
                    log.info("%s", line)
                logged = len(policy.log)
                if ack is not None and ack.assignments:
                    for r in ack.assignments:
                        assign_pubs[r].put(assignment(r).encode())
                if time.monotonic() - last_progress > PROGRESS_EVERY_S:  # (5)
                    last_progress = time.monotonic()
                    map_pub.put(snapshot().encode())
                    progress_pub.put(bus.ProgressMsg(
                        t=policy.t, coverage_pct=policy.book.coverage_pct,
                        covered=int(policy.book.covered.sum()), n_cells=world.n_cells,
                        robots={r: bus.RobotProgress(mode=policy.mode(r),
                                                     alive=r in policy.book.alive)
                                for r in robots}).encode())
            if ack is not None:
                ack_pub.put(ack.encode())
                if ack.end:
                    reason = ack.end
                    break
        with lock:
            done_pub.put(bus.DoneMsg(reason=reason, t=policy.t).encode())
            log.info("t=%.1f run over: %s", policy.t, reason)
        final.wait(5.0)  # the simulator's last rows
        with lock:
            write_record(world, {r: np.array(v, dtype=float).reshape(-1, 4)
                                 for r, v in policy.rows.items()},
                         policy.book, reason == "complete", policy.t)  # (6)
        ready.undeclare()
        for s in subs:
            s.undeclare()
    return 0 if reason == "complete" else 1


class AgentsOnBus:
    """The agents behind the simulator's event and route keys (an AgentPort)."""

    def __init__(self, session, fleet: str, robots: list[str], stop: threading.Event,
                 reply_timeout_s: float) -> None:
        self.lock = threading.Condition()
        self.stop = stop
        self.reply_timeout_s = reply_timeout_s
        self.alive: set[str] = set()
        self.joined: set[str] = set()
        self.reported: set[str] = set()
        self.routes: dict[str, deque[bus.RouteMsg]] = {r: deque() for r in robots}
        self.pubs = {r: publisher(session, bus.robot_key(fleet, r, "event")) for r in robots}
        self.subs = [
            session.declare_subscriber(bus.key(fleet, "robot", "*", "route"), self._on_route),
            session.liveliness().declare_subscriber(bus.key(fleet, "alive", "agent", "*"),
                                                    self._on_alive, history=True),
        ]

    def _on_route(self, sample) -> None:
        msg = bus.decode_sample(sample, bus.RouteMsg, log)
        if msg is None or msg.robot not in self.routes:
            return
        if bus.robot_of(str(sample.key_expr)) != msg.robot:
            log.warning("dropped a route for %s on %s", msg.robot, sample.key_expr)
            return
        with self.lock:
            self.routes[msg.robot].append(msg)
            self.lock.notify_all()

    def _on_alive(self, sample) -> None:
        try:
            r = bus.robot_of(str(sample.key_expr))
        except bus.MessageError:
            return
        with self.lock:
            if r not in self.routes:
                return
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(r)
                self.joined.add(r)
            else:
                self.alive.discard(r)
            self.lock.notify_all()

    def wait_joined(self, deadline_s: float) -> set[str]:
        """Wait until every agent has joined or the deadline; the ones that have not."""
        with self.lock:
            self.lock.wait_for(lambda: self.joined >= set(self.routes) or self.stop.is_set(),
                               timeout=deadline_s)
            return set(self.routes) - self.joined

    def ask(self, event: bus.EventMsg) -> None:
        self.pubs[event.robot].put(event.encode())

    def answer(self, event: bus.EventMsg) -> bus.RouteMsg | None:
        r = event.robot
        queue = self.routes[r]

        def answered() -> bool:
            while queue and queue[0].seq < event.seq:
                queue.popleft()  # answers to earlier questions, late
            return bool(queue) or r not in self.alive or self.stop.is_set()

        with self.lock:
            if not self.lock.wait_for(answered, timeout=self.reply_timeout_s):
                log.warning("tick %d: no answer from %s in %.0f s; asking again later",
                            event.tick, r, self.reply_timeout_s)
            return queue.popleft() if queue else None

    def arrived(self) -> list[bus.RouteMsg]:
        with self.lock:
            out = [m for q in self.routes.values() for m in q]
            for q in self.routes.values():
                q.clear()
        return out

    def gone(self) -> list[str]:
        with self.lock:
            out = sorted(set(self.routes) - self.alive - self.reported)
            self.reported |= set(out)
        return out


class CoordinatorOnBus:
    """The coordinator behind the trajectory and ack keys (a CoordinatorPort)."""

    def __init__(self, session, fleet: str, stop: threading.Event) -> None:
        self.lock = threading.Condition()
        self.stop = stop
        self.acks: dict[int, bus.AckMsg] = {}
        self.pub = session.declare_publisher(bus.key(fleet, "sim", "trajectory"),
                                             congestion_control=BLOCK)
        self.sub = session.declare_subscriber(bus.key(fleet, "sim", "ack"), self._on_ack)

    def _on_ack(self, sample) -> None:
        msg = bus.decode_sample(sample, bus.AckMsg, log)
        if msg is not None:
            with self.lock:
                self.acks[msg.tick] = msg
                self.lock.notify_all()

    def batch(self, msg: bus.TrajectoryMsg) -> bus.AckMsg | None:
        self.pub.put(msg.encode())
        if msg.final:
            return None
        with self.lock:
            if not self.lock.wait_for(lambda: msg.tick in self.acks or self.stop.is_set(),
                                      timeout=ACK_TIMEOUT_S):
                log.warning("tick %d: no ack from the coordinator in %.0f s; going on",
                            msg.tick, ACK_TIMEOUT_S)
            return self.acks.pop(msg.tick, None)


def run_sim(scenario: FleetScenario, connect: list[str], stop: threading.Event,
            reply_timeout_s: float = REPLY_TIMEOUT_S) -> int:
    """Simulate the fleet's robots on the bus until the coordinator ends the run."""
    f = scenario.fleet
    occ = load_map(scenario.map)  # (1)
    robots = scenario.robot_ids
    sim = Simulator(occ, {r: SimRobot(scenario.robot_radius_m) for r in robots},
                    sim_config_from_dict(scenario.sim))
    stepper = FleetStepper(sim, {r: scenario.start(r) for r in robots}, scenario.seed)
    with zenoh.open(bus.session_config("client", connect=connect)) as session:
        agents = AgentsOnBus(session, f, robots, stop, reply_timeout_s)
        coordinator = CoordinatorOnBus(session, f, stop)
        def on_done(sample) -> None:
            if bus.decode_sample(sample, bus.DoneMsg, log) is not None:
                stop.set()

        done = session.declare_subscriber(bus.key(f, "done"), on_done)
        state_pubs = {r: session.declare_publisher(bus.robot_key(f, r, "state")) for r in robots}
        token = session.liveliness().declare_token(bus.alive_key(f, "sim"))
        if not wait_for_token(session, bus.alive_key(f, "coordinator"), 60.0):  # (2)
            log.error("no coordinator on %s after 60 s", connect)
            return 2
        missing = agents.wait_joined(JOIN_TIMEOUT_S)
        if missing:
            log.warning("agents %s did not join in %.0f s: their robots are lost",
                        ", ".join(sorted(missing)), JOIN_TIMEOUT_S)
        clock = SimClock(scenario.speed)
        started = time.monotonic()

        def after_tick(s: FleetStepper) -> None:
            if s.batch_due:
                for r, st in s.states.items():
                    state_pubs[r].put(bus.StateMsg(
                        robot=r, t=st.t, x=st.x, y=st.y, theta=st.theta, v=st.v,
                        omega=st.omega, alive=st.alive, collisions=st.collisions).encode())
            if s.tick % 2000 == 0:
                wall = time.monotonic() - started
                log.info("tick %d: %.3f ms per tick, %d events, %.1fx real time", s.tick,
                         1e3 * wall / s.tick, sum(s.asked.values()), s.sim.t / wall)
            clock.wait_until(s.sim.t)

        end = run_lockstep(stepper, agents, coordinator, scenario.speed is None,  # (3)
                           stop.is_set, after_tick)
        wall = time.monotonic() - started
        log.info("run over at tick %d (%s): %.1f s wall, %.1fx real time, %d events",
                 stepper.tick, end, wall, stepper.sim.t / max(wall, 1e-9),
                 sum(stepper.asked.values()))
        coordinator.batch(stepper.take_batch(final=True))  # (4)
        token.undeclare()
        done.undeclare()
        for s in [*agents.subs, coordinator.sub]:
            s.undeclare()
    return 0
