"""One robot's on-line coverage: the BINN planner over its region, peers as obstacles.

The brain is the agent side of the robot interface (``fleet.core.robot_base``): it is asked
for a decision only when its robot base reports an event (route done, blocked, stuck,
bumped, a hold that ran out) or the coordinator changed its work, and answers with a
route (waypoints [m]) or a hold (stand still, ask again after some ticks), the cells it
newly covered and its intent (the cell it is heading for).  When a route to a cell's
anchor is done the cell is covered and the planner (``robot_agent.planner``, same rules
and escapes as offline) picks the next one among the uncovered cells of the region.
Near a lane's end the planner is run on one cell further: a shift followed by the way
back along the next lane is sent as one U-turn that the base drives as a curve
(``_uturn_or``).

Peers enter as inhibitory input: a peer's cell and its edge neighbours are blocked
(anchors of edge neighbours are closer than two robot radii), and so is the cell it
heads for when that peer has priority (lower rank).
Deconfliction: a robot never starts a move into a blocked cell; it holds, and after
``patience_ticks`` it re-plans to another target.  A move the base gave up (blocked by
a body, no progress, a bump) has its target cell avoided for a while.  Counters are in
simulator ticks, so the brain behaves the same whenever it is asked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from scipy.spatial import cKDTree

from fleet.core.choices import Rule
from fleet.core.completion import NO_WAY_IN, REACH_M
from fleet.core.controller import ControllerParams
from fleet.core.cornering import flow_vertices, uturn_is_clear, uturn_points
from fleet.core.fleet_world import PLANNING_CLEARANCE_M, FleetWorld
from fleet.core.geometry import pixel_path, polyline_is_clear, segment_is_clear, shortcut_polyline
from fleet.core.kinematics import DriveLimits
from fleet.core.robot_base import EventKind
from fleet.core.trajectory import STRAIGHT_RAD
from robot_agent.binn import BinnParams, local_activity_step
from robot_agent.planner import (
    PlannerState,
    ZigzagWeights,
    _escape,
    choose_next,
    escape_path,
    lattice_inputs,
    sweep_axis,
)

LEAVE_PX = 0.25  # see AgentBrain._way_out
BLOCKED_AVOID_M = 0.7  # pending points this close to a robot held up are avoided a while [m]
HELD_BY_M = 1.0  # peers standing this close to a robot held up are routed round [m]
HELD_TRIES = 8  # pending points tried for a route round them
MAX_STRIKES = 3  # routes to a visit point held up on the way before it is given up
LEFT_VISIT_M = 0.005  # a robot this far from where it stood at a visit point has left it
# A completion route's stops are reached this closely: leaving a stop from farther back
# cuts the next leg towards the wall (2 cm, the base's own tolerance, cut 5 mm into an
# edge-pass ring laid 6 mm clear, bundled map; and a robot 1.6 cm from the first
# waypoint of its route, the pixel it was led out by, drove from there on into a wall,
# intel_lab).
VISIT_TOLERANCE_M = 0.003
# A robot this far from its cell's anchor has the leg to its move's first point checked
# (and led in round a wall in the way).  At 5 cm a robot 3.8 cm off its anchor by a wall,
# where a completion route had left it, drove its next move unchecked into the wall
# (turtlebot3_world, a robot lost at 10 s).
OFF_ANCHOR_M = 0.002
WAIT_WAKE_TICKS = 5  # a robot holding for a peer asks again after this many ticks
IDLE_WAKE_TICKS = 20  # an idle robot looks again for a way out of its peers' way
YIELD_TICKS = 160  # waiting this long for its cells, a robot without priority steps aside
# An idle robot keeps this far from uncovered cells' anchors [m]: a peer driving to one
# from a neighbour passes within its base's stopping zone of a robot closer.
PARK_CLEAR_M = 0.6
# A move to a cell asks its base for NEAR_END this far before the anchor [m]: braking
# from full speed takes 0.09 m plus a tick, so a move planned then drives on through.
LOOKAHEAD_M = 0.15
# A move to a lane's likely end asks for NEAR_END from this far [m]: the next lane's
# start is planned then, and the U-turn's curve starts UTURN_LEAD_M before the end.
# At most the reach of a plausible claim (CLAIM_REACH_CELLS) to the shift's cell.
UTURN_LOOKAHEAD_M = 0.3


class GiveUp(StrEnum):
    """Why a robot gave a completion point up."""

    NO_ROUTE = "no route"  # no collision-free route from where it stands
    PEER_PARKED = "peer parked"  # every point left is by a peer, for longer than patience


class Mode(StrEnum):
    """What the robot is doing, as its peers and the coordinator see it."""

    STARTING = "starting"
    MOVING = "moving"
    COMPLETING = "completing"
    WAITING = "waiting"
    IDLE = "idle"
    STUCK = "stuck"
    LOST = "lost"


@dataclass
class Decision:
    """The brain's answer to an event: a route (N, 2) [m], or none and a hold of
    ``wake_ticks`` (0: until the coordinator says something), and the cells it newly
    covered; ``append``: go on with the route being followed."""

    waypoints: np.ndarray
    wake_ticks: int
    covered: list[int]
    append: bool = False
    lookahead_m: float = 0.0  # ask the base for NEAR_END this far before the end [m]
    flow: tuple[int, ...] = ()  # waypoints to drive through (fleet.core.cornering)
    tolerance_m: float = 0.0  # > 0: how closely the base is to reach the waypoints [m]


@dataclass
class PeerView:
    """A peer as its last intent told: its cell, the cell it heads for, its rank, and
    where it stood [m] (NaN when not told)."""

    cell: int
    heading_to: int
    rank: int
    x: float = math.nan
    y: float = math.nan
    mode: str = ""

    def xy(self, world: FleetWorld) -> tuple[float, float]:
        """Where the peer stands [m]: as told, else its cell's anchor."""
        if math.isfinite(self.x) and math.isfinite(self.y):
            return (self.x, self.y)
        return tuple(float(v) for v in world.anchor_xy(self.cell))


