"""The simulator process: the event-driven lockstep loop (``fleet.sim.lockstep``, robot
bases inside) with the agents and the coordinator behind ports on the bus.

Recipe: (1) load map and scenario (2) wait for the coordinator and the agents (3) run
the loop, asking agents on their event keys (or, with ``ros2`` in the scenario, driving
the robots from their agents' ROS 2 commands: ``fleet.sim.ros_view``) and the
coordinator on the trajectory key, publishing each robot's state once per sim second
(4) send the final batch.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections import deque
from dataclasses import replace

import zenoh

from fleet import bus
from fleet.core.fleet_scenario import FleetScenario, Ros2Settings
from fleet.core.maps import load_map
from fleet.sim.lockstep import FleetStepper, run_lockstep
from fleet.sim.ros_view import ROS_LIDAR, RobotsOnRos, run_ros_loop
from fleet.sim.scenario import sim_config
from fleet.sim.sim_clock import SimClock
from fleet.sim.simulator import SimRobot, Simulator

log = logging.getLogger("fleet")
# An agent that has not answered an event after this long is asked again later.  Long:
# a dead or frozen agent is dropped by its liveliness lease (3 s) well before, and a
# timeout under load (a lazy numba compile on a busy machine) would break lockstep.
REPLY_TIMEOUT_S = 30.0
ACK_TIMEOUT_S = 60.0  # completion points on a big map take a while; beyond this, go on
# The coordinator is the router: when it dies every token lapses at once.  The run waits
# this long for it to come back (`fleet up` restarts it), and agents missing this long
# after it is back (they reconnect by themselves) count as lost.
COORDINATOR_BACK_S = 120.0
REJOIN_GRACE_S = 10.0
# An agent's token gone this long (wall s) with the coordinator there: the agent is lost.
# When the router dies every token goes at once, the coordinator's not always first.
GONE_CONFIRM_S = 0.5
OVERDUE_S = 5.0  # paced: a question unanswered this long (wall s) was lost; ask again


class AgentsOnBus:
    """The agents behind the simulator's event and route keys (an AgentPort).

    ``body``: a second session, the robots' body link (``fleet sim --body-listen``):
    an agent connected to it as well (``robot-agent run --body``) takes its events and
    sends its routes there, as an agent on a real robot talks to its base inside the
    robot, and it counts as there while its token is on either session.  A robot cut
    off from the fleet's network thus keeps its base and sweeps on (issue 13)."""

    def __init__(self, session, fleet: str, robots: list[str], stop: threading.Event,
                 reply_timeout_s: float, settled=lambda: True, body=None) -> None:
        self.ctx = bus.FleetContext(frozenset(robots))
        self.lock = threading.Condition()
        self.stop = stop
        self.settled = settled  # False while the router is away or just back
        self.gone_at: dict[str, float] = {}  # when each agent's token went (monotonic s)
        self.asked: dict[str, tuple[int, float]] = {}  # open question: (seq, when asked)
        self.reply_timeout_s = reply_timeout_s
        sessions = [session] if body is None else [session, body]
        self.tokens: list[set[str]] = [set() for _ in sessions]  # agents' tokens, per session
        self.joined: set[str] = set()
        self.reported: set[str] = set()
        self.routes: dict[str, deque[bus.RouteMsg]] = {r: deque() for r in robots}
        self.waited_s = 0.0  # wall time spent waiting for answers
        self.pubs = {r: [bus.publisher(s, bus.robot_key(fleet, r, "event")) for s in sessions]
                     for r in robots}
        self.subs = []
        for i, s in enumerate(sessions):
            self.subs += [
                s.declare_subscriber(bus.key(fleet, "robot", "*", "route"), self._on_route),
                s.liveliness().declare_subscriber(bus.key(fleet, "alive", "agent", "*"),
                                                  lambda sample, i=i: self._on_alive(sample, i),
                                                  history=True),
            ]

    @property
    def alive(self) -> set[str]:
        """Agents with a token on either session."""
        return set().union(*self.tokens)

    def _on_route(self, sample) -> None:
        msg = bus.decode_sample(sample, bus.RouteMsg, log, self.ctx)  # the fleet's, on its key
        if msg is None:
            return
        with self.lock:
            self.routes[msg.robot].append(msg)
            if msg.seq >= self.asked.get(msg.robot, (math.inf, 0.0))[0]:
                del self.asked[msg.robot]
            self.lock.notify_all()

    def _on_alive(self, sample, session: int = 0) -> None:
        try:
            r = bus.robot_of(str(sample.key_expr))
        except bus.MessageError:
            return
        with self.lock:
            if r not in self.routes:
                return
            was_there = r in self.alive
            tokens = self.tokens[session]
            (tokens.add if sample.kind == zenoh.SampleKind.PUT else tokens.discard)(r)
            if r in self.alive:
                if not was_there and r in self.asked:
                    # Back (a router that came back, a link that healed): a question
                    # asked before is lost, or its answer is; ask again now rather than
                    # after OVERDUE_S (200 s of a robot standing at 40x).
                    self.asked[r] = (self.asked[r][0], -math.inf)
                self.joined.add(r)
            elif was_there:
                self.gone_at[r] = time.monotonic()
            self.lock.notify_all()

    def wait_joined(self, deadline_s: float) -> set[str]:
        """Wait until every agent has joined or the deadline; the ones that have not."""
        with self.lock:
            self.lock.wait_for(lambda: self.joined >= set(self.routes) or self.stop.is_set(),
                               timeout=deadline_s)
            return set(self.routes) - self.joined

    def ask(self, event: bus.EventMsg) -> None:
        with self.lock:
            self.asked[event.robot] = (event.seq, time.monotonic())
        payload = event.encode()
        for pub in self.pubs[event.robot]:
            pub.put(payload)

    def overdue(self) -> list[str]:
        now = time.monotonic()
        with self.lock:
            out = [r for r, (_, at) in self.asked.items() if now - at > OVERDUE_S]
            for r in out:
                del self.asked[r]
        return out

    def answer(self, event: bus.EventMsg) -> bus.RouteMsg | None:
        r = event.robot
        queue = self.routes[r]

        def answered() -> bool:
            while queue and queue[0].seq < event.seq:
                queue.popleft()  # answers to earlier questions, late
            return bool(queue) or r not in self.alive or self.stop.is_set()

        t0 = time.perf_counter()
        with self.lock:
            if not self.lock.wait_for(answered, timeout=self.reply_timeout_s):
                log.warning("tick %d: no answer from %s in %.0f s; asking again later",
                            event.tick, r, self.reply_timeout_s)
            self.waited_s += time.perf_counter() - t0
            return queue.popleft() if queue else None

    def arrived(self) -> list[bus.RouteMsg]:
        with self.lock:
            out = [m for q in self.routes.values() for m in q]
            for q in self.routes.values():
                q.clear()
        return out

    def is_alive(self, robot: str) -> bool:
        with self.lock:
            return robot in self.alive

    def cut_off(self) -> list[str]:
        """Agents whose token is on the body link only: cut off from the fleet."""
        if len(self.tokens) < 2:
            return []
        with self.lock:
            return sorted(self.tokens[1] - self.tokens[0])

    def returned(self) -> list[str]:
        """Agents reported gone whose token is back (a frozen agent woke up)."""
        if not self.reported:  # asked every tick: nobody was lost, nothing to look at
            return []
        with self.lock:
            out = sorted(self.reported & self.alive)
            self.reported -= set(out)
        return out

    def gone(self) -> list[str]:
        """Agents whose token lapsed (and not because the router went away)."""
        if not self.settled():
            return []
        now = time.monotonic()
        with self.lock:
            out = sorted(r for r in set(self.routes) - self.alive - self.reported
                         if now - self.gone_at.get(r, -math.inf) >= GONE_CONFIRM_S)
            self.reported |= set(out)
        return out


