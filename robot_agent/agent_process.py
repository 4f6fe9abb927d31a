"""The robot agent process: an ``AgentBrain`` wired to the bus.

It declares its liveliness token, waits for the coordinator's ready token, fetches its
region, and then answers every state of its robot with a command (same tick), its
newly covered cells and its intent.  Peers' intents and coverage deltas (applied at
the tick after theirs), the full coverage map on start, new assignments and completion
points update the brain.
Bad messages are logged and dropped.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time

import zenoh

from fleet import bus
from fleet.fleet_scenario import FleetScenario
from fleet.fleet_world import build_world
from fleet.maps import load_map
from fleet.runtime import BLOCK, wait_for_token
from robot_agent.brain import AgentBrain

log = logging.getLogger("robot_agent")


def run_agent(scenario: FleetScenario, robot: str, connect: list[str],
              stop: threading.Event) -> int:
    f = scenario.fleet
    if robot not in scenario.robots:
        raise ValueError(f"robot {robot!r} is not in the scenario ({', '.join(scenario.robots)})")
    occ = load_map(scenario.map)
    first = scenario.start(scenario.robot_ids[0])
    world = build_world(occ, scenario.robot, (first[0], first[1]))
    ranks = {r: i for i, r in enumerate(scenario.robot_ids)}
    brain = AgentBrain(world, robot, ranks[robot], rule=scenario.rule)
    lock = threading.Lock()
    done = threading.Event()
    with zenoh.open(bus.session_config("client", connect=connect)) as session:
        cmd_pub = session.declare_publisher(bus.cmd_key(f, robot), congestion_control=BLOCK,
                                            express=True)
        delta_pub = session.declare_publisher(bus.key(f, "coverage", "delta"),
                                              congestion_control=BLOCK, express=True)
        intent_pub = session.declare_publisher(bus.intent_key(f, robot),
                                               congestion_control=BLOCK, express=True)

        sent: list[tuple | None] = [None]
        lost: set[str] = set()
        spent = [0.0]

        # Peers' intents and deltas of tick j wait here until this agent's tick j + 1
        # (see fleet.bus): what the brain knows at a tick never depends on timing.
        pending: list[bus.IntentMsg | bus.CoverageDeltaMsg] = []

        def apply(msg: bus.IntentMsg | bus.CoverageDeltaMsg) -> None:
            if isinstance(msg, bus.CoverageDeltaMsg):
                brain.merge_coverage(msg.cells)
            else:
                brain.peer(msg.robot, msg.cell, msg.next[0] if msg.next else -1,
                           ranks.get(msg.robot, -1))

        def apply_pending(tick: int) -> None:
            keep = []
            for msg in pending:
                if msg.tick >= tick:
                    keep.append(msg)
                elif isinstance(msg, bus.CoverageDeltaMsg) or msg.robot not in lost:
                    apply(msg)
            pending[:] = keep

        def on_state(sample) -> None:
            msg = bus.decode_sample(sample, bus.RobotStateMsg, log)
            if msg is None or msg.robot != robot:
                return
            near = None if msg.near_dx >= bus.NO_BODY else (msg.near_dx, msg.near_dy)
            t0 = time.perf_counter()
            with lock:
                apply_pending(msg.tick)
                command, covered = brain.tick(msg.x, msg.y, msg.theta, msg.v, msg.omega,
                                              msg.collisions, near)
                spent[0] += time.perf_counter() - t0
                if msg.tick % 2000 == 0 and msg.tick:
                    log.info("%s: tick %d, planning and control %.3f ms per tick", robot,
                             msg.tick, 1e3 * spent[0] / msg.tick)
                intent = (max(brain.state.cell, 0), brain.heading_to, brain.mode,
                          len(brain.visits))
                with contextlib.suppress(zenoh.ZError):  # the session closes: the run is over
                    # Deltas and intents before the command: through the router they reach
                    # every peer before the state of the next tick does.
                    if covered:
                        delta_pub.put(bus.CoverageDeltaMsg(robot, msg.tick, covered).encode())
                    # Intents go out when they change (and every second, as a heartbeat).
                    if intent != sent[0] or msg.tick % 20 == 0:
                        sent[0] = intent
                        intent_pub.put(bus.IntentMsg(
                            robot, msg.tick, intent[0], [intent[1]] if intent[1] >= 0 else [],
                            intent[2], intent[3], msg.x, msg.y).encode())
                    cmd_pub.put(bus.CommandMsg(robot, msg.tick, *command).encode())

        def on_intent(sample) -> None:
            msg = bus.decode_sample(sample, bus.IntentMsg, log)
            if msg is None or msg.robot == robot or msg.robot not in ranks or msg.robot in lost:
                return
            with lock:
                pending.append(msg)

        def on_delta(sample) -> None:
            msg = bus.decode_sample(sample, bus.CoverageDeltaMsg, log)
            if msg is not None and msg.robot != robot:
                with lock:
                    pending.append(msg)

        def on_map(reply_sample) -> None:
            """The full map, asked for once on (re)start: a late agent catches up.  The
            periodic snapshots are not applied (they would arrive at no fixed tick)."""
            msg = bus.decode_sample(reply_sample, bus.CoverageMapMsg, log)
            if msg is not None:
                with lock:
                    brain.merge_coverage(msg.cells)

        def on_assign(sample) -> None:
            msg = bus.decode_sample(sample, bus.AssignmentMsg, log)
            if msg is not None and msg.robot == robot:
                with lock:
                    brain.assign(msg.cells, msg.revision)

        def on_peer_alive(sample) -> None:
            if sample.kind != zenoh.SampleKind.DELETE:
                return
            try:
                other = bus.robot_of(str(sample.key_expr))
            except bus.MessageError:
                return
            with lock:
                for msg in [m for m in pending if m.robot == other]:  # where it was last
                    pending.remove(msg)
                    apply(msg)
                old = brain.peers.get(other)
                if old is not None:  # its body stays where it stopped: a standing obstacle
                    # between its cell and the one it headed for (rank -1: both blocked)
                    brain.peer(other, old.cell, old.heading_to, -1)
                    lost.add(other)

        def on_visits(sample) -> None:
            msg = bus.decode_sample(sample, bus.VisitsMsg, log)
            if msg is not None and msg.robot == robot:
                with lock:
                    brain.visit(msg.points)

        def on_done(sample) -> None:
            if bus.decode_sample(sample, bus.DoneMsg, log) is not None:
                done.set()

        subs = [
            session.declare_subscriber(bus.state_key(f, robot), on_state),
            session.declare_subscriber(bus.key(f, "robot", "*", "intent"), on_intent),
            session.declare_subscriber(bus.key(f, "coverage", "delta"), on_delta),
            session.declare_subscriber(bus.assign_key(f, robot), on_assign),
            session.declare_subscriber(bus.visits_key(f, robot), on_visits),
            session.liveliness().declare_subscriber(bus.key(f, "alive", "agent", "*"),
                                                    on_peer_alive),
            session.declare_subscriber(bus.key(f, "done"), on_done),
        ]
        if not wait_for_token(session, bus.alive_key(f, "coordinator"), 60.0):
            log.error("%s: no coordinator on %s after 60 s", robot, connect)
            return 2
        for reply in session.get(bus.assign_key(f, robot)):
            if reply.ok is not None:
                on_assign(reply.ok)
        for reply in session.get(bus.key(f, "coverage", "map")):
            if reply.ok is not None:
                on_map(reply.ok)
        token = session.liveliness().declare_token(bus.alive_key(f, "agent", robot))
        log.info("%s ready (%d cells)", robot, int(brain.mine.sum()))
        while not stop.is_set() and not done.is_set():
            done.wait(0.1)
        token.undeclare()
        for s in subs:
            s.undeclare()
    return 0