@dataclass
class AgentBrain:
    """The planner, controller and bookkeeping of one robot (no I/O)."""

    world: FleetWorld
    robot: str
    rank: int
    rule: Rule = Rule.ZIGZAG
    params: BinnParams = field(default_factory=BinnParams)
    weights: ZigzagWeights = field(default_factory=ZigzagWeights)
    patience_ticks: int = 40
    stuck_ticks: int = 60  # a cell given up on is avoided for 10 x this many ticks
    # The base's drive limits: turns its routes mark for driving through are checked
    # with the corner speeds these give (the simulated bases use the defaults).
    limits: DriveLimits = field(default_factory=DriveLimits)

    def __post_init__(self) -> None:
        n = self.world.n_cells
        self.known_covered = np.zeros(n, dtype=bool)
        self.mine = np.zeros(n, dtype=bool)
        self.revision = -1
        lane = sweep_axis(self.world.grid)
        self.state = PlannerState(cell=-1, covered=np.ones(n, dtype=bool),
                                  activity=np.zeros(self.world.grid.shape), lane_dir=lane,
                                  shift_dir=2 if lane == 0 else 0)
        self.driving = False  # a route is out and not reported done
        self.target = -1
        self.route: list[int] = []
        self.peers: dict[str, PeerView] = {}
        self.bodies: dict[str, np.ndarray] = {}  # lost robots: the cells their body blocks
        self.body_xy: dict[str, tuple[float, float]] = {}  # and where they stand [m]
        self.held_by: dict[str, int] = {}  # peers that held a route up -> ticks
        self.strikes: dict[tuple[float, float], int] = {}  # held-up routes per visit point
        # (blocked_padded, reachable) of the lattice, lost bodies included: what routes
        # to visit points are planned and checked on.
        fl = self.world.floor
        self.lattice: tuple[np.ndarray, np.ndarray] = (fl.blocked_padded, fl.reachable)
        self._tight: tuple[np.ndarray, np.ndarray] | None = None  # see _tight_lattice
        self.waited = 0
        self.last_tick = 0
        self.avoid: dict[int, int] = {}  # cell -> ticks left
        self.visits: list[np.ndarray] = []  # floor-completion points, see visit()
        self.tried: list[np.ndarray] = []  # (x, y) [m] of points set out for, not reached
        self.chain: list[np.ndarray] = []  # the edge-pass points of the route out
        self.points_seen = 0  # the coordinator's last hand-out of points applied
        self.resume: tuple[int, int] | None = None  # origin pixel of the visit we stand at
        self.resume_at = (np.nan, np.nan)  # where the robot stood at that visit [m]
        self.pending_resume: tuple[int, int] | None = None
        self.mode = Mode.STARTING
        self.early = False  # the robot has arrived, for planning, at the route it drives out
        self.extension_seq: int | None = None  # the event whose answer appended a move
        self.route_seq = -1  # the event whose answer last handed the base waypoints
        # The cell whose one-waypoint move was appended to the route, straight on from
        # the anchor before it: the way into a lane's end that a U-turn is checked from.
        self.appended_to = -1
        self.given_up = dict.fromkeys(GiveUp, 0)  # completion points given up, by reason

    # -- inputs from the bus ---------------------------------------------------------
    def assign(self, cells: list[int], revision: int) -> None:
        """A new region (cell ids); older revisions are ignored."""
        if revision < self.revision:
            return
        self.revision = revision
        self.mine[:] = False
        ids = np.asarray(cells, dtype=np.int64)
        self.mine[ids[(ids >= 0) & (ids < len(self.mine))]] = True

    def merge_coverage(self, cells: list[int]) -> None:
        ids = np.asarray(cells, dtype=np.int64)
        self.known_covered[ids[(ids >= 0) & (ids < len(self.known_covered))]] = True

    def peer(self, robot: str, cell: int, heading_to: int, rank: int,
             x: float = math.nan, y: float = math.nan, mode: str = "") -> None:
        """What this robot knows of a peer: its cell, the cell it heads for, its rank
        (lower goes first), where it stands (x, y) [m] and what it does (``Mode``)."""
        if robot != self.robot:
            self.peers[robot] = PeerView(cell, heading_to, rank, x, y, mode)

    def peer_back(self, robot: str) -> None:
        """A lost peer takes part again: its body is a robot again (its intents say
        where it is)."""
        self.bodies.pop(robot, None)
        if self.body_xy.pop(robot, None) is not None:  # no longer a body to route round
            self._bodies_moved()

    def lost_peer(self, robot: str, x: float, y: float) -> None:
        """A peer is lost, its body standing at (x, y) [m]: it blocks exactly the cells
        the coordinator gives up for it (anchors within two radii and a guard), no more,
        so no robot waits for good on a cell the coordinator still counts on."""
        if robot != self.robot:
            self.peers.pop(robot, None)
            self.bodies[robot] = np.nonzero(self.world.cells_under_body((x, y)))[0]
            self.body_xy[robot] = (x, y)
            self._bodies_moved()

    def visit(self, points: np.ndarray) -> None:
        """Floor-completion points to sweep once the region's cells are covered: rows
        (x [m], y [m], origin row, origin col, edge run, place; rows of 4 are lone
        points), the origin a reachable lattice pixel from which a straight move reaches
        the point (NO_WAY_IN: none does, the point is driven to along its run); points
        of one edge-pass run (run >= 0) are driven one after the other.
        A new list replaces the old one; the point the robot is driving to and the
        points it has set out for and not reached (given up: no route, stuck on the
        way, a peer parked by it) are left out, so a re-shared list cannot send it
        round the same failure again."""
        points = np.asarray(points, dtype=float)
        if points.size and points.reshape(len(points), -1).shape[1] == 4:  # lone points
            points = np.column_stack([points.reshape(-1, 4), np.full(len(points), -1.0),
                                      np.zeros(len(points))])
        h, w = self.world.floor.reachable.shape
        # An origin is a lattice pixel, or NO_WAY_IN on an edge-pass run; others are
        # not the coordinator's and are dropped.
        visits = [np.asarray(p, dtype=float) for p in points.reshape(-1, 6)
                  if (0 <= p[2] < h and 0 <= p[3] < w)
                  or (p[2] == NO_WAY_IN and p[3] == NO_WAY_IN and p[4] >= 0)]
        if self.tried:
            tried = np.array(self.tried)
            visits = [p for p in visits if np.hypot(*(tried - p[:2]).T).min() > REACH_M]
        self.visits = visits

    def _next_visit(self, x: float, y: float) -> np.ndarray | None:
        """A collision-free route [m] to the nearest pending visit point, or None."""
        here = np.array([x, y])
        # A lost body's cells hold floor beyond it: its disk is in the lattice the
        # routes are checked on (turtlebot3_world, a robot lost beside a wall: points
        # 0.4 m from its centre waited out as if a peer parked there).
        blocked = self.blocked_cells(bodies=False)
        if self.visits and all(p[2] == NO_WAY_IN for p in self.visits):
            # Left without the points they are driven on from: nothing leads in.
            self.given_up[GiveUp.NO_ROUTE] += len(self.visits)
            self.tried += [p[:2].copy() for p in self.visits]
            self.visits = []
        while self.visits:
            points = np.array([p[:2] for p in self.visits])
            order = np.argsort(np.hypot(*(points - here).T))
            cells = self.world.cells_of(points)
            free = [int(i) for i in order if int(cells[i]) not in blocked
                    and self.visits[int(i)][2] != NO_WAY_IN]
            if not free:
                return None  # every pending point is near a peer: wait
            if self.held_by:
                routed = self._visit_around_peers(here, free, blocked)
                if routed is not None:
                    return routed
            goal = self.visits.pop(free[0])
            self.tried.append(goal[:2].copy())
            # Around lost bodies with the guard first; without one (a robot standing
            # closer to a body than the guard allows: it drove up before the body was
            # lost, or stands by a wall beside it), round the bodies at their true
            # size: the map's own routes led through a body, and its base held the
            # robot there for good (turtlebot3_world, a robot lost at 150 s by a wall:
            # 12 points given up one by one, 0.19 m^2 missed).
            route = self._route_to(here, goal, self.lattice)
            if route is None and self.body_xy:
                route = self._route_to(here, goal, self._tight_lattice())
            if route is not None:
                return self._chain_on(goal, route, blocked)
            self.given_up[GiveUp.NO_ROUTE] += 1
        return None

    def _bodies_moved(self) -> None:
        """The lost bodies changed: the lattice round them anew, the tight one when asked."""
        self.lattice = self.world.lattice_with_bodies(list(self.body_xy.values()))
        self._tight = None

    def _tight_lattice(self) -> tuple[np.ndarray, np.ndarray]:
        """The lattice with the lost bodies at their true size (no guard): routes that
        keep the robot's centre two radii and a margin from each."""
        if self._tight is None:
            self._tight = self.world.lattice_with_bodies(list(self.body_xy.values()),
                                                         guard_m=0.0)
        return self._tight

    def _visit_around_peers(self, here: np.ndarray, free: list[int], blocked: set[int]
                            ) -> np.ndarray | None:
        """A route [m] to the nearest of the first HELD_TRIES pending points (indices
        ``free``, nearest first) that keeps clear of the peers that held this robot up
        (``held_by``: routed round as standing bodies where they stand), or None.  Two
        robots facing each other in a passage otherwise re-route into each other; round
        their cells' anchors, up to 0.2 m off, a route could still lead through the
        peer (turtlebot3_world, a robot lost in the completion: two robots held each
        other up for 150 s, giving up a point each time)."""
        bodies = list(self.body_xy.values()) + [
            self.peers[r].xy(self.world) for r in self.held_by if r in self.peers]
        around = self.world.lattice_with_bodies(bodies)
        for i in free[:HELD_TRIES]:
            goal = self.visits[i]
            route = self._route_to(here, goal, around)
            if route is not None:
                self.visits.pop(i)
                self.tried.append(goal[:2].copy())
                return self._chain_on(goal, route, blocked)
        return None

    def _chain_on(self, goal: np.ndarray, route: np.ndarray, blocked: set[int]) -> np.ndarray:
        """The route [m] to an edge-pass point driven on through the pending points of
        its run, one after the other (the way with more of them), while each leg is
        clear and no peer holds the cell; ``self.chain`` keeps them, in order."""
        self.chain = [goal]
        if goal[4] < 0:
            return route
        fl = self.world.floor
        blocked_padded = self.lattice[0]
        place = {int(p[5]): k for k, p in enumerate(self.visits) if p[4] == goal[4]}
        ways = []
        for step in (1, -1):
            run, at = [], int(goal[5]) + step
            while at in place:
                run.append(place[at])
                at += step
            ways.append(run)
        last = goal
        for k in max(ways, key=len):
            p = self.visits[k]
            a = np.array(fl.lattice.world_to_pixel(last[0], last[1]), dtype=float)
            b = np.array(fl.lattice.world_to_pixel(p[0], p[1]), dtype=float)
            if int(self.world.cell_of(p[0], p[1])) in blocked or not segment_is_clear(
                    blocked_padded, a[0], a[1], b[0], b[1], self.world.edge_radius_px):
                break
            self.chain.append(p)
            last = p
        while self.chain[-1][2] == NO_WAY_IN:
            self.chain.pop()  # a route ends where a way out starts
        last = self.chain[-1]
        chained = {id(p) for p in self.chain[1:]}
        self.visits = [p for p in self.visits if id(p) not in chained]
        self.tried += [p[:2].copy() for p in self.chain[1:]]
        self.pending_resume = (int(last[2]), int(last[3]))
        return np.concatenate([route, np.array([p[:2] for p in self.chain[1:]]).reshape(-1, 2)])

    def _flow_of(self, points: np.ndarray) -> tuple[int, ...]:
        """Indices of the route's waypoints [m] the base may drive through: small turns
        on legs whose curves keep the footprint clear by the edge pass's margin
        (``fleet.core.cornering``)."""
        if len(points) < 3:
            return ()
        marks = flow_vertices(points, self._to_px, self.lattice[0], self.world.edge_radius_px,
                              self.limits, STRAIGHT_RAD)
        return tuple(int(k) for k in np.nonzero(marks)[0])

    def _to_px(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) points [m] as lattice pixels (row, col)."""
        return np.column_stack(self.world.floor.lattice.world_to_pixel(xy[:, 0], xy[:, 1]))

    def _reached_chain(self) -> None:
        """The route out reached its points: they are no longer tried (given up), so a
        list that hands them out again is driven.  The coordinator hands out a reached
        edge-pass point again while the long leg into or out of it is undriven (this
        robot crossed it from elsewhere); left out as tried, the leg was never driven
        (turtlebot3_world: a 1.9 m leg along the top wall, 0.045 m^2 missed)."""
        self._untry(self.chain)
        self.chain = []

    def _untry(self, points: list[np.ndarray]) -> None:
        """``points`` (visit rows) are no longer tried."""
        if points and self.tried:
            xy = np.array([p[:2] for p in points])
            self.tried = [t for t in self.tried if np.hypot(*(xy - t).T).min() > 1e-9]

    def _give_back(self, x: float, y: float) -> None:
        """A route to visit points given up at (x, y) [m]: its points after the one
        nearest to the robot go back to the pending points.  That one stays given up
        when the robot was held by it (within BLOCKED_AVOID_M) or has been held on its
        way to it MAX_STRIKES times, so that two robots that hold each other up do not
        try the same point for ever; held far from it, on the way, it goes back too
        (a robot held at the start of its route gave up a pillar's ring point by point,
        turtlebot3_world, 84 points)."""
        if not self.chain:
            return
        gaps = np.hypot(*(np.array([p[:2] for p in self.chain]) - [x, y]).T)
        k = int(np.argmin(gaps))
        key = (round(float(self.chain[k][0]), 3), round(float(self.chain[k][1]), 3))
        self.strikes[key] = self.strikes.get(key, 0) + 1
        if gaps[k] > BLOCKED_AVOID_M and self.strikes[key] < MAX_STRIKES:
            back = self.chain[k:]
        else:
            back = self.chain[k + 1:]
        self.chain = []
        if not back:
            return
        self.visits = back + self.visits
        self._untry(back)

    def _route_to(self, here: np.ndarray, goal: np.ndarray,
                  lattice: tuple[np.ndarray, np.ndarray]) -> np.ndarray | None:
        """A route [m] from ``here`` [m] to a visit point (x, y, origin row, origin col)
        checked on ``lattice`` (blocked_padded, reachable), or None."""
        fl = self.world.floor
        blocked_padded, reachable = lattice
        a_r, a_c = fl.lattice.world_to_pixel(np.array(here[0]), np.array(here[1]))
        b_r, b_c = fl.lattice.world_to_pixel(np.array(goal[0]), np.array(goal[1]))
        a = np.array([float(a_r), float(a_c)])
        b = np.array([float(b_r), float(b_c)])
        # An edge-pass point lies closer to the wall than planning allows: the leg that
        # ends on it is checked with the edge pass's radius.
        edge = len(goal) > 4 and goal[4] >= 0
        last_px = self.world.edge_radius_px if edge else fl.clear_radius_px
        if segment_is_clear(blocked_padded, a[0], a[1], b[0], b[1], last_px):
            self.pending_resume = (int(goal[2]), int(goal[3]))
            return goal[None, :2]
        origin = (int(goal[2]), int(goal[3]))
        target = np.zeros_like(reachable)
        target[origin] = True
        # From a visit point, go back the way the point was reached (its origin); from
        # a cell, by its anchor, whose own pixel is reachable in a checked straight move.
        lead = np.zeros((0, 2))
        # Only where it stood: a robot that parked after its last point (a cell move it
        # arrived at early, which kept the point's origin) drove from the parking cell
        # straight back to that origin, unchecked, into a pillar (turtlebot3_world, an
        # agent killed at 10 s).
        if self.resume is not None and math.hypot(
                here[0] - self.resume_at[0], here[1] - self.resume_at[1]) <= LEFT_VISIT_M:
            start = self.resume
        else:
            start = self._way_out(a, lattice)
            if start is None:
                # Its cell's anchor, where a straight move to it is clear: a robot held
                # up by a wall's corner drove blind to it through the corner
                # (hbrs_c069_lab, 3 robots: 17 contacts).
                anchor = self.world.grid.anchors[self.state.cell]
                start = (int(anchor[0]), int(anchor[1]))
                if not self._leg_ok(a, np.array([start[0] + 0.5, start[1] + 0.5]),
                                    blocked_padded):
                    return None
            lead = np.array([[start[0] + 0.5, start[1] + 0.5]])
        pixels = pixel_path(reachable, start, target)
        if pixels is None:
            return None
        # The first leg, from where the robot stands (within the controller's few
        # millimetres of a checked point) to a pixel it came from, is not re-checked.
        if not edge:
            rest = np.concatenate([np.array(pixels, dtype=float) + 0.5, b[None]])
            rest = shortcut_polyline(blocked_padded, rest, fl.clear_radius_px)
            if not polyline_is_clear(blocked_padded, rest, fl.clear_radius_px):
                return None
        else:  # to the origin as planned, then the last leg with the edge pass's radius
            rest = shortcut_polyline(blocked_padded, np.array(pixels, dtype=float) + 0.5,
                                     fl.clear_radius_px)
            if not polyline_is_clear(blocked_padded, rest, fl.clear_radius_px) or \
                    not segment_is_clear(blocked_padded, rest[-1, 0], rest[-1, 1], b[0],
                                         b[1], last_px):
                return None
            rest = np.concatenate([rest, b[None]])
        self.pending_resume = origin
        return self.world.to_xy(self._skip_ahead(a, np.concatenate([lead, rest]),
                                                 blocked_padded))

    def _skip_ahead(self, here_px: np.ndarray, route_px: np.ndarray,
                    blocked_padded: np.ndarray) -> np.ndarray:
        """The route from its farthest vertex that a checked straight move from where
        the robot stands (``here_px``) reaches: no trip back to a visit point's origin
        when the way on is clear from the point itself (a stop and two turns saved)."""
        fl = self.world.floor
        for k in range(len(route_px) - 1, 0, -1):
            if segment_is_clear(blocked_padded, here_px[0], here_px[1], route_px[k, 0],
                                route_px[k, 1], fl.clear_radius_px):
                return route_px[k:]
        return route_px

    def _way_out(self, here_px: np.ndarray, lattice: tuple[np.ndarray, np.ndarray],
                 search_px: int = 8) -> tuple[int, int] | None:
        """The nearest reachable lattice pixel the robot can drive to straight from where
        it stands (``here_px``, lattice (row, col)), or None.

        The robot may stand closer to a wall than planning allows, even touching it
        after a bump, so this one leg is checked with its true radius and the edge
        pass's margin (``FleetWorld.edge_radius_px``) from a point LEAVE_PX along it: it
        must lead away from whatever the robot touches.  Pixels
        that bring it nearer a peer standing within HELD_BY_M come last: its base holds
        it there, and two robots 0.32 m apart, each led in towards the other first,
        held each other for good (freiburg079, 3 robots: stalled with 19 cells left)."""
        fl = self.world.floor
        blocked_padded, reachable = lattice
        # With the edge pass's margin: a leg clear by 0.15 mm at the bare radius was
        # driven 0.35 mm off its line (the base turns to within 0.01 rad) into the
        # wall, and the robot bumped on there 144 times (turtlebot3_house, other starts).
        radius_px = self.world.edge_radius_px
        r0, c0 = int(here_px[0]), int(here_px[1])
        h, w = reachable.shape
        top, left = max(r0 - search_px, 0), max(c0 - search_px, 0)
        rows, cols = np.nonzero(reachable[top:min(r0 + search_px + 1, h),
                                          left:min(c0 + search_px + 1, w)])
        goals = np.column_stack([rows + top + 0.5, cols + left + 0.5])
        gaps = np.hypot(*(goals - here_px).T)
        order = np.argsort(gaps)[:64]
        held_px = HELD_BY_M / fl.lattice.resolution_m
        peers = self._to_px(np.array([p.xy(self.world) for p in self.peers.values()
                                      if p.cell >= 0], dtype=float).reshape(-1, 2))
        peers = peers[np.hypot(*(peers - here_px).T) < held_px]
        if len(peers):
            now = np.hypot(*(peers - here_px).T).min()
            nearer = np.hypot(*(goals[order, None, :] - peers[None]).transpose(2, 0, 1)
                              ).min(axis=1) < now
            order = np.concatenate([order[~nearer], order[nearer]])
        for k in order:
            lead = here_px + (goals[k] - here_px) * min(LEAVE_PX / max(gaps[k], 1e-9), 1.0)
            if segment_is_clear(blocked_padded, lead[0], lead[1], goals[k][0], goals[k][1],
                                radius_px):
                return int(goals[k][0]), int(goals[k][1])
        return None

    # -- planning --------------------------------------------------------------------
    def targets(self) -> np.ndarray:
        return self.mine & ~self.known_covered

    def blocked_cells(self, avoided: bool = True, bodies: bool = True) -> set[int]:
        """Cells this robot may not move into now: peers' cells, the cells that peers with
        priority (lower rank) head for, their edge neighbours, (``bodies``) the cells lost
        bodies stand on and (``avoided``) cells it gave up on.  Agents are asked in rank
        order within a tick, so a robot always knows where the others set out to; a peer
        without priority that is in the way is the robot base's business (it holds, then
        reports blocked).  Blocking every peer's target whatever its rank was tried: a
        robot could then wait for good behind an idle one (intel_lab, 8 robots: stalled
        with one cell left)."""
        blocked: set[int] = set()
        for p in self.peers.values():
            for c in (p.cell, *([p.heading_to] if p.rank < self.rank else [])):
                if c >= 0:
                    blocked.add(c)
                    # Edge neighbours (E, N, W, S): their anchors are closer than 2 radii.
                    blocked.update(int(m) for m in self.world.grid.neighbours[c, ::2] if m >= 0)
        for cells in self.bodies.values() if bodies else ():
            blocked.update(int(c) for c in cells)
        if avoided:
            blocked.update(self.avoid)
        blocked.discard(self.state.cell)
        return blocked

    def _plan(self) -> list[int]:
        """Cells to visit next (one neighbour, or an escape path), or [] to wait/idle."""
        blocked = self.blocked_cells()
        self.state.covered = ~self.targets()
        inputs = lattice_inputs(self.world.grid, self.state.covered, sorted(blocked),
                                self.params)
        local_activity_step(self.state.activity, inputs, self.params,
                            tuple(self.world.grid.blocks[self.state.cell]))
        nxt = choose_next(self.world.grid, self.state, self.rule, self.params, blocked,
                          self.weights)
        if nxt >= 0:
            return [nxt]
        return escape_path(self.world.grid, self.world.grid.graph_csr(), self.state, blocked)

    def _parking_route(self) -> list[int]:
        """An idle robot standing within PARK_CLEAR_M of an uncovered cell's anchor, or
        of a peer in the completion, moves to the nearest cell that is not.  Its cell
        and 8 neighbours alone left a robot parked diagonally to the last cell, which its
        owner never reached (aws_bookstore, 3 robots: stalled with one cell left), and
        one parked 0.52 m from a cell its peer's base would not drive to past it (the
        bundled map, a robot lost at 2 s: stalled with 5 cells left, the peer blocked by
        the idle robot for 300 s)."""
        grid = self.world.grid
        uncovered = np.flatnonzero(~self.known_covered)
        # Completing peers too: an idle robot had parked on a run of a peer's
        # completion points, and the peer's base held it there for good
        # (turtlebot3_world, a robot's agent killed at 62.5 s: stalled with 13 points
        # left).  Not moving or waiting peers: idle robots then stepped aside for each
        # other's parking moves and for every passing peer, and one run took 3,770 s
        # instead of 663 (an agent killed at 150 s).
        busy = [p.xy(self.world) for p in self.peers.values()
                if p.mode == Mode.COMPLETING]
        if not uncovered.size and not busy:
            return []
        clear_px = PARK_CLEAR_M / self.world.floor.lattice.resolution_m
        todo = np.concatenate([grid.anchors[uncovered],
                               self._to_px(np.array(busy, dtype=float).reshape(-1, 2))])
        if np.hypot(*(todo - grid.anchors[self.state.cell]).T).min() > clear_px:
            return []
        near, _ = cKDTree(todo).query(grid.anchors, distance_upper_bound=clear_px)
        blocks_work = np.isfinite(near)
        blocked = self.blocked_cells()
        mask = np.zeros(grid.n_cells, dtype=bool)
        mask[sorted(blocked)] = True
        return [int(c) for c in _escape(*grid.graph_csr(), blocks_work, mask,
                                        np.int64(self.state.cell))]

    def _follow(self, points: np.ndarray, target: int, covered: list[int]) -> Decision:
        """Drive through ``points`` [m] towards ``target`` (a cell, or -1 for a visit)."""
        self.target = target
        self.driving = True
        return Decision(np.asarray(points, dtype=float).reshape(-1, 2), 0, covered)

    def _hold(self, wake_ticks: int, covered: list[int]) -> Decision:
        return Decision(np.zeros((0, 2)), wake_ticks, covered)

    def _arrive(self) -> list[int]:
        """The robot stands on ``target``'s anchor: cover it and update the memory."""
        grid = self.world.grid
        d = grid.blocks[self.target] - grid.blocks[self.state.cell]
        k = int(np.rint(np.arctan2(-d[0], d[1]) / (np.pi / 4))) % 8
        lane, shift = self.state.lane_dir, self.state.shift_dir
        if k in (lane, (lane + 4) % 8):
            self.state.lane_dir = k
        elif k in (shift, (shift + 4) % 8):
            if self.state.heading in (lane, (lane + 4) % 8):
                self.state.lane_dir = (lane + 4) % 8
            self.state.shift_dir = k
        self.state.heading = k
        self.state.cell = self.target
        self.target = -1
        return self._cover(self.state.cell)

    def _cover(self, cell: int) -> list[int]:
        if self.known_covered[cell]:
            return []
        self.known_covered[cell] = True
        return [cell]

    # -- events ----------------------------------------------------------------------
    def decide(self, event: EventKind, tick: int, x: float, y: float, seq: int = 0,
               route_id: int = -1) -> Decision:
        """The answer to event ``seq`` of the robot base at simulator tick ``tick``, the
        robot standing at (x, y) [m]; ``route_id``: the route the event is about (the
        event whose answer gave it; -1: not known)."""
        decision = self._decide(event, tick, x, y, seq, route_id)
        if len(decision.waypoints):
            self.route_seq = seq
        return decision

    def _decide(self, event: EventKind, tick: int, x: float, y: float, seq: int,
                route_id: int) -> Decision:
        elapsed = max(tick - self.last_tick, 0)
        self.last_tick = tick
        self.avoid = {c: t - elapsed for c, t in self.avoid.items() if t > elapsed}
        self.held_by = {c: t - elapsed for c, t in self.held_by.items() if t > elapsed}
        if self.mode == Mode.WAITING:
            self.waited += elapsed
        newly: list[int] = []
        # In a paced run answers and events cross: an event about a route older than
        # the one last handed out says nothing of the cell that one drives to.  Taken
        # for it, a robot 0.3 m short of a cell "arrived" there and then at the next,
        # whose claim the fleet refused 0.54 m off: it alone counted the cell covered,
        # and the run stalled with 1 cell left (a coordinator restart at 40x).
        stale = route_id >= 0 and self.route_seq >= 0 and route_id != self.route_seq
        if event == EventKind.NEAR_END:
            if stale:
                return Decision(np.zeros((0, 2)), 0, [], append=True)
            return self._near_end(x, y, seq)
        extension_seq, self.extension_seq = self.extension_seq, None
        self.appended_to = -1
        if event in (EventKind.BUMPED, EventKind.BLOCKED, EventKind.STUCK) and self.driving:
            self.early = False
            if self.target < 0:
                self._give_back(x, y)
                if event == EventKind.BLOCKED:
                    self._avoid_near(x, y)
            self._abandon_move()
            # Given up on the way, off the visit point it stood at: routes no longer start
            # from that point's origin (one that did drove into a wall from where the
            # robot was held, bundled map, 3 robots, a peer lost in the completion tour).
            if event == EventKind.BUMPED or \
                    math.hypot(x - self.resume_at[0], y - self.resume_at[1]) > LEFT_VISIT_M:
                self.resume = None
        elif event == EventKind.DONE and self.driving:
            self.driving = False
            if extension_seq is not None and route_id != extension_seq:
                # The extension came after the robot had stopped (a paced run): it stands
                # at the cell it arrived at early; plan on from there.
                self.target, self.route = -1, []
            elif stale and self.target >= 0:
                # An older route's end: the robot stands there, not at the target.
                self.early = False
                self.target, self.route = -1, []
                here = self.world.cell_of(x, y)
                if here >= 0:
                    self.state.cell = here
            elif self.early:
                self.early = False
            elif self.target >= 0:
                newly += self._arrive()
                self.resume = None
            else:
                self.resume, self.resume_at = self.pending_resume, (x, y)
                self._reached_chain()
        elif (event == EventKind.WAKE and self.driving) or event == EventKind.REJOINED:
            # The base stands without a route: the answer that gave it one never came
            # (lost with a restarted coordinator, the router), or this robot counted as
            # lost and is back (its work was split anew).  Plan on from where it stands.
            self.driving = self.early = False
            self.target, self.route, self.resume = -1, [], None
            if event == EventKind.REJOINED:
                self.state.cell = self.world.cell_of(x, y)
        elif self.driving:
            # News while a route is out: the base goes on with it.
            return Decision(np.zeros((0, 2)), 0, newly, append=True)
        if self.state.cell < 0:
            self.state.cell = self.world.cell_of(x, y)
            if self.state.cell < 0:
                self.mode = Mode.LOST
                return self._hold(0, newly)
            newly += self._cover(self.state.cell)
        if self.visits or self.chain or self.mode == Mode.IDLE:
            # Completing or idle: the cell it stands on now, which its intents tell the
            # peers (their routes keep off it); the cell it last arrived at is far behind.
            here = self.world.cell_of(x, y)
            if here >= 0:
                self.state.cell = here
        return self._next(x, y, newly)

    def _near_end(self, x: float, y: float, seq: int) -> Decision:
        """The robot is about to reach the cell it drives to: arrive there for planning
        and, when the next move is to a cell, append it to the route, so that the robot
        does not brake (a straight lane is driven through).  Anything else (a hold, a
        visit point, parking) waits for the robot to stop: ``early``."""
        go_on = Decision(np.zeros((0, 2)), 0, [], append=True)
        if not self.driving or self.target < 0 or self.early or self.mode != Mode.MOVING:
            return go_on
        came_from = self.state.cell
        newly = self._arrive()
        self.early = True
        if not self.route and not self.targets().any():
            return Decision(go_on.waypoints, 0, newly, append=True)
        # Planned from the anchor it is about to reach: what is appended starts there.
        ax, ay = self.world.to_xy(self.world.grid.anchors[self.state.cell][None, :])[0]
        decision = self._next(float(ax), float(ay), newly)
        if self.target < 0 or not len(decision.waypoints):
            self.driving = True  # the base drives on to the old end and reports done
            return Decision(go_on.waypoints, 0, decision.covered, append=True)
        self.early = False
        self.extension_seq = seq
        decision = self._uturn_or(decision, came_from, (x, y))
        self.appended_to = self.target if len(decision.waypoints) == 1 else -1
        return Decision(decision.waypoints, 0, decision.covered, append=True,
                        lookahead_m=decision.lookahead_m, flow=decision.flow)

    def _uturn_or(self, decision: Decision, came_from: int, here: tuple[float, float]
                  ) -> Decision:
        """The move just planned from a lane's end (the robot about to reach it, coming
        from cell ``came_from``) as a U-turn into the next lane when it is a shift and
        the planner, run on from the shift's cell, goes back along the lane: both cells
        in one extension whose turns the base drives as one curve (``fleet.core.
        cornering.uturn_curve``, checked here).  Otherwise ``decision`` as it is, and
        the planner's state as it was.  ``here``: where the robot stands [m]; the cells
        claimed now must be plausible claims from there (``FleetWorld.claims_near``)."""
        grid = self.world.grid
        end, shift = self.state.cell, self.target
        lane = self.state.heading
        # The base builds the curve from the way into the lane's end as it has it: only
        # a move appended straight on from the cell before, as checked here.
        if came_from < 0 or lane < 0 or self.route or len(decision.waypoints) != 1 or \
                self.appended_to != end or \
                (grid.neighbours[end, (lane + 2) % 8] != shift and \
                grid.neighbours[end, (lane + 6) % 8] != shift):
            return decision
        state = self.state
        saved = (state.cell, state.heading, state.lane_dir, state.shift_dir,
                 state.activity.copy(), self.route, bool(self.known_covered[shift]))
        covered = self._arrive()  # at the shift's cell, for planning
        route = self._plan()
        start = route[0] if len(route) == 1 else -1
        ok = start >= 0 and grid.neighbours[shift, (lane + 4) % 8] == start and \
            start not in self.blocked_cells() and \
            self.world.claims_near([end, shift, start], here) and \
            len(grid.move_polyline(came_from, end)) == 2 and \
            len(grid.move_polyline(shift, start)) == 2
        through = self._uturn_through(came_from, end, shift, start) if ok else None
        if through is None:
            (state.cell, state.heading, state.lane_dir, state.shift_dir, activity,
             self.route, was_covered) = saved
            state.activity[:] = activity
            self.known_covered[shift] = was_covered
            self.target = shift
            return decision
        self.target = start
        move = self._follow(through[1:], start, decision.covered + covered)
        move.lookahead_m = self._lookahead_to(start)
        move.flow = (0,)
        return move

    def _next(self, x: float, y: float, newly: list[int]) -> Decision:
        if not self.route:
            self.route = self._plan()
        if not self.route and not self.targets().any() and self.visits:
            points = self._next_visit(x, y)
            if points is not None:
                self.mode = Mode.COMPLETING
                move = self._follow(points, -1, newly)
                move.flow = self._flow_of(points)
                move.tolerance_m = VISIT_TOLERANCE_M
                return move
            self.mode = Mode.WAITING
            # A peer parks by the last points; none may be left (given up on the way).
            if self.visits and self.waited > self.patience_ticks:
                self.tried.append(self.visits.pop(0)[:2].copy())
                self.given_up[GiveUp.PEER_PARKED] += 1
                self.waited = 0
            return self._hold(WAIT_WAKE_TICKS, newly)
        if not self.route and not self.targets().any() and not self.visits:
            self.route = self._parking_route()
        outranked = any(p.rank < self.rank for p in self.peers.values())
        if not self.route and self.targets().any() and \
                self.waited > (YIELD_TICKS if outranked else 2 * YIELD_TICKS):
            # Two robots can each stand beside the other's last cells and wait for good
            # (turtlebot3_world, a robot lost at 60 s): the one without priority steps
            # aside, as an idle robot would.  When it cannot (a lost body and a wall
            # box it in: turtlebot3_world, a robot lost at 72 s), the one with priority
            # steps aside later, so the other gets out.
            self.route = self._parking_route()
            if self.route:
                self.waited = 0
        if not self.route:
            self.mode = Mode.WAITING if self.targets().any() else Mode.IDLE
            return self._hold(WAIT_WAKE_TICKS if self.mode == Mode.WAITING else IDLE_WAKE_TICKS,
                              newly)
        nxt = self.route[0]
        if nxt in self.blocked_cells():
            self.mode = Mode.WAITING
            if self.waited > self.patience_ticks:
                self.route = []
                self.waited = 0
                self.avoid[nxt] = self.patience_ticks
            return self._hold(WAIT_WAKE_TICKS, newly)
        self.waited = 0
        self.route.pop(0)
        self.mode = Mode.MOVING
        points = self._lead_in(x, y, self.world.route_xy([self.state.cell, nxt],
                                                         straighten=False))
        move = self._follow(points, nxt, newly)
        move.lookahead_m = self._lookahead_to(nxt)
        if self._off_anchor(x, y) and not self._may_pass_first(x, y, points):
            # Its first point is reached, not passed within the base's 2 cm: a robot
            # 2.0 cm off it by a wall drove on straight to the second, a leg nobody
            # checked, into the wall (aws_small_warehouse, 3 robots, other starts).
            move.tolerance_m = VISIT_TOLERANCE_M
        return move

    def _may_pass_first(self, x: float, y: float, points: np.ndarray) -> bool:
        """Whether the base may pass a route's first point [m] within its position
        tolerance from (x, y) [m]: the point lies well beyond it (twice: the robot
        turns towards it first, and backs up), or the leg from there on to the second
        point is clear with the planning margin."""
        if len(points) < 2 or math.hypot(points[0, 0] - x, points[0, 1] - y) > \
                2 * ControllerParams().position_tolerance_m:
            return True
        fl = self.world.floor
        here, second = self._to_px(np.array([[x, y], points[1]], dtype=float))
        return self._leg_ok(here, second, fl.blocked_padded, fl.clear_radius_px)

    def _uturn_through(self, came_from: int, end: int, shift: int, start: int
                       ) -> np.ndarray | None:
        """The waypoints [m] of a U-turn from the lane's ``end`` over ``shift`` to the next
        lane's ``start`` (cells), the lane's end first, or None where no curve is clear.
        The turn reaches half the shift past the lane's end where the cells beyond are
        free floor that no peer holds: its sweep then covers both lanes' last disks;
        turned at the end itself, it leaves two lobes by the corners, which only the
        edge pass sweeps (where the lane ends at a wall).  ``came_from``: the cell the
        lane comes from."""
        grid = self.world.grid
        fl = self.world.floor
        anchors = self.world.to_xy(grid.anchors[[came_from, end, shift, start]])
        way = anchors[1] - anchors[0]
        reach = float(np.hypot(*(anchors[2] - anchors[1]))) / 2
        lane = self.state.heading
        beyond = [int(grid.neighbours[c, lane]) for c in (end, shift)]
        blocked = self.blocked_cells(avoided=False)
        offsets = [reach, 0.0] if all(b not in blocked for b in beyond) else [0.0]
        for off in offsets:
            shifted = anchors[1:3] + way / max(float(np.hypot(*way)), 1e-9) * off
            through = np.vstack([anchors[1:2], shifted, anchors[3:]]) if off > 0 else \
                anchors[1:]
            pts = uturn_points(anchors[0], through)
            # The waypoints past the lane's end are driven point-and-go by a base too
            # late for the curve or thrown off it: their legs must be clear too (one
            # that was not drove into a wall, turtlebot3_world).
            if pts is not None and uturn_is_clear(pts, self._to_px, self.lattice[0],
                                                  fl.clear_radius_px, self.limits) and (
                    off == 0 or polyline_is_clear(self.lattice[0], self._to_px(through),
                                                  fl.clear_radius_px)):
                return through
        return None

    def _lookahead_to(self, cell: int) -> float:
        """How far before ``cell``'s anchor the base is to report NEAR_END [m]: farther
        where the lane likely ends there (the cell on in the same direction is not one
        to cover), so that a U-turn can be planned in time."""
        grid = self.world.grid
        d = grid.blocks[cell] - grid.blocks[self.state.cell]
        k = int(np.rint(np.arctan2(-d[0], d[1]) / (np.pi / 4))) % 8
        on = int(grid.neighbours[cell, k])
        return LOOKAHEAD_M if on >= 0 and self.targets()[on] else UTURN_LOOKAHEAD_M

    def _lead_in(self, x: float, y: float, points: np.ndarray) -> np.ndarray:
        """``points`` [m] of a move from the robot's cell, led in from where the robot
        stands: moves run anchor to anchor, and a robot off its cell's anchor (held,
        bumped, back after it was lost) may have a wall between it and the move's first
        point; then the way to that point goes round it on the lattice.  A robot that
        drove straight into the wall there bumped into it again and again (a robot
        back from a cut link, turtlebot3_world: 1,028 contacts)."""
        if not self._off_anchor(x, y):
            return points  # where moves start: they are checked from the anchor
        fl = self.world.floor
        here = np.array(fl.lattice.world_to_pixel(np.array(x), np.array(y)), dtype=float)
        first = np.array(fl.lattice.world_to_pixel(points[0, 0], points[0, 1]), dtype=float)
        # Clear with the planning margin, as the move itself: a leg clear at the bare
        # radius grazed the wall and touched it (turtlebot3_world, a robot lost at 10 s).
        if self._leg_ok(here, first, fl.blocked_padded, fl.clear_radius_px):
            return points
        start = self._way_out(here, self.lattice)
        target = np.zeros_like(fl.reachable)
        goal = (int(first[0]), int(first[1]))
        if start is None or not fl.reachable[goal]:
            return points
        target[goal] = True
        pixels = pixel_path(self.lattice[1], start, target)
        if pixels is None:
            return points
        lead = shortcut_polyline(fl.blocked_padded, np.array(pixels, dtype=float) + 0.5,
                                 fl.clear_radius_px)
        return np.concatenate([self.world.to_xy(lead), points])

    def _off_anchor(self, x: float, y: float) -> bool:
        """Whether (x, y) [m] lies farther than OFF_ANCHOR_M from the robot's cell's
        anchor, where its moves start."""
        fl = self.world.floor
        here = np.array(fl.lattice.world_to_pixel(np.array(x), np.array(y)), dtype=float)
        anchor = self.world.grid.anchors[self.state.cell]
        return bool(np.hypot(*(here - anchor)) * fl.lattice.resolution_m > OFF_ANCHOR_M)

    def _leg_ok(self, here_px: np.ndarray, goal_px: np.ndarray,
                blocked_padded: np.ndarray, radius_px: float | None = None) -> bool:
        """A straight move from where the robot stands to ``goal_px`` is clear at
        ``radius_px`` (default its true radius), from LEAVE_PX along it (it may stand
        touching a wall it moves away from)."""
        fl = self.world.floor
        true_px = (fl.robot.radius_m - PLANNING_CLEARANCE_M) / fl.lattice.resolution_m \
            if radius_px is None else radius_px
        gap = float(np.hypot(*(goal_px - here_px)))
        lead = here_px + (goal_px - here_px) * min(LEAVE_PX / max(gap, 1e-9), 1.0)
        return bool(segment_is_clear(blocked_padded, lead[0], lead[1], goal_px[0], goal_px[1],
                                     true_px))

    def _avoid_near(self, x: float, y: float) -> None:
        """A completion route held up by a body: the cells of the pending points within
        BLOCKED_AVOID_M are avoided a while.  The nearest pending point is often beyond
        the body (the next on the same wall), and two robots facing each other at the
        end of their runs re-routed into each other every few seconds for hours
        (freiburg079, 3 robots, routes driven as curves)."""
        if not self.visits:
            return
        points = np.array([p[:2] for p in self.visits])
        near = np.hypot(*(points - [x, y]).T) < BLOCKED_AVOID_M
        for cell in set(self.world.cells_of(points[near]).tolist()) - {-1}:
            self.avoid[int(cell)] = 10 * self.stuck_ticks
        for r, p in self.peers.items():
            if p.cell >= 0 and math.dist(p.xy(self.world), (x, y)) < HELD_BY_M:
                self.held_by[r] = 10 * self.stuck_ticks

    def _abandon_move(self) -> None:
        """The base gave the move up (e.g. a body in the way): avoid its cell a while."""
        if self.target >= 0:
            self.avoid[self.target] = 10 * self.stuck_ticks
        self.route = []
        self.target = -1
        self.driving = False
        self.mode = Mode.STUCK

    @property
    def heading_to(self) -> int:
        return self.target