class CoordinatorOnBus:
    """The coordinator behind the trajectory and ack keys (a CoordinatorPort).

    It follows the coordinator's token: while the coordinator is away an ack is waited
    for up to COORDINATOR_BACK_S, and when it is back (restarted, its journal replayed)
    the batch it has not acknowledged is sent again."""

    def __init__(self, session, fleet: str, stop: threading.Event,
                 robots: list[str] | None = None) -> None:
        self.ctx = bus.FleetContext(frozenset(robots or ()))
        self.lock = threading.Condition()
        self.stop = stop
        self.acks: dict[int, bus.AckMsg] = {}
        self.waited_s = 0.0  # wall time spent waiting for acks
        self.batches = 0
        self.unacked: bus.TrajectoryMsg | None = None
        self.present = self.was_there = False
        self.back_at = -math.inf  # when its token came back (monotonic s)
        self.returned = False  # back since the unacked batch was sent
        self.pub = bus.publisher(session, bus.key(fleet, "sim", "trajectory"))
        self.sub = session.declare_subscriber(bus.key(fleet, "sim", "ack"), self._on_ack)
        self.alive_sub = session.liveliness().declare_subscriber(
            bus.alive_key(fleet, "coordinator"), self._on_alive, history=True)

    def _on_alive(self, sample) -> None:
        with self.lock:
            if sample.kind == zenoh.SampleKind.PUT:
                if not self.present and self.was_there:
                    log.info("the coordinator is back")
                    self.returned, self.back_at = True, time.monotonic()
                self.present = self.was_there = True
            else:
                log.warning("the coordinator is gone: waiting up to %.0f s for it to come "
                            "back", COORDINATOR_BACK_S)
                self.present = False
            self.lock.notify_all()

    def settled(self) -> bool:
        """The coordinator (the router) is there and has been for REJOIN_GRACE_S."""
        with self.lock:
            return self.present and time.monotonic() - self.back_at > REJOIN_GRACE_S

    def _on_ack(self, sample) -> None:
        msg = bus.decode_sample(sample, bus.AckMsg, log, self.ctx)
        if msg is not None:
            with self.lock:
                self.acks[msg.tick] = msg
                self.lock.notify_all()

    def send(self, msg: bus.TrajectoryMsg) -> None:
        with self.lock:
            self.unacked, self.returned = msg, False
        self.pub.put(msg.encode())

    def forget_acks(self) -> None:
        """Drop the acks heard (a process that does not act on them)."""
        with self.lock:
            self.acks.clear()

    def ack(self, tick: int) -> bus.AckMsg | None:
        """The ack of batch ``tick``; None after ACK_TIMEOUT_S with the coordinator
        there; an ack that ends the run when it stays away for COORDINATOR_BACK_S."""
        t0 = time.perf_counter()
        self.batches += 1
        waited_s = away_s = 0.0
        with self.lock:
            while tick not in self.acks and not self.stop.is_set():
                if self.returned and self.unacked is not None:
                    self.returned = False
                    self.pub.put(self.unacked.encode())  # it may never have had it
                t = time.monotonic()
                self.lock.wait(0.5)
                if self.present:
                    waited_s += time.monotonic() - t
                else:
                    away_s += time.monotonic() - t
                if waited_s > ACK_TIMEOUT_S:
                    log.warning("tick %d: no ack from the coordinator in %.0f s; going on",
                                tick, ACK_TIMEOUT_S)
                    break
                if away_s > COORDINATOR_BACK_S:
                    log.error("the coordinator has been gone for %.0f s", COORDINATOR_BACK_S)
                    self.waited_s += time.perf_counter() - t0
                    return bus.AckMsg(tick=tick, revision=0, end="coordinator lost")
            self.waited_s += time.perf_counter() - t0
            if tick in self.acks:
                self.unacked = None
            return self.acks.pop(tick, None)


