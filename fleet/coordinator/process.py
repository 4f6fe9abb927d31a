"""The coordinator process (the zenoh router): a thin shell over the pure policy.

Callbacks decode and validate every message (a bad one is logged and dropped) and hand
it, under one lock, to ``fleet.coordinator.coordinator_policy.CoordinatorPolicy``.

Recipe: (1) load map and scenario, lay the world, make the policy (it
splits the floor) (2) serve assignments, the coverage map and the trajectory history
(3) hear intents (4) for each trajectory batch: wait for the intents it counts, let the
policy act, publish its ack (5) publish progress, then the end (6) write the run record.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque

import numpy as np
import zenoh

from fleet import bus
from fleet.coordinator.coordinator_policy import CoordinatorPolicy
from fleet.core.fleet_scenario import FleetScenario
from fleet.core.fleet_world import build_world
from fleet.core.maps import load_map

log = logging.getLogger("fleet")
PROGRESS_EVERY_S = 0.2  # wall seconds between progress messages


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
    state = threading.Lock()  # the policy; zenoh callbacks never wait long for it
    mail = threading.Condition()  # what the callbacks hand the main loop
    inbox: deque[bus.IntentMsg | bus.TrajectoryMsg] = deque()
    heard = dict.fromkeys(robots, 0)  # intents heard per robot (their seq)
    final = threading.Event()
    sim_gone = threading.Event()
    ctx = bus.FleetContext(frozenset(robots), world.n_cells)  # what a message must agree with
    with zenoh.open(bus.session_config("router", listen=listen)) as session:
        assign_pubs = {r: bus.publisher(session, bus.assign_key(f, r)) for r in robots}
        ack_pub = bus.publisher(session, bus.key(f, "sim", "ack"))
        map_pub = session.declare_publisher(bus.key(f, "coverage", "map"))
        progress_pub = session.declare_publisher(bus.key(f, "progress"))
        done_pub = bus.publisher(session, bus.key(f, "done"), express=False)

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
            with state:
                if r in robots:
                    query.reply(bus.assign_key(f, r), assignment(r).encode())

        def on_map_query(query) -> None:
            with state:
                query.reply(bus.key(f, "coverage", "map"), snapshot().encode())

        def on_history_query(query) -> None:
            """Every trajectory row so far, so a late viewer catches up."""
            with state:
                reply = bus.TrajectoryMsg(tick=0, rows={r: list(v) for r, v in
                                                        policy.rows.items()})
            query.reply(bus.key(f, "sim", "history"), reply.encode())

        # The router runs in this process: a callback that waited for the main loop would
        # hold up the messages routed behind it, so callbacks only decode and post.
        def post(msg) -> None:
            with mail:
                inbox.append(msg)
                mail.notify()

        def on_intent(sample) -> None:  # (3)
            msg = bus.decode_sample(sample, bus.IntentMsg, log, ctx)
            if msg is not None and msg.robot in heard:
                post(msg)

        def on_trajectory(sample) -> None:
            msg = bus.decode_sample(sample, bus.TrajectoryMsg, log, ctx)
            if msg is not None and msg.final:
                final.set()
            elif msg is not None:
                post(msg)

        def on_sim_alive(sample) -> None:
            if sample.kind == zenoh.SampleKind.DELETE:
                with mail:
                    sim_gone.set()
                    mail.notify()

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
        batches: deque[tuple[float, bus.TrajectoryMsg]] = deque()  # (arrival, batch)
        held: list[bus.IntentMsg] = []  # intents newer than the batches heard so far

        def counted(batch: bus.TrajectoryMsg) -> bool:
            """Every intent the batch counts has been heard (the lockstep barrier)."""
            return all(heard[r] >= n for r, n in batch.seen.items()
                       if r in heard and r not in batch.lost)

        while not stop.is_set():
            with mail:
                mail.wait_for(lambda: inbox or stop.is_set() or sim_gone.is_set(),
                              timeout=PROGRESS_EVERY_S)
                items = list(inbox)
                inbox.clear()
            for msg in items:
                if isinstance(msg, bus.IntentMsg):
                    heard[msg.robot] = max(heard[msg.robot], msg.seq)
                    held.append(msg)
                else:
                    batches.append((time.monotonic(), msg))
            if sim_gone.is_set() and not batches:
                reason = "simulator lost"
                log.error("the simulator is gone")
                break
            ack = None
            if batches:  # (4)
                arrived, batch = batches[0]
                late = time.monotonic() - arrived > bus.BARRIER_TIMEOUT_S
                if late:
                    log.warning("tick %d: intents the batch counts did not come in %.0f s",
                                batch.tick, bus.BARRIER_TIMEOUT_S)
                if counted(batch) or late:
                    batches.popleft()
                    # The policy sees what the batch counts and nothing newer: the
                    # simulator goes on while it decides.
                    due = [m for m in held if m.seq <= batch.seen.get(m.robot, 0)]
                    held[:] = [m for m in held if m.seq > batch.seen.get(m.robot, 0)]
                    with state:
                        for msg in due:
                            policy.on_intent(msg)
                        ack = policy.on_batch(batch)
            if ack is not None:
                ack_pub.put(ack.encode())
                for r in ack.assignments:
                    assign_pubs[r].put(assignment(r).encode())
            for line in policy.log[logged:]:
                log.info("%s", line)
            logged = len(policy.log)
            if ack is not None and ack.end:
                reason = ack.end
                break
            if time.monotonic() - last_progress > PROGRESS_EVERY_S:  # (5)
                last_progress = time.monotonic()
                with state:
                    map_pub.put(snapshot().encode())
                    progress_pub.put(bus.ProgressMsg(
                        t=policy.t, coverage_pct=policy.book.coverage_pct,
                        covered=int(policy.book.covered.sum()), n_cells=world.n_cells,
                        robots={r: bus.RobotProgress(mode=policy.mode(r),
                                                     alive=r in policy.book.alive)
                                for r in robots}).encode())
        done_pub.put(bus.DoneMsg(reason=reason, t=policy.t).encode())
        log.info("t=%.1f run over: %s", policy.t, reason)
        final.wait(5.0)  # the simulator's last rows
        with state:
            write_record(world, {r: np.array(v, dtype=float).reshape(-1, 4)
                                 for r, v in policy.rows.items()},
                         policy.book, reason == "complete", policy.t)  # (6)
        ready.undeclare()
        for s in subs:
            s.undeclare()
    return 0 if reason == "complete" else 1
