"""The coordinator process (the zenoh router): a thin shell over the pure policy.

Callbacks decode and validate every message (a bad one is logged and dropped) and only
post it to the main loop: the router runs in this process, and a callback that waited
would hold up the messages routed behind it.  The main loop feeds the lockstep barrier
(``fleet.coordinator.batch_barrier``) and, under one lock, the policy
(``fleet.coordinator.coordinator_policy.CoordinatorPolicy``).

Recipe (``CoordinatorProcess.run``): (1) load map and scenario, lay the world, make the
policy (it splits the floor) (2) serve assignments, the coverage map and the trajectory
history (3) hear intents and batches (4) for each batch: wait for the intents it counts,
let the policy act, journal what it took, publish its ack and the new regions (5)
publish progress (with ROS 2 robots also ``/coverage_map`` and ``/coverage_regions`` as
occupancy grids: ``fleet.ros2.grids``), then the end (6) write the run record.

A restarted coordinator (``--resume RUN_DIR``) first replays the run's journal
(``fleet.coordinator.journal``) into a fresh policy: the same state as the dead one's,
every acknowledged delta included.  The simulator sends its unacknowledged batch again
and agents their recent intents when it is back; what was taken is not taken twice.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np
import zenoh

from fleet import bus
from fleet.coordinator.access import fleet_access
from fleet.coordinator.batch_barrier import BatchBarrier
from fleet.coordinator.coordinator_policy import CoordinatorPolicy
from fleet.coordinator.fleet_record import contact_record
from fleet.coordinator.journal import Journal, read_journal, replay
from fleet.core.fleet_scenario import FleetScenario
from fleet.core.fleet_world import build_world
from fleet.core.maps import load_map
from fleet.core.run_record import JOURNAL_NAME  # in the run directory
from fleet.ros2.grids import coverage_values, grid_frame, region_values
from fleet.ros2.messages import RosCodec, RosType
from fleet.ros2.ros_bus import RosPublisher, RosTopics

log = logging.getLogger("fleet")
PROGRESS_EVERY_S = 0.2  # wall seconds between progress messages
GRID_EVERY_S = 1.0  # wall seconds between ROS 2 occupancy grids (with ROS 2 robots)


class CoordinatorProcess:
    """The coordinator's state between the bus and the policy; with ``run_dir`` it
    journals into it, and with ``resume`` it first replays the journal there."""

    def __init__(self, scenario: FleetScenario, stop: threading.Event,
                 run_dir: Path | None = None, resume: bool = False) -> None:
        self.f = scenario.fleet
        self.stop = stop
        occ = load_map(scenario.map)  # (1)
        first = scenario.start(scenario.robot_ids[0])
        self.world = build_world(occ, scenario.robot, (first[0], first[1]))
        # What the completion needs, made now: on a large map it takes seconds, which
        # would hold up the acks of a paced run once the cells are covered.
        _ = self.world.fine_floor, scenario.edge_pass and self.world.edge_runs
        self.robots = scenario.robot_ids
        self.policy = CoordinatorPolicy(self.world, self.robots,
                                        {r: scenario.start(r) for r in self.robots},
                                        scenario.method, scenario.max_sim_s,
                                        scenario.edge_pass)
        self.ctx = bus.FleetContext(frozenset(self.robots), self.world.n_cells)
        self.state = threading.Lock()  # the policy; callbacks never wait long for it
        self.mail = threading.Condition()  # what the callbacks hand the main loop
        self.inbox: deque[bus.IntentMsg | bus.TrajectoryMsg | tuple[str, bool]] = deque()
        self.journal: Journal | None = None
        self.last_batch: bus.TrajectoryMsg | None = None  # the latest acted on, its ack
        self.last_ack: bus.AckMsg | None = None
        self.ack_again = False  # the simulator sent that batch again: it missed the ack
        self.logged = 0  # policy log lines written so far
        self.barrier = BatchBarrier(self.robots, bus.BARRIER_TIMEOUT_S)
        if run_dir is not None:
            path = run_dir / JOURNAL_NAME
            if resume:
                entries = read_journal(path)
                replayed = replay(self.policy, entries)
                self.last_batch, self.last_ack = replayed.last_batch, replayed.last_ack
                self.barrier.taken_before(replayed.intents)
                self.logged = len(self.policy.log)  # the dead one logged those
                log.info("resumed from %s: %d batches replayed, t=%.1f s, %.1f %% of the "
                         "cells covered", path, len(entries), self.policy.t,
                         self.policy.book.coverage_pct)
            self.journal = Journal(path, fresh=not resume)
        self.final = threading.Event()  # the simulator's last rows came
        self.final_batch: bus.TrajectoryMsg | None = None  # it says the run's contacts
        self.sim_gone = threading.Event()
        self.ros2 = scenario.ros2
        self.grid_frame = grid_frame(self.world)
        self.grids_at = -math.inf  # wall time of the last ROS 2 grids

    def ros_views(self, session) -> dict[str, RosPublisher]:
        """With ROS 2 robots: the latched publishers of ``/coverage_map`` and
        ``/coverage_regions`` (nav_msgs/msg/OccupancyGrid)."""
        if self.ros2 is None:
            return {}
        topics = RosTopics(session, self.ros2)
        return {name: topics.publisher("/" + name, RosType.OCCUPANCY_GRID, latched=True)
                for name in ("coverage_map", "coverage_regions")}

    def publish_grids(self, views: dict[str, RosPublisher], codec: RosCodec) -> None:
        """The coverage and the regions as occupancy grids, at most once a wall second."""
        if not views or time.monotonic() - self.grids_at < GRID_EVERY_S:
            return
        self.grids_at = time.monotonic()
        book, frame = self.policy.book, self.grid_frame
        with self.state:
            values = {"coverage_map": coverage_values(self.world, book.covered),
                      "coverage_regions": region_values(self.world, book.owner,
                                                        len(self.robots))}
            t = self.policy.t
        for name, grid in values.items():
            views[name].put(codec.encode_grid(t, grid, frame.resolution_m, frame.origin))

    # -- what the coordinator tells --------------------------------------------------
    def assignment(self, r: str) -> bus.AssignmentMsg:
        return bus.AssignmentMsg(robot=r, revision=self.policy.book.revision,
                                 cells=self.policy.book.cells_of(r))

    def snapshot(self) -> bus.CoverageMapMsg:
        return bus.CoverageMapMsg(n_cells=self.world.n_cells,
                                  cells=np.nonzero(self.policy.book.covered)[0].tolist(),
                                  t=self.policy.t)

    def progress(self) -> bus.ProgressMsg:
        book = self.policy.book
        return bus.ProgressMsg(
            t=self.policy.t, coverage_pct=book.coverage_pct, covered=int(book.covered.sum()),
            n_cells=self.world.n_cells,
            robots={r: bus.RobotProgress(mode=self.policy.mode(r), alive=r in book.alive)
                    for r in self.robots})

    # -- callbacks (zenoh threads) -------------------------------------------------------
    def on_assign_query(self, query) -> None:  # (2)
        try:
            r = bus.robot_of(str(query.key_expr))
        except bus.MessageError:
            return
        with self.state:
            if r in self.robots:
                query.reply(bus.assign_key(self.f, r), self.assignment(r).encode())

    def on_map_query(self, query) -> None:
        with self.state:
            query.reply(bus.key(self.f, "coverage", "map"), self.snapshot().encode())

    def on_history_query(self, query) -> None:
        """Every trajectory row so far, so a late viewer catches up."""
        with self.state:
            reply = bus.TrajectoryMsg(tick=0, rows={r: list(v) for r, v in
                                                    self.policy.rows.items()})
        query.reply(bus.key(self.f, "sim", "history"), reply.encode())

    def _post(self, msg) -> None:
        with self.mail:
            self.inbox.append(msg)
            self.mail.notify()

    def on_intent(self, sample) -> None:  # (3)
        msg = bus.decode_sample(sample, bus.IntentMsg, log, self.ctx)
        if msg is not None:
            self._post(msg)

    def on_trajectory(self, sample) -> None:
        msg = bus.decode_sample(sample, bus.TrajectoryMsg, log, self.ctx)
        if msg is not None and msg.final:
            self.final_batch = msg
            self.final.set()
        elif msg is not None:
            self._post(msg)

    def on_agent_alive(self, sample) -> None:
        try:
            r = bus.robot_of(str(sample.key_expr))
        except bus.MessageError:
            return
        with self.mail:  # the barrier is the main loop's: hand it over
            self.inbox.append((r, sample.kind == zenoh.SampleKind.PUT))
            self.mail.notify()

    def on_sim_alive(self, sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            with self.mail:
                self.sim_gone.set()
                self.mail.notify()

    # -- the main loop ---------------------------------------------------------------------
    def take_mail(self) -> None:
        """Wait briefly for messages and hand them to the barrier."""
        with self.mail:
            self.mail.wait_for(lambda: self.inbox or self.stop.is_set()
                               or self.sim_gone.is_set(), timeout=PROGRESS_EVERY_S)
            items = list(self.inbox)
            self.inbox.clear()
        now = time.monotonic()
        for msg in items:
            if isinstance(msg, tuple):  # an agent's token came or went
                robot, there = msg
                (self.barrier.gone.discard if there else self.barrier.gone.add)(robot)
            elif isinstance(msg, bus.IntentMsg):
                self.barrier.add_intent(msg)
            elif msg == self.last_batch:
                self.ack_again = True  # acted on before (not twice): it missed the ack
            else:
                self.barrier.add_batch(msg, now)

    def act(self) -> bus.AckMsg | None:
        """(4) The policy's ack on the oldest batch, once the intents it counts are in."""
        now = time.monotonic()
        if self.barrier.late(now):
            log.warning("tick %d: intents the batch counts did not come in %.0f s",
                        self.barrier.batches[0][1].tick, bus.BARRIER_TIMEOUT_S)
        released = self.barrier.release(now)
        if released is None:
            return None
        batch, due = released
        # The policy sees what the batch counts and nothing newer: the simulator goes
        # on while it decides.
        with self.state:
            for msg in due:
                self.policy.on_intent(msg)
            ack = self.policy.on_batch(batch)
            if self.journal is not None:  # on disk before the ack goes out
                self.journal.append(batch, due)
            self.last_batch, self.last_ack = batch, ack
        for line in self.policy.log[self.logged:]:
            log.info("%s", line)
        self.logged = len(self.policy.log)
        return ack

    def run(self, listen: list[str], write_record, tls: bus.Tls | None = None) -> int:
        """Coordinate the fleet until completion, ``stop`` or the sim-time limit; 0 when
        complete.  ``tls``: listen on mutual TLS only, with the fleet's access list."""
        f = self.f
        codec = RosCodec()
        access = fleet_access(f, self.robots) if tls is not None else None
        with zenoh.open(bus.session_config("router", listen=listen,
                                           timestamping=self.ros2 is not None, tls=tls,
                                           access=access)) as session:
            views = self.ros_views(session)
            assign_pubs = {r: bus.publisher(session, bus.assign_key(f, r)) for r in self.robots}
            ack_pub = bus.publisher(session, bus.key(f, "sim", "ack"))
            map_pub = session.declare_publisher(bus.key(f, "coverage", "map"))
            progress_pub = session.declare_publisher(bus.key(f, "progress"))
            done_pub = bus.publisher(session, bus.key(f, "done"), express=False)
            subs = [  # (2), (3)
                session.declare_queryable(bus.key(f, "assign", "*"), self.on_assign_query),
                session.declare_queryable(bus.key(f, "coverage", "map"), self.on_map_query),
                session.declare_queryable(bus.key(f, "sim", "history"), self.on_history_query),
                session.declare_subscriber(bus.key(f, "robot", "*", "intent"), self.on_intent),
                session.declare_subscriber(bus.key(f, "sim", "trajectory"),
                                           self.on_trajectory),
                session.liveliness().declare_subscriber(bus.alive_key(f, "sim"),
                                                        self.on_sim_alive),
                session.liveliness().declare_subscriber(bus.key(f, "alive", "agent", "*"),
                                                        self.on_agent_alive),
            ]
            ready = session.liveliness().declare_token(bus.alive_key(f, "coordinator"))
            log.info("coordinator ready on %s%s: %d cells, %d robots", ", ".join(listen),
                     " (mutual TLS, access list)" if tls is not None else "",
                     self.world.n_cells, len(self.robots))
            reason = self.last_ack.end if self.last_ack is not None else ""
            last_progress = 0.0
            while not reason and not self.stop.is_set():
                self.take_mail()
                if self.sim_gone.is_set() and not self.barrier.batches:
                    reason = "simulator lost"
                    log.error("the simulator is gone")
                    break
                if self.ack_again and self.last_ack is not None:
                    self.ack_again = False
                    ack_pub.put(self.last_ack.encode())
                ack = self.act()  # (4)
                if ack is not None:
                    ack_pub.put(ack.encode())
                    for r in ack.assignments:
                        assign_pubs[r].put(self.assignment(r).encode())
                    if ack.end:
                        reason = ack.end
                        break
                if time.monotonic() - last_progress > PROGRESS_EVERY_S:  # (5)
                    last_progress = time.monotonic()
                    with self.state:
                        map_pub.put(self.snapshot().encode())
                        progress_pub.put(self.progress().encode())
                    self.publish_grids(views, codec)
            reason = reason or "stopped"
            self.grids_at = -math.inf
            self.publish_grids(views, codec)  # the final coverage, for late joiners
            done_pub.put(bus.DoneMsg(reason=reason, t=self.policy.t).encode())
            log.info("t=%.1f run over: %s", self.policy.t, reason)
            self.final.wait(5.0)  # the simulator's last rows
            with self.state:  # (6)
                write_record(self.world, {r: np.array(v, dtype=float).reshape(-1, 4)
                                          for r, v in self.policy.rows.items()},
                             self.policy.book, reason == "complete", self.policy.t,
                             contact_record(self.final_batch))
            ready.undeclare()
            for s in subs:
                s.undeclare()
        if self.journal is not None:
            self.journal.close()
        return 0 if reason == "complete" else 1


def run_coordinator(scenario: FleetScenario, listen: list[str], stop: threading.Event,
                    write_record, run_dir: Path | None = None, resume: bool = False,
                    tls: bus.Tls | None = None) -> int:
    """Coordinate a fleet until completion, ``stop`` or the sim-time limit; 0 when
    complete.  ``run_dir``: journal there; ``resume``: replay its journal first;
    ``tls``: the coordinator's certificate (a fleet on mutual TLS)."""
    return CoordinatorProcess(scenario, stop, run_dir, resume).run(listen, write_record, tls)