def contact_summary(collisions) -> str:
    """' (robot_1 with wall at t=12.3 s, ...)': who touched what, first time, count."""
    if not collisions:
        return ""
    seen: dict[tuple[str, str], list[float]] = {}
    for c in collisions:
        seen.setdefault((c.robot, c.with_what), []).append(c.t)
    return " (" + ", ".join(f"{r} with {w} x{len(ts)} from t={ts[0]:.1f} s"
                            for (r, w), ts in seen.items()) + ")"


def run_sim(scenario: FleetScenario, connect: list[str], stop: threading.Event,
            reply_timeout_s: float = REPLY_TIMEOUT_S, tls: bus.Tls | None = None,
            body_listen: list[str] | None = None) -> int:
    """Simulate the fleet's robots on the bus until the coordinator ends the run;
    ``tls``: the simulator's certificate (a fleet on mutual TLS); ``body_listen``: the
    endpoints of the robots' body link (see ``AgentsOnBus``)."""
    f = scenario.fleet
    occ = load_map(scenario.map)  # (1)
    robots = scenario.robot_ids
    config = sim_config(scenario.sim)
    ros2 = scenario.ros2
    if ros2 is not None and config.lidar is None:
        config = replace(config, lidar=ROS_LIDAR)  # ROS 2 robots' bases read scans
    sim = Simulator(occ, {r: SimRobot(scenario.robot_radius_m) for r in robots}, config)
    starts = {r: scenario.start(r) for r in robots}
    stepper = FleetStepper(sim, starts, scenario.seed, counts_answers=ros2 is None)
    body = None
    if body_listen:  # first: an endpoint in use is said before anything waits
        body = bus.open_listener(body_listen, "the robots' body link")
        log.info("the robots' body link listens on %s", ", ".join(body_listen))
    session = bus.open_client(connect, stop, log, tls=tls)
    if session is None:
        if body is not None:
            body.close()
        return 130  # stopped before the coordinator was there
    with session, body if body is not None else contextlib.nullcontext():
        coordinator = CoordinatorOnBus(session, f, stop, robots)
        agents = AgentsOnBus(session, f, robots, stop, reply_timeout_s,
                             settled=coordinator.settled, body=body)

        def on_done(sample) -> None:
            if bus.decode_sample(sample, bus.DoneMsg, log) is not None:
                stop.set()

        done = session.declare_subscriber(bus.key(f, "done"), on_done)
        state_pubs = {r: session.declare_publisher(bus.robot_key(f, r, "state")) for r in robots}
        token = session.liveliness().declare_token(bus.alive_key(f, "sim"))
        if not bus.wait_for_token(session, bus.alive_key(f, "coordinator"), 60.0):  # (2)
            log.error("no coordinator on %s after 60 s", connect)
            return 2
        join_timeout_s = scenario.sim.join_timeout_s  # then the missing count as lost
        missing = agents.wait_joined(join_timeout_s)
        if missing:
            log.warning("agents %s did not join in %.0f s: their robots are lost",
                        ", ".join(sorted(missing)), join_timeout_s)
        clock = SimClock(scenario.speed)
        started = time.monotonic()

        def after_tick(s: FleetStepper) -> None:
            if body is not None:
                s.cut_off = agents.cut_off()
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

        lockstep = scenario.speed is None
        if ros2 is None:  # (3)
            end = run_lockstep(stepper, agents, coordinator, lockstep, stop.is_set, after_tick)
        else:
            on_ros = RobotsOnRos(session, ros2, robots, starts, config.lidar, reply_timeout_s,
                                 stop)
            log.info("robots on ROS 2 (%s keys, domain %d): /<robot>/odom, scan, cmd_vel",
                     ros2.keys, ros2.domain)
            tick_wall_s = None if lockstep else config.dt_s / scenario.speed
            end = run_ros_loop(stepper, on_ros, agents, coordinator, tick_wall_s, stop.is_set,
                               after_tick)
            agents.waited_s += on_ros.waited_s
            on_ros.close()
        wall = time.monotonic() - started
        events = sum(stepper.asked.values())
        answers = events if ros2 is None else stepper.tick  # ROS 2: one command a tick
        log.info("run over at tick %d (%s): %.1f s wall, %.1fx real time; %d events, "
                 "%.2f ms waiting per answer; %d batches, %.2f ms waiting per ack; "
                 "%d contacts%s", stepper.tick, end, wall, stepper.sim.t / max(wall, 1e-9),
                 events, 1e3 * agents.waited_s / max(answers, 1), coordinator.batches,
                 1e3 * coordinator.waited_s / max(coordinator.batches, 1),
                 len(stepper.sim.collisions), contact_summary(stepper.sim.collisions))
        coordinator.send(stepper.take_batch(final=True))  # (4)
        token.undeclare()
        done.undeclare()
        for s in [*agents.subs, coordinator.sub, coordinator.alive_sub]:
            s.undeclare()
    return 0


