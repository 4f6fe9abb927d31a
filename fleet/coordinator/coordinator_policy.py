"""The coordinator's policy: one pure class both the zenoh coordinator and the
in-process loop call (no bus, no clock).

It takes what the coordinator hears (agents' intents with their newly covered cells,
the simulator's trajectory batches with the robots it lost) and returns its actions
for each batch as an ``AckMsg``:

1. lost robots: their uncovered cells are re-partitioned among the survivors from
   where they stand; the floor their body occupies (and what it walls off) is given up;
   their completion points go to the others;
2. an idle robot while others still have cells: re-partition what remains (but the
   cells of a robot out of touch, which it may be sweeping unheard);
3. every cell covered: the floor the paths missed becomes visit points, split among
   the robots where they stand (``fleet.coordinator.completion_book``); a robot that runs out gets
   a share of the points nobody has reached yet;
4. the end: every completion point done and every robot idle ("complete"), no new
   coverage for STALL_S with everyone waiting, or in the completion no point reached
   or set out for in STALL_S ("stalled"; never while a robot sweeps on out of touch,
   ``TrajectoryMsg.cut_off``), or the sim-time limit.

Intents are taken with the batch they come with, after its rows: an intent whose
robot was nowhere near where it says it stands (farther than POSE_REACH_M from every
row of its last RECENT_ROWS, and of the RECENT_ROWS up to the intent's tick: an intent
sent again after a cut link names where its robot was then), or which claims cells it
cannot have covered from there
(``FleetWorld.claims_near``), is refused whole and logged; a forged message cannot mark
the floor clean.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fleet.bus import AckMsg, IntentMsg, TrajectoryMsg
from fleet.coordinator.completion_book import CompletionBook, completion_book
from fleet.coordinator.coverage_book import CoverageBook
from fleet.core.fleet_world import FleetWorld

REBALANCE_COOLDOWN_S = 5.0  # sim seconds between two re-partitions for idle robots
STALL_S = 300.0  # sim seconds without new coverage, everyone waiting: the run is stuck
QUIET_MODES = ("idle", "waiting")
POSE_REACH_M = 0.5  # an intent's pose lies this close to one of its robot's rows [m]
RECENT_ROWS = 600  # rows an intent's pose is checked against (30 s at 50 ms)


@dataclass
class CoordinatorPolicy:
    """The coordinator's state: coverage book, completion book, what it heard."""

    world: FleetWorld
    robots: list[str]
    starts: dict[str, tuple[float, float, float]]
    method: str = "geodesic"
    max_sim_s: float = 36_000.0
    edge_pass: bool = True  # completion along the walls first (completion_book)
    book: CoverageBook = field(init=False)
    visits: CompletionBook | None = field(init=False, default=None)
    rows: dict[str, list[tuple[float, float, float, float]]] = field(init=False)
    intents: dict[str, IntentMsg] = field(init=False)
    log: list[str] = field(init=False)

    def __post_init__(self) -> None:
        self.book = CoverageBook(self.world, self.robots, self.method)
        self.rows = {r: [] for r in self.robots}
        self.intents = {}
        self.pending: list[IntentMsg] = []  # heard, taken with the next batch
        self.refused = dict.fromkeys(self.robots, 0)
        self.log = []
        self.lost: list[str] = []
        self.cut_off: list[str] = []  # robots sweeping on out of touch (the latest batch)
        self.bodies: dict[str, tuple[float, float]] = {}  # where lost robots stand [m]
        self.t = 0.0
        self.completing_t: float | None = None
        self.last_rebalance = -np.inf
        self.progress_mark: tuple[tuple[int, int, int], float] = ((0, 0, 0), 0.0)
        self.repartitions = 0
        # Agents echo the count of hand-outs of completion points they applied
        # (IntentMsg.points_seen): only intents that know of the latest one count.
        self.points_handed = 0
        self.book.partition({r: self.world.cell_of(*self.starts[r][:2]) for r in self.robots})

    # -- what the coordinator hears ---------------------------------------------------
    def on_intent(self, msg: IntentMsg) -> None:
        """An agent's intent (its mode and newly covered cells), taken with the next
        batch, once that batch's rows show where its robot was (of a lost robot, only
        its covered cells)."""
        if msg.robot in self.rows:
            self.pending.append(msg)

    def plausible(self, msg: IntentMsg) -> bool:
        """The intent's robot stood near where the intent says, and its claims lie
        within reach of there."""
        rows = self.rows[msg.robot]
        # Newest first: an honest intent names about where its robot is now, or (sent
        # again after a cut link) where it was at its tick; a simulator's rows come one
        # a tick from tick 0 (a resumed coordinator replays them all).
        then = min(msg.tick + 1, len(rows))
        near = any(math.hypot(row[1] - msg.x, row[2] - msg.y) <= POSE_REACH_M
                   for window in (rows[-RECENT_ROWS:], rows[max(then - RECENT_ROWS, 0):then])
                   for row in reversed(window))
        return near and self.world.claims_near(msg.covered, (msg.x, msg.y))

    def _take_intents(self) -> None:
        for msg in self.pending:
            if not self.plausible(msg):
                self.refused[msg.robot] += 1
                self.log.append(f"t={self.t:.1f} refused an intent of {msg.robot}: "
                                f"{len(msg.covered)} cells claimed from ({msg.x:.2f}, "
                                f"{msg.y:.2f}) m, which its trajectory did not come near")
                continue
            if msg.robot in self.lost:
                # What it swept is swept (its peers heard the claim and count the cells
                # covered), but its pose and mode are stale: an agent back from a cut
                # link sent its claim of a cell just before it counted as back, the
                # coordinator dropped it, and everyone waited for that cell for good
                # (turtlebot3_world, a partitioned agent: stalled with 1 cell left).
                self.book.merge(msg.covered)
                continue
            current = self.intents.get(msg.robot)
            if current is None or msg.seq > current.seq:  # one sent again may come late
                self.intents[msg.robot] = msg
            self.book.merge(msg.covered)
        self.pending = []

    def positions(self) -> dict[str, int]:
        """Each alive robot's cell: from its intent, else from its last row."""
        out = {}
        for r in self.robots:
            if r not in self.book.alive:
                continue
            cell = self.intents[r].cell if r in self.intents else -1
            if cell < 0 and self.rows[r]:
                cell = self.world.cell_of(*self.rows[r][-1][1:3])
            if cell < 0:
                cell = self.world.cell_of(*self.starts[r][:2])
            out[r] = cell
        return out

    def here(self) -> dict[str, np.ndarray]:
        """Where each alive robot stands [m] (its last row)."""
        return {r: np.array(self.rows[r][-1][1:3]) for r in self.robots
                if r in self.book.alive and self.rows[r]}

    def mode(self, robot: str) -> str:
        return self.intents[robot].mode if robot in self.intents else "starting"

    def assignments(self) -> dict[str, list[int]]:
        return {r: self.book.cells_of(r) for r in self.robots if r in self.book.alive}

    def visit_points(self) -> dict[str, list[list[float]]]:
        return {r: self.visits.points_of(r).tolist() for r in self.robots
                if r in self.book.alive}

    # -- one decision step ------------------------------------------------------------
    def on_batch(self, batch: TrajectoryMsg) -> AckMsg:
        """Take a trajectory batch; the ack takes effect at the next batch boundary."""
        for r, rows in batch.rows.items():
            if r in self.rows and rows:
                self.rows[r].extend(tuple(row) for row in rows)
                self.t = max(self.t, rows[-1][0])
                if self.visits is not None:
                    self.visits.passed(np.array(rows)[:, 1:3])
        self._take_intents()
        for r in sorted(set(batch.cut_off) ^ set(self.cut_off)):
            self.log.append(f"t={self.t:.1f} {r} out of touch, driving on: its cells held"
                            if r in batch.cut_off else f"t={self.t:.1f} {r} in touch again")
        self.cut_off = list(batch.cut_off)
        ack = AckMsg(tick=batch.tick, revision=self.book.revision)
        self._losses(batch.lost, ack)  # (1)
        self._returns(batch.rejoined, ack)
        alive = [r for r in self.robots if r in self.book.alive]
        idle = [r for r in alive if self.mode(r) == "idle" and self.intents[r].visits == 0]
        cooled = self.t - self.last_rebalance >= REBALANCE_COOLDOWN_S
        if idle and cooled and self.completing_t is None and \
                self.book.rebalance_if_idle(self.positions(),  # (2)
                                            held=frozenset(self.cut_off)):
            self.last_rebalance = self.t
            self.repartitions += 1
            ack.assignments = self.assignments()
            self.log.append(f"t={self.t:.1f} rebalanced for {', '.join(idle)}")
        # Out of points is what a robot says after it heard of its points: an intent from
        # before (its agent died, or it is slow) says nothing about them.
        informed = [r for r in idle if self.informed(r)]
        if informed and cooled and self.completing_t is not None and \
                self.visits.reshare_if_idle(self.world, self.here(), informed):  # (3)
            self.last_rebalance = self.t
            ack.visits = self.visit_points()
            self._points_sent()
            self.log.append(f"t={self.t:.1f} completion points re-shared for "
                            f"{', '.join(informed)}")
        if self.book.complete and self.completing_t is None:
            self.completing_t = self.t
            self.last_rebalance = self.t  # idle robots have not heard of their points yet
            self.visits = completion_book(self.world, self.rows, alive,
                                          tuple(self.bodies.values()), self.edge_pass)
            ack.visits = self.visit_points()
            self._points_sent()
            edge = int((self.visits.points[:, 4] >= 0).sum())
            self.log.append(f"t={self.t:.1f} cells covered; {len(self.visits.points)} "
                            f"completion points ({edge} on the edge pass)")
        ack.revision = self.book.revision
        ack.points = self.points_handed
        ack.end = self._end(alive)  # (4)
        return ack

    def _points_sent(self) -> None:
        self.points_handed += 1

    def informed(self, robot: str) -> bool:
        """The robot's last intent came after it applied the last hand-out of points (it
        echoes the hand-out's count): an intent sent before, in flight or from an agent
        whose clock runs ahead of the simulator's (ROS 2 robots), says nothing of them."""
        return self.points_handed > 0 and robot in self.intents and \
            self.intents[robot].points_seen >= self.points_handed

    def _losses(self, lost: list[str], ack: AckMsg) -> None:
        for r in lost:
            if r not in self.book.alive:
                continue
            self.lost.append(r)
            body_xy = tuple(self.rows[r][-1][1:3]) if self.rows[r] else self.starts[r][:2]
            positions = self.positions()
            body = [positions.pop(r, -1)]
            if r in self.intents:
                body += [self.intents[r].cell, *self.intents[r].next]
            self.book.robot_lost(r, positions, body, body_xy)
            self.repartitions += 1
            ack.lost[r] = (float(body_xy[0]), float(body_xy[1]))
            ack.assignments = self.assignments()
            self.log.append(f"t={self.t:.1f} {r} lost: its cells go to the others")
            self.bodies[r] = (float(body_xy[0]), float(body_xy[1]))
            if self.visits is not None and self.visits.robot_lost(r, self.world, self.here(),
                                                                  self.bodies[r]):
                ack.visits = self.visit_points()
                self._points_sent()

    def _returns(self, rejoined: list[str], ack: AckMsg) -> None:
        """Lost robots whose agents are back (a frozen agent woke up, a cut link came
        back): their bodies are robots again, and the remaining work (cells, or
        completion points) is split among everyone alive, them included.  Their last
        intents are stale: they count from their next."""
        for r in rejoined:
            if r not in self.lost or r not in self.rows:
                continue
            self.intents.pop(r, None)
            positions = self.positions()
            if self.rows[r]:
                positions[r] = self.world.cell_of(*self.rows[r][-1][1:3])
            if not self.book.robot_back(r, positions):
                continue
            self.lost.remove(r)
            self.bodies.pop(r, None)
            self.repartitions += 1
            ack.rejoined.append(r)
            ack.assignments = self.assignments()
            self.log.append(f"t={self.t:.1f} {r} rejoined: the work is split again")
            if self.visits is not None and self.visits.reshare_if_idle(self.world,
                                                                         self.here(), [r]):
                ack.visits = self.visit_points()
                self._points_sent()

    def _progress(self) -> tuple[int, int, int]:
        """What a run that moves on changes: cells covered, completion points reached
        (or given up), and the points the robots say they still hold."""
        done = int(self.visits.done.sum()) if self.visits is not None else 0
        held = sum(msg.visits for msg in self.intents.values())
        return int(self.book.covered.sum()), done, held

    def _end(self, alive: list[str]) -> str:
        if not alive:
            return "every robot lost"
        if self.completing_t is not None and all(
                self.informed(r) and self.intents[r].visits == 0
                and self.intents[r].mode in QUIET_MODES for r in alive):
            return "complete"
        progress = self._progress()
        # A robot out of touch may be sweeping what nobody has heard of yet: no stall
        # while one is (a 30 s cut at 20x: stalled, its 600 s of coverage unheard).
        if progress != self.progress_mark[0] or self.cut_off:
            self.progress_mark = (progress, self.t)
        elif self.t - self.progress_mark[1] > STALL_S:
            if self.completing_t is None and all(self.mode(r) in QUIET_MODES for r in alive):
                self.log.append(f"t={self.t:.1f} no new coverage for {STALL_S:.0f} s: "
                                f"{self.world.n_cells - progress[0]} cells unreachable")
                return "stalled"
            if self.completing_t is not None:
                # Robots that drive on without reaching or setting out for a point (two
                # that keep holding each other up) would otherwise never end the run.
                left = int((~self.visits.done).sum())
                self.log.append(f"t={self.t:.1f} no completion point reached or set out "
                                f"for in {STALL_S:.0f} s: {left} points left")
                return "stalled"
        if self.t >= self.max_sim_s:
            return "time limit"
        return ""
