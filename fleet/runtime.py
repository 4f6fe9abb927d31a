"""The fleet's processes on the bus: coordinator (zenoh router) and simulator.

Both are thin shells over pure cores (``fleet.coverage_book``, ``fleet.simulator``):
callbacks decode and validate every message (a bad one is logged and dropped), take
one lock, and update the core; the main loop does the timed work.

Coordinator recipe: (1) load map and scenario (2) decompose the floor into regions
(3) serve and publish assignments (4) host the coverage map: merge deltas, publish
snapshots, answer queries (5) watch liveliness: a lost agent's cells go to the others,
an idle one gets part of the remaining work (6) when every cell is covered, hand out
floor-completion points, then announce completion (7) write the run record.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
import zenoh

from fleet import bus
from fleet.completion_book import CompletionBook, completion_book
from fleet.coverage_book import CoverageBook
from fleet.fleet_loop import REBALANCE_COOLDOWN_S
from fleet.fleet_scenario import FleetScenario
from fleet.fleet_world import build_world
from fleet.maps import load_map
from fleet.scenario import sim_config_from_dict
from fleet.sim_clock import SimClock
from fleet.simulator import SimRobot, Simulator

log = logging.getLogger("fleet")
TRAJECTORY_BATCH_TICKS = 20  # the simulator sends the coordinator its rows every 1 s
# A live agent that has not answered a tick after this long stands still for it.  Long:
# a dead or frozen agent is dropped by its liveliness lease (3 s) well before, and a
# timeout under load (a lazy numba compile on a busy machine) would break lockstep.
REPLY_TIMEOUT_S = 30.0
ACK_TIMEOUT_S = 60.0  # completion points on a big map take a while; beyond this, go on
STALL_S = 300.0  # sim seconds without new coverage, everyone waiting: the run is stuck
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


def run_coordinator(scenario: FleetScenario, listen: list[str], stop: threading.Event,
                    write_record) -> int:
    """Coordinate a fleet until completion, ``stop`` or the sim-time limit; 0 when complete."""
    f = scenario.fleet
    occ = load_map(scenario.map)  # (1)
    first = scenario.start(scenario.robot_ids[0])
    world = build_world(occ, scenario.robot, (first[0], first[1]))
    robots = scenario.robot_ids
    book = CoverageBook(world, robots, scenario.method)
    lock = threading.Lock()
    rows: dict[str, list[tuple[float, float, float, float]]] = {r: [] for r in robots}
    last_t: dict[str, float] = {}
    modes: dict[str, bus.IntentMsg] = {}
    positions = {r: world.cell_of(*scenario.start(r)[:2]) for r in robots}
    book.partition(positions)  # (2)
    with zenoh.open(bus.session_config("router", listen=listen)) as session:
        pubs = {r: session.declare_publisher(bus.assign_key(f, r), congestion_control=BLOCK,
                                             express=True) for r in robots}
        # Everything an agent must see before the next state is express, like the states
        # themselves: a batched message could be overtaken by an express one.
        visits_pubs = {r: session.declare_publisher(bus.visits_key(f, r),
                                                    congestion_control=BLOCK, express=True)
                       for r in robots}
        map_pub = session.declare_publisher(bus.key(f, "coverage", "map"))
        progress_pub = session.declare_publisher(bus.key(f, "progress"))
        done_pub = session.declare_publisher(bus.key(f, "done"), congestion_control=BLOCK)
        ack_pub = session.declare_publisher(bus.key(f, "sim", "ack"), congestion_control=BLOCK,
                                            express=True)

        def assignment(r: str) -> bus.AssignmentMsg:
            return bus.AssignmentMsg(r, book.revision, book.cells_of(r))

        def publish_assignments() -> None:
            for r in robots:
                if r in book.alive:
                    pubs[r].put(assignment(r).encode())

        def on_assign_query(query) -> None:  # (3)
            try:
                r = bus.robot_of(str(query.key_expr))
            except bus.MessageError:
                return
            with lock:
                if r in robots:
                    query.reply(bus.assign_key(f, r), assignment(r).encode())

        def snapshot() -> bus.CoverageMapMsg:
            t = max(last_t.values(), default=0.0)
            return bus.CoverageMapMsg(world.n_cells, [int(c) for c in np.nonzero(book.covered)[0]],
                                      t)

        def on_map_query(query) -> None:
            with lock:
                query.reply(bus.key(f, "coverage", "map"), snapshot().encode())

        def on_history_query(query) -> None:
            """Every trajectory row so far, so a late viewer catches up."""
            with lock:
                history = {r: [list(row) for row in v] for r, v in rows.items()}
                reply = bus.TrajectoryMsg(last_tick[0], history, False)
            query.reply(bus.key(f, "sim", "history"), reply.encode())

        def on_delta(sample) -> None:  # (4)
            msg = bus.decode_sample(sample, bus.CoverageDeltaMsg, log)
            if msg is not None:
                with lock:
                    book.merge(msg.cells)

        visits: list[CompletionBook | None] = [None]  # (6), once every cell is covered

        def publish_visits() -> None:
            for r in robots:
                if r in book.alive:
                    visits_pubs[r].put(bus.VisitsMsg(r, visits[0].points_of(r).tolist()).encode())

        final = threading.Event()
        batches = threading.Condition(lock)
        pending_ticks: list[int] = []  # batches to act on and ack, in arrival order
        last_tick = [0]

        def on_trajectory(sample) -> None:
            msg = bus.decode_sample(sample, bus.TrajectoryMsg, log)
            if msg is None:
                return
            with batches:
                pending_ticks.append(msg.tick)
                last_tick[0] = max(last_tick[0], msg.tick)
                batches.notify()
                for r, good in bus.trajectory_rows(msg).items():
                    if r not in rows:
                        continue
                    rows[r].extend(good)
                    if visits[0] is not None and good:
                        visits[0].passed(np.array(good)[:, 1:3])
                    if good:
                        last_t[r] = good[-1][0]
                        cell = world.cell_of(good[-1][1], good[-1][2])
                        if cell >= 0:
                            positions[r] = cell
            if msg.final:
                final.set()

        def on_intent(sample) -> None:
            msg = bus.decode_sample(sample, bus.IntentMsg, log)
            if msg is not None and msg.robot in rows:
                with lock:
                    modes[msg.robot] = msg
                    if msg.cell >= 0:
                        positions[msg.robot] = msg.cell

        lost: list[str] = []

        def on_alive(sample) -> None:  # (5)
            if sample.kind != zenoh.SampleKind.DELETE:
                return
            try:
                r = bus.robot_of(str(sample.key_expr))
            except bus.MessageError:
                return
            with lock:
                lost.append(r)

        subs = [
            session.declare_queryable(bus.key(f, "assign", "*"), on_assign_query),
            session.declare_queryable(bus.key(f, "coverage", "map"), on_map_query),
            session.declare_queryable(bus.key(f, "sim", "history"), on_history_query),
            session.declare_subscriber(bus.key(f, "coverage", "delta"), on_delta),
            session.declare_subscriber(bus.key(f, "sim", "trajectory"), on_trajectory),
            session.declare_subscriber(bus.key(f, "robot", "*", "intent"), on_intent),
            session.liveliness().declare_subscriber(bus.key(f, "alive", "agent", "*"), on_alive),
        ]
        ready = session.liveliness().declare_token(bus.alive_key(f, "coordinator"))
        log.info("coordinator ready: %d cells, %d robots", world.n_cells, len(robots))
        completing_t = None  # sim time the completion points went out
        progress_mark = [0, 0.0]  # covered cells, sim time they were reached
        last_rebalance = -np.inf
        last_publish = 0.0
        reason = "stopped"

        def decide(t: float) -> str | None:
            """One decision step at sim time t (a batch boundary); the end reason or None."""
            nonlocal completing_t, last_rebalance
            for r in lost:
                if r in book.alive:
                    # Where the body may be: last seen, last cell, the cell it headed for.
                    body = [positions.get(r, -1)]
                    if r in modes:
                        body += [modes[r].cell, *modes[r].next]
                    book.robot_lost(r, {k: v for k, v in positions.items() if k != r}, body,
                                    tuple(rows[r][-1][1:3]) if rows[r] else None)
                    log.info("t=%.1f %s lost: its cells go to the others", t, r)
                    publish_assignments()
                    here = {o: np.array(rows[o][-1][1:3]) for o in book.alive if rows[o]}
                    if visits[0] is not None and visits[0].robot_lost(r, world, here):
                        publish_visits()
            lost.clear()
            alive = [r for r in robots if r in book.alive]
            idle = [r for r in alive if modes.get(r) is not None and modes[r].mode == "idle"
                    and modes[r].visits == 0]
            cooled = t - last_rebalance >= REBALANCE_COOLDOWN_S
            if idle and cooled and completing_t is None and book.rebalance_if_idle(positions):
                last_rebalance = t
                publish_assignments()
            here = {r: np.array(rows[r][-1][1:3]) for r in alive if rows[r]}
            if idle and cooled and completing_t is not None and \
                    visits[0].reshare_if_idle(world, here, idle):
                last_rebalance = t
                publish_visits()
                log.info("t=%.1f completion points re-shared for %s", t, ", ".join(idle))
            if book.complete and completing_t is None:  # (6)
                completing_t = t
                visits[0] = completion_book(world, rows, alive)
                publish_visits()
                log.info("t=%.1f cells covered; %d completion points", t,
                         len(visits[0].points))
            if completing_t is not None and t > completing_t and all(
                    modes.get(r) is not None and modes[r].visits == 0
                    and modes[r].mode in ("idle", "waiting") for r in alive):
                return "complete"
            covered_now = int(book.covered.sum())
            if covered_now != progress_mark[0]:
                progress_mark[:] = [covered_now, t]
            elif completing_t is None and t - progress_mark[1] > STALL_S and all(
                    modes.get(r) is not None and modes[r].mode in ("waiting", "idle")
                    for r in alive):
                log.warning("t=%.1f no new coverage for %.0f s: %d cells unreachable",
                            t, STALL_S, world.n_cells - covered_now)
                return "stalled"
            if t >= scenario.max_sim_s:
                return "time limit"
            return None

        # Decisions happen only at batch boundaries, then the batch is acked: in lockstep
        # they take effect at a fixed tick whatever the machine load (see fleet.bus).
        while not stop.is_set():
            with batches:
                batches.wait_for(lambda: pending_ticks or stop.is_set(), timeout=0.2)
                ticks = pending_ticks[:]
                pending_ticks.clear()
                t = max(last_t.values(), default=0.0)
                end = decide(t) if ticks else None
                if end is None and time.monotonic() - last_publish > 0.2:
                    last_publish = time.monotonic()
                    map_pub.put(snapshot().encode())
                    progress_pub.put(bus.ProgressMsg(
                        t, book.coverage_pct, int(book.covered.sum()), world.n_cells,
                        {r: {"mode": modes[r].mode if r in modes else "starting",
                             "alive": r in book.alive} for r in robots}).encode())
            if end is not None:
                reason = end
                break
            for tick in ticks:
                ack_pub.put(bus.AckMsg(tick).encode())
        with lock:
            t = max(last_t.values(), default=0.0)
            done_pub.put(bus.DoneMsg(reason, t).encode())
            log.info("t=%.1f run over: %s", t, reason)
        final.wait(5.0)  # the simulator's last rows
        with lock:
            write_record(world, {r: np.array(v).reshape(-1, 4) for r, v in rows.items()},
                         book, reason == "complete", t)  # (7)
        ready.undeclare()
        for s in subs:
            s.undeclare()
    return 0 if reason == "complete" else 1


def run_sim(scenario: FleetScenario, connect: list[str], stop: threading.Event,
            reply_timeout_s: float = REPLY_TIMEOUT_S) -> int:
    """Simulate the fleet's robots on the bus until the coordinator says done."""
    f = scenario.fleet
    occ = load_map(scenario.map)
    robots = scenario.robot_ids
    sim = Simulator(occ, {r: SimRobot(scenario.robot_radius_m) for r in robots},
                    sim_config_from_dict(scenario.sim))
    states = sim.reset(scenario.seed, {r: scenario.start(r) for r in robots})
    lock = threading.Lock()
    got = threading.Condition(lock)
    commands: dict[str, bus.CommandMsg] = {}
    alive_agents: set[str] = set()
    acked = [-1]  # the last batch tick the coordinator has acted on
    current = [0]  # the tick whose commands are awaited
    done = threading.Event()
    with zenoh.open(bus.session_config("client", connect=connect)) as session:
        pubs = {r: session.declare_publisher(bus.state_key(f, r), congestion_control=BLOCK,
                                             express=True) for r in robots}

        def waiting_for() -> bool:
            """Some live agent has not answered the current tick yet."""
            return any(r in alive_agents and states[r].alive and
                       (r not in commands or commands[r].tick < current[0]) for r in robots)

        def on_cmd(sample) -> None:
            msg = bus.decode_sample(sample, bus.CommandMsg, log)
            if msg is not None and msg.robot in pubs:
                with got:
                    commands[msg.robot] = msg
                    if not waiting_for():  # wake the loop once, when the tick is complete
                        got.notify_all()

        def on_alive(sample) -> None:
            try:
                r = bus.robot_of(str(sample.key_expr))
            except bus.MessageError:
                return
            with got:
                if sample.kind == zenoh.SampleKind.PUT:
                    alive_agents.add(r)
                else:
                    alive_agents.discard(r)
                got.notify_all()

        def on_done(sample) -> None:
            if bus.decode_sample(sample, bus.DoneMsg, log) is not None:
                with got:
                    done.set()
                    got.notify_all()

        def on_ack(sample) -> None:
            msg = bus.decode_sample(sample, bus.AckMsg, log)
            if msg is not None:
                with got:
                    acked[0] = max(acked[0], msg.tick)
                    got.notify_all()

        subs = [
            session.declare_subscriber(bus.key(f, "sim", "ack"), on_ack),
            session.declare_subscriber(bus.key(f, "robot", "*", "cmd"), on_cmd),
            session.liveliness().declare_subscriber(bus.key(f, "alive", "agent", "*"),
                                                    on_alive, history=True),
            session.declare_subscriber(bus.key(f, "done"), on_done),
        ]
        token = session.liveliness().declare_token(bus.alive_key(f, "sim"))
        if not wait_for_token(session, bus.alive_key(f, "coordinator"), 60.0):
            log.error("no coordinator on %s after 60 s", connect)
            return 2
        deadline = time.monotonic() + 60.0
        with got:
            while not set(robots) <= alive_agents and time.monotonic() < deadline:
                got.wait(0.1)
        traj_pub = session.declare_publisher(bus.key(f, "sim", "trajectory"),
                                             congestion_control=BLOCK)
        batch: dict[str, list[list[float]]] = {r: [] for r in robots}

        def flush(tick: int, final: bool = False) -> None:
            traj_pub.put(bus.TrajectoryMsg(tick, {r: v for r, v in batch.items()},
                                           final).encode())
            for v in batch.values():
                v.clear()

        def wait_for_ack(tick: int) -> None:
            """Hold tick ``tick`` until the coordinator has acted on its batch."""
            until = time.monotonic() + ACK_TIMEOUT_S
            with got:
                while acked[0] < tick and not done.is_set() and not stop.is_set():
                    if time.monotonic() > until:
                        log.warning("tick %d: no ack from the coordinator in %.0f s; going on",
                                    tick, ACK_TIMEOUT_S)
                        return
                    got.wait(0.05)

        clock = SimClock(scenario.speed)
        tick = 0
        waited = waited_ack = 0.0
        started = time.monotonic()
        while not stop.is_set() and not done.is_set():
            if tick and tick % 2000 == 0:
                wall = time.monotonic() - started
                log.info("tick %d: %.2f ms per tick, %.2f ms waiting for agents, %.2f ms for "
                         "the coordinator, %.1fx real time", tick, 1e3 * wall / tick,
                         1e3 * waited / tick, 1e3 * waited_ack / tick, sim.t / wall)
            for r in robots:
                st = states[r]
                batch[r].append([st.t, st.x, st.y, st.theta])
            if tick % TRAJECTORY_BATCH_TICKS == 0:
                flush(tick)
                t_ack = time.monotonic()
                wait_for_ack(tick)
                waited_ack += time.monotonic() - t_ack
            for r in robots:
                st = states[r]
                near = st.nearest or (bus.NO_BODY, bus.NO_BODY)
                pubs[r].put(bus.RobotStateMsg(r, tick, st.t, st.x, st.y, st.theta, st.v,
                                              st.omega, st.alive, st.collisions,
                                              *near).encode())
            t_wait = time.monotonic()
            with got:
                current[0] = tick
                if scenario.speed is None:  # lockstep: every live agent answers this tick
                    until = time.monotonic() + reply_timeout_s
                    while time.monotonic() < until and not done.is_set() and waiting_for():
                        got.wait(0.05)
                    if waiting_for() and not done.is_set():
                        late = [r for r in robots if r in alive_agents and states[r].alive
                                and (r not in commands or commands[r].tick < tick)]
                        log.warning("tick %d: no command from %s in %.0f s; they stand still",
                                    tick, ", ".join(late), reply_timeout_s)
                step = {r: (m.v, m.omega) for r, m in commands.items()
                        if m.tick == tick or scenario.speed is not None}
            waited += time.monotonic() - t_wait
            states = sim.step(step)
            tick += 1
            clock.wait_until(sim.t)
        flush(tick, final=True)
        token.undeclare()
        for s in subs:
            s.undeclare()
    return 0