class NoCoordinator:
    """A CoordinatorPort for robots that do not report to the coordinator."""

    def send(self, msg: bus.TrajectoryMsg) -> None:
        pass

    def ack(self, tick: int) -> bus.AckMsg | None:
        return None


class EveryoneThere:
    """The agents as a robot knows them: not at all (commands come or they do not)."""

    def is_alive(self, robot: str) -> bool:
        return True

    def gone(self) -> list[str]:
        return []


def run_ros_robots(scenario: FleetScenario, connect: list[str], stop: threading.Event,
                   reply_timeout_s: float = REPLY_TIMEOUT_S) -> int:
    """``fleet sim --robots-only``: the scenario's robots as ROS 2 robots and nothing
    else, a stand-in for real robots or another simulator: odometry, scans and cmd_vel
    on the bus, paced at the scenario's speed (1x when it is ``max``), no fleet keys
    (no coordinator, no token, no end of run); a robot stands until it is commanded.
    Runs until a signal."""
    occ = load_map(scenario.map)
    robots = scenario.robot_ids
    ros2 = scenario.ros2 or Ros2Settings()
    config = sim_config(scenario.sim)
    if config.lidar is None:
        config = replace(config, lidar=ROS_LIDAR)
    sim = Simulator(occ, {r: SimRobot(scenario.robot_radius_m) for r in robots}, config)
    starts = {r: scenario.start(r) for r in robots}
    stepper = FleetStepper(sim, starts, scenario.seed, counts_answers=False)
    speed = scenario.speed or 1.0
    session = bus.open_client(connect, stop, log, what="the router")
    if session is None:
        return 130
    with session:
        on_ros = RobotsOnRos(session, ros2, robots, starts, config.lidar, reply_timeout_s,
                             stop)
        log.info("%d ROS 2 robots (%s keys, domain %d) at %gx real time", len(robots),
                 ros2.keys, ros2.domain, speed)
        clock = SimClock(speed)
        end = run_ros_loop(stepper, on_ros, EveryoneThere(), NoCoordinator(),
                           config.dt_s / speed, stop.is_set,
                           lambda s: clock.wait_until(s.sim.t))
        log.info("robots stopped at t=%.1f s (%s); %d contacts", sim.t, end,
                 len(sim.collisions))
        on_ros.close()
    return 0
