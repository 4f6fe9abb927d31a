"""The robot agent process: an ``AgentBrain`` wired to the bus.

Recipe: (1) lay the world from the scenario (2) subscribe: its base's events (on the
body link when it has one: see ``run_agent``), peers' intents, the coordinator's acks,
the end (3) wait for the coordinator's ready token,
fetch the region and the coverage so far, declare its liveliness token (4) answer each
event: wait for the peer intents and acks the event counts (``seen``, ``acked``; see
``fleet.bus``), apply them and nothing newer, decide, publish the route, then the intent
(the simulator goes on while the peers take the intent in: their barriers wait for it).

An event whose barrier is already met (in lockstep, nearly always: a peer's intent
leaves right after its route, and the event that counts it needs the simulator's round
trip first) is answered on the callback thread that brought it; any other
goes to the main thread, which waits for it, so a callback never waits for a message
that has to come through a callback.  Bad messages are logged and dropped.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import math
import queue
import threading
import time

import zenoh

from fleet import bus
from fleet.core.controller import ControllerParams
from fleet.core.fleet_scenario import FleetScenario
from fleet.core.fleet_world import build_world
from fleet.core.maps import load_map
from fleet.core.robot_base import BaseParams, EventKind
from robot_agent.answer import apply_ack, apply_intent, respond
from robot_agent.brain import AgentBrain
from robot_agent.ros_driver import RosDriver, RosRobot

log = logging.getLogger("robot_agent")
# Intents kept to send again when a restarted coordinator (the router) comes back: those
# in flight when it died were lost on the way to it and to the peers (who take each once).
RESEND_INTENTS = 256


class SentIntents:
    """The intents this agent sent, kept to send again when the coordinator is back: the
    last RESEND_INTENTS before it went away (in flight when a restarted router died, or
    sent within the lease of a cut link), and every one while it was away (a robot cut
    off from the fleet that swept on by its body link)."""

    def __init__(self, keep: int = RESEND_INTENTS) -> None:
        self.keep = keep
        self.lock = threading.Lock()
        self.items: collections.deque[bytes] = collections.deque()
        self.away = False

    def add(self, payload: bytes) -> None:
        with self.lock:
            self.items.append(payload)
            while not self.away and len(self.items) > self.keep:
                self.items.popleft()

    def went_away(self) -> None:
        with self.lock:
            self.away = True

    def back(self) -> list[bytes]:
        """What to send again now; from now on only the recent ones are kept."""
        with self.lock:
            out = list(self.items)
            self.away = False
            while len(self.items) > self.keep:
                self.items.popleft()
            return out


class Inbox:
    """Peer intents and acks held until an event counts them, in the order the loop
    made them: everything of tick j before the events of tick j (acks of tick j come
    before the events of tick j; intents of tick j from robots asked earlier in it)."""

    def __init__(self, brain: AgentBrain, ranks: dict[str, int]) -> None:
        self.brain = brain
        self.ranks = ranks
        self.lock = threading.Condition()
        self.intents: list[bus.IntentMsg] = []
        self.acks: list[bus.AckMsg] = []
        self.heard = dict.fromkeys(ranks, 0)
        self.last_ack = -1
        # Messages come again after a coordinator restart (agents send their recent
        # intents again, the coordinator its last ack): each is taken once, and an
        # intent older than what was applied gives only its covered cells.
        self.applied = dict.fromkeys(ranks, 0)  # the highest seq applied per robot
        self.late: list[bus.IntentMsg] = []
        self.recent_acks: collections.deque[bus.AckMsg] = collections.deque(maxlen=8)
        # Peers whose tokens are gone: what they did not send will not come (one killed
        # between its route and its intent), so no event waits for it.
        self.gone: set[str] = set()
        # Cut off from the coordinator (the router) with the base still there (a body
        # link): nothing an event counts will come; what comes later is taken then.
        self.cut_off = False

    def fleet_there(self, there: bool) -> None:
        with self.lock:
            self.cut_off = not there
            self.lock.notify_all()

    def peer_alive(self, robot: str, there: bool) -> None:
        with self.lock:
            (self.gone.discard if there else self.gone.add)(robot)
            self.lock.notify_all()

    def add(self, msg: bus.IntentMsg | bus.AckMsg) -> None:
        with self.lock:
            if isinstance(msg, bus.AckMsg):
                if msg in self.recent_acks:
                    return  # the same ack again
                self.recent_acks.append(msg)
                self.acks.append(msg)
                self.last_ack = max(self.last_ack, msg.tick)
            elif msg.seq <= self.applied[msg.robot]:
                self.late.append(msg)
            elif msg not in self.intents:  # by content: a forged one shuts nothing out
                self.intents.append(msg)
                self.heard[msg.robot] = max(self.heard[msg.robot], msg.seq)
            self.lock.notify_all()

    def forget_missed(self, event: bus.EventMsg) -> None:
        """This robot was lost and is back: the peer intents and acks sent while it was
        away (frozen, or cut off) will not come; take what comes from now on (its region
        and its peers' coverage come from the coordinator's queryables)."""
        with self.lock:
            for r, n in event.seen.items():
                if r in self.heard:
                    self.heard[r] = max(self.heard[r], n)
            self.last_ack = max(self.last_ack, event.acked)

    def ready(self, event: bus.EventMsg) -> bool:
        """Everything ``event`` counts has been heard (or cannot come)."""
        return self.cut_off or (self.last_ack >= event.acked and all(
            self.heard.get(r, 0) >= n or r in self.gone for r, n in event.seen.items()
            if r != self.brain.robot))

    def apply_until(self, event: bus.EventMsg, stop: threading.Event) -> None:
        """Wait for what ``event`` counts, then apply it (and nothing newer).  An event
        without a barrier (a real robot's driver: no ``seen``, ``acked`` -1) takes
        everything heard so far."""
        me = self.brain.robot
        acked = event.acked if event.acked >= 0 else math.inf
        seen = event.seen

        def limit(robot: str) -> float:
            return seen.get(robot, 0) if seen else math.inf

        def complete() -> bool:
            return stop.is_set() or self.ready(event)

        with self.lock:
            if not self.lock.wait_for(complete, timeout=bus.BARRIER_TIMEOUT_S):
                log.warning("%s: tick %d: messages the event counts did not come in %.0f s",
                            me, event.tick, bus.BARRIER_TIMEOUT_S)
            due_acks = [a for a in self.acks if a.tick <= acked]
            due = [i for i in self.intents if i.seq <= limit(i.robot)]
            self.acks = [a for a in self.acks if a.tick > acked]
            self.intents = [i for i in self.intents if i.seq > limit(i.robot)]
            late, self.late = self.late, []
            for i in due:
                self.applied[i.robot] = max(self.applied[i.robot], i.seq)
        for msg in late:  # where that peer was is old news; what it covered is not
            if self.brain.world.claims_near(msg.covered, (msg.x, msg.y)):
                self.brain.merge_coverage(msg.covered)
            else:
                self.refused(msg)
        # An ack of tick j takes effect before the intents of tick j (see the class doc).
        items = [((a.tick, 0, 0), a) for a in due_acks] + \
                [((i.tick, 1, i.seq), i) for i in due]
        for _key, msg in sorted(items, key=lambda item: item[0]):
            if isinstance(msg, bus.AckMsg):
                apply_ack(self.brain, msg)
            elif not apply_intent(self.brain, msg, self.ranks[msg.robot]):
                self.refused(msg)

    def refused(self, msg: bus.IntentMsg) -> None:
        log.warning("%s: refused an intent of %s: %d cells claimed far from (%.2f, %.2f) m",
                    self.brain.robot, msg.robot, len(msg.covered), msg.x, msg.y)


def run_agent(scenario: FleetScenario, robot: str, connect: list[str],
              stop: threading.Event, ros: RosRobot | None = None,
              tls: bus.Tls | None = None, body: list[str] | None = None) -> int:
    """Plan and drive ``robot`` until the run is over; ``ros``: the robot is a ROS 2
    robot, driven from this process (``robot_agent.ros_driver``) instead of by a base
    on the event and route keys; ``tls``: the robot's certificate (a fleet on mutual
    TLS); ``body``: the endpoints of the simulator's body link (``fleet sim
    --body-listen``), where this agent takes its events and sends its routes, as on a
    real robot whose base is inside it: cut off from the fleet, it sweeps on from what
    it knew and sends its claims when the fleet is back."""
    f = scenario.fleet
    if robot not in scenario.robots:
        raise ValueError(f"robot {robot!r} is not in the scenario ({', '.join(scenario.robots)})")
    if body and ros is not None:
        raise ValueError("a ROS 2 robot's base runs in its agent: it takes no body link")
    occ = load_map(scenario.map)  # (1)
    first = scenario.start(scenario.robot_ids[0])
    world = build_world(occ, scenario.robot, (first[0], first[1]))
    ranks = {r: i for i, r in enumerate(scenario.robot_ids)}
    brain = AgentBrain(world, robot, ranks[robot], rule=scenario.rule)
    inbox = Inbox(brain, ranks)
    ctx = bus.FleetContext(frozenset(scenario.robot_ids), world.n_cells)
    events: queue.Queue[tuple[float, bus.EventMsg]] = queue.Queue()
    session = bus.open_client(connect, stop, log, tls=tls)
    if session is None:
        return 130  # stopped before the coordinator was there
    base_link = session
    if body:
        base_link = bus.open_client(body, stop, log, what="the robot's body link")
        if base_link is None:
            session.close()
            return 130
    with session, base_link if body else contextlib.nullcontext():
        route_pub = bus.publisher(base_link, bus.robot_key(f, robot, "route"))
        intent_pub = bus.publisher(session, bus.robot_key(f, robot, "intent"))

        work = threading.Lock()  # one decision at a time, in the order events came
        recent = SentIntents()
        refresh = threading.Event()  # back from a cut: fetch region and coverage
        stats = {"spent": 0.0, "turnaround": 0.0, "answered": 0, "queued": 0, "waited": 0,
                 "gave_up": 0}

        def answer(heard_at: float, event: bus.EventMsg) -> None:
            """(4) Decide on an event and publish the route, then the intent."""
            if event.kind == EventKind.REJOINED:  # (main thread) start afresh
                log.info("%s: counted as lost and back: fetching its region and the "
                         "coverage so far", robot)
                inbox.forget_missed(event)
                fetch_assignment()
                fetch_coverage()
            inbox.apply_until(event, stop)
            t0 = time.perf_counter()
            intent, route = respond(brain, event)
            stats["spent"] += time.perf_counter() - t0
            payload = intent.encode()
            recent.add(payload)
            with contextlib.suppress(zenoh.ZError):  # the session closes: the run is over
                route_pub.put(route.encode())
                intent_pub.put(payload)
            stats["turnaround"] += time.perf_counter() - heard_at
            stats["answered"] += 1
            n = stats["answered"]
            if n % 500 == 0:
                log.info("%s: %d events (%d waited for peers), %.3f ms deciding, %.3f ms from "
                         "event to answer", robot, n, stats["waited"], 1e3 * stats["spent"] / n,
                         1e3 * stats["turnaround"] / n)
            gave_up = sum(brain.given_up.values())
            if gave_up > stats["gave_up"]:
                stats["gave_up"] = gave_up
                log.info("%s: t=%.1f completion points given up: %s", robot, event.t,
                         ", ".join(f"{n} {why}" for why, n in brain.given_up.items() if n))

        def on_event(sample) -> None:
            msg = bus.decode_sample(sample, bus.EventMsg, log, ctx)
            if msg is None or msg.robot != robot:
                return
            heard_at = time.perf_counter()
            # In lockstep what an event counts has nearly always come before it: answer
            # here, saving the hand-over to the main thread.  An event that must wait
            # goes to the main thread, so no callback ever waits.
            with work:
                if stats["queued"] == 0 and inbox.ready(msg) and \
                        msg.kind != EventKind.REJOINED:  # that one fetches: main thread
                    answer(heard_at, msg)
                    return
                stats["queued"] += 1
                stats["waited"] += 1
                events.put((heard_at, msg))

        def on_intent(sample) -> None:
            msg = bus.decode_sample(sample, bus.IntentMsg, log, ctx)
            if msg is not None and msg.robot != robot:  # the context checked the fleet
                inbox.add(msg)

        def on_ack(sample) -> None:
            msg = bus.decode_sample(sample, bus.AckMsg, log, ctx)
            if msg is not None:
                inbox.add(msg)
                if driver is not None and (robot in msg.assignments or robot in msg.visits):
                    driver.news()

        def decide(event: bus.EventMsg) -> bus.RouteMsg:
            """A ROS 2 robot's event, answered in its driver's thread."""
            with work:
                inbox.apply_until(event, stop)  # no barrier: everything heard so far
                intent, route = respond(brain, event)
                payload = intent.encode()
                recent.add(payload)
                with contextlib.suppress(zenoh.ZError):
                    intent_pub.put(payload)
                return route

        coordinator = {"there": False}  # its token seen once (away: ``recent.away``)

        def on_coordinator(sample) -> None:
            """The coordinator's token: when it comes back after being away (restarted
            from its journal, or a cut link healed), send the recent intents again (and
            every one since it went away); with a body link, what the acks said while
            it was away is fetched."""
            if sample.kind != zenoh.SampleKind.PUT:
                if coordinator["there"]:
                    recent.went_away()
                if body:
                    log.warning("%s: cut off from the coordinator; sweeping on from what "
                                "it knew", robot)
                    inbox.fleet_there(False)
                return
            coordinator["there"] = True
            if recent.away:
                again = recent.back()
                log.info("%s: the coordinator is back; sending %d recent intents again",
                         robot, len(again))
                with contextlib.suppress(zenoh.ZError):
                    for payload in again:
                        intent_pub.put(payload)
                if body:
                    inbox.fleet_there(True)
                    refresh.set()

        def on_done(sample) -> None:
            if bus.decode_sample(sample, bus.DoneMsg, log) is not None:
                stop.set()

        def on_peer_alive(sample) -> None:
            with contextlib.suppress(bus.MessageError):
                inbox.peer_alive(bus.robot_of(str(sample.key_expr)),
                                 sample.kind == zenoh.SampleKind.PUT)

        def fetch_assignment() -> None:
            for reply in session.get(bus.assign_key(f, robot)):
                msg = bus.decode_sample(reply.ok, bus.AssignmentMsg, log, ctx) \
                    if reply.ok else None
                if msg is not None and msg.robot == robot:
                    brain.assign(msg.cells, msg.revision)

        def fetch_coverage() -> None:
            for reply in session.get(bus.key(f, "coverage", "map")):
                msg = bus.decode_sample(reply.ok, bus.CoverageMapMsg, log, ctx) \
                    if reply.ok else None
                if msg is not None:
                    brain.merge_coverage(msg.cells)

        driver = None
        if ros is not None:
            params = BaseParams(ControllerParams(dt_s=scenario.sim.dt_s,
                                                 reverse_max_m=ros.settings.reverse_max_m),
                                radius_m=scenario.robot_radius_m)
            driver = RosDriver(session, robot, ros, occ, params, decide, stop)
        subs = [  # (2)
            base_link.declare_subscriber(bus.robot_key(f, robot, "event"), on_event),
            session.declare_subscriber(bus.key(f, "robot", "*", "intent"), on_intent),
            session.declare_subscriber(bus.key(f, "sim", "ack"), on_ack),
            session.declare_subscriber(bus.key(f, "done"), on_done),
            session.liveliness().declare_subscriber(bus.alive_key(f, "coordinator"),
                                                    on_coordinator, history=True),
            session.liveliness().declare_subscriber(bus.key(f, "alive", "agent", "*"),
                                                    on_peer_alive),
        ]
        if not bus.wait_for_token(session, bus.alive_key(f, "coordinator"), 60.0):  # (3)
            log.error("%s: no coordinator on %s after 60 s", robot, connect)
            return 2
        fetch_assignment()
        fetch_coverage()
        tokens = [link.liveliness().declare_token(bus.alive_key(f, "agent", robot))
                  for link in ((session, base_link) if body else (session,))]
        log.info("%s ready (%d cells)", robot, int(brain.mine.sum()))
        if driver is not None:
            log.info("%s: ROS 2 robot at %s (%s keys, domain %d)", robot, ros.namespace,
                     ros.settings.keys, ros.settings.domain)
            driver.start()
        while not stop.is_set():
            if refresh.is_set():
                refresh.clear()
                with work:
                    fetch_assignment()
                    fetch_coverage()
            try:
                heard_at, event = events.get(timeout=0.1)
            except queue.Empty:
                continue
            with work:
                answer(heard_at, event)
                stats["queued"] -= 1
        if driver is not None:
            driver.close()
        for token in tokens:
            token.undeclare()
        for s in subs:
            s.undeclare()
    return 0
