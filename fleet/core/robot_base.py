"""The robot base: what moves.  It follows routes and reports events (pure, no I/O).

This is one side of the robot interface (``docs/robot-interface.md``): an agent (the
planner) sends a route, waypoints in the map frame [m] with an id, and may cancel it;
the base follows it with the point-and-go controller (``fleet.core.controller``) and its own
safety, and reports what happened:

* ``DONE``: the last waypoint of the route is reached (within the controller's 2 cm);
* ``BLOCKED``: a body has held the robot (``holds``: one ahead, +-60 degrees, its
  surface closer than the guard plus the robot's braking distance plus what the body
  closes in while the robot stops; one off to the side whose way crosses the robot's
  within its stopping time, unless it holds for the robot (``_yields``); or one in
  front, +-90 degrees, touching-close) for longer than ``stuck_ticks``; the route is
  dropped;
* ``STUCK``: no progress along the route (towards its current waypoint) for
  ``stuck_ticks``; the route is dropped;
* ``BUMPED``: the robot touched something while following a route; the route is dropped;
* ``WAKE``: the base has no route and the hold the agent asked for (``wake_ticks``) is
  over, or it has just started, or it was told to go on with a route it no longer has
  (``GO_ON_WAKE_TICKS`` later);
* ``NEAR_END``: the robot is within the route's ``lookahead_m`` of its last waypoint
  (once per route or extension; only for routes that ask for it): the agent may
  extend the route before the robot brakes for its end, so that it drives on through;
* ``REJOINED``: the robot counted as lost (its agent froze or was cut off) and takes
  part again: the agent starts afresh from where the robot stands.

While a body is ahead the base does not drive on (it may finish a turn in place), so
a robot never pushes into a peer or a person whatever its planner says.  Simulated
bases run inside the simulator process, one per robot, at the simulator's tick; a
driver for a real robot implements the same contract on its own controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from fleet.core.controller import ControllerParams, WaypointFollower

GUARD_M = 0.06  # free space kept in front of a robot towards another body [m]
AHEAD_RAD = math.pi / 3  # a body within this bearing of the heading is ahead [rad]
SIDE_GAP_M = 0.02  # a body in front (+-90 degrees) this close holds the robot [m]
JUMP_M = 0.1  # a reading that moved farther than this in a tick is another body [m]
CROSS_GAP_M = 0.03  # a body off to the side holds the robot if it would come this close [m]
CROSS_AHEAD_S = 0.5  # ... within this and the robot's stopping time [s]
CROSS_MOVING_MPS = 0.05  # ... and moves at least this fast [m/s]
# A body that brakes this hard (a share of the drive's deceleration) is taken to hold.
YIELDING_DECEL_SHARE = 0.4
# A base told to go on with a route it no longer has asks again this many ticks later:
# the route the agent meant was lost (with a router that died, a paced run), and an
# answer of news with "go on" left a robot standing for good while its peers waited
# for its cells (turtlebot3_world, 3 robots, coordinator killed at 40x: 11,800 s).
GO_ON_WAKE_TICKS = 20


class EventKind(StrEnum):
    """Why a base asks its agent for a decision."""

    DONE = "done"
    BLOCKED = "blocked"
    STUCK = "stuck"
    BUMPED = "bumped"
    WAKE = "wake"
    NEWS = "news"  # the coordinator changed this robot's work (lockstep runs only)
    NEAR_END = "near_end"  # within the route's lookahead of its end: extend it now
    REJOINED = "rejoined"  # lost, and back: start afresh (simulator-made, lockstep or paced)


@dataclass(frozen=True)
class BaseParams:
    """Robot base settings.

    Attributes:
        controller: the point-and-go controller's settings.
        radius_m: the robot's radius [m].
        guard_m: free space kept between the robot and a body ahead, on top of the
            braking distance from the current speed [m].
        stuck_ticks: ticks without progress (or held by a body) before a route is dropped.
    """

    controller: ControllerParams = field(default_factory=ControllerParams)
    radius_m: float = 0.15
    guard_m: float = GUARD_M
    stuck_ticks: int = 60


@dataclass
class RobotBase:
    """One robot's route follower with proximity stop, bump and stuck handling."""

    params: BaseParams = field(default_factory=BaseParams)
    route_id: int = -1
    follower: WaypointFollower | None = None
    wake_tick: int | None = 0  # tick at which a robot without route asks again; None: never
    bumps: int = 0
    no_progress: int = 0
    last_distance: float = math.inf
    last_index: int = 0
    lookahead_m: float = 0.0  # report NEAR_END this close to the route's end [m]; 0: never
    readings: tuple[tuple[float, float], ...] = ()  # this tick's body offsets [m]
    last_readings: tuple[tuple[float, float], ...] = ()  # the previous tick's
    older_readings: tuple[tuple[float, float], ...] = ()  # two ticks ago
    last_velocity: tuple[float, float] = (0.0, 0.0)  # the robot's a tick ago [m/s, map]
    velocity: tuple[float, float] = (0.0, 0.0)  # this tick's
    readings_tick: int = -1

    def follow(self, route_id: int, waypoints: np.ndarray, tick: int, wake_ticks: int = 0,
               append: bool = False, lookahead_m: float = 0.0,
               flow: tuple[int, ...] = (), tolerance_m: float = 0.0) -> None:
        """Take a route (N, 2) [m]; with no waypoints, stand still and ask again after
        ``wake_ticks`` (0: only when something happens).  ``append`` extends the route
        being followed instead of replacing it.  ``lookahead_m`` > 0: report NEAR_END
        once the robot is that close to the (new) last waypoint [m].  ``flow``: indices
        of waypoints the route's maker checked for driving through, ``tolerance_m`` (> 0)
        how close its waypoints are to be reached (see the controller)."""
        points = np.asarray(waypoints, dtype=float).reshape(-1, 2)
        if append:
            # Go on (with more waypoints, if any).
            if self.follower is not None and not self.follower.done:
                if len(points):
                    self.route_id = route_id
                    self.follower.extend(points, flow)
                    self.lookahead_m = lookahead_m
            elif self.wake_tick is None:
                # No route to go on with: the base has reported why (the agent hears
                # of it then), or the route never came; either way, ask again soon.
                self.wake_tick = tick + GO_ON_WAKE_TICKS
            return
        self.route_id = route_id
        self.lookahead_m = lookahead_m
        self.no_progress = 0
        self.last_distance = math.inf
        self.last_index = 0
        if len(points):
            self.follower = WaypointFollower(points, self.params.controller, flow=tuple(flow),
                                             tolerance_m=tolerance_m)
            self.wake_tick = None
        else:
            self.follower = None
            self.wake_tick = tick + wake_ticks if wake_ticks > 0 else None

    def cancel(self) -> None:
        """Drop the route and stand still until told otherwise."""
        self.follower = None
        self.wake_tick = None

    def holds(self, theta: float, v: float, offset: tuple[float, float],
              before: tuple[tuple[float, float], ...] = ()) -> bool:
        """A body's surface at ``offset`` [m] from the robot's centre keeps the robot
        from driving on: within +-60 degrees ahead and closer than the guard plus what
        the robot needs to stop, counting the distance the body closes in meanwhile
        (its approach over the last tick, ``before`` holding that tick's readings,
        beyond what the robot's own motion explains); off to the side (60-90 degrees)
        when it moves across the robot's way (``_crossing``); or touching-close anywhere
        in front (+-90 degrees: SIDE_GAP_M plus a tick of travel), where driving on
        would brush a person walking in from the side."""
        p = self.params
        limits = p.controller.limits
        dt = p.controller.dt_s
        dx, dy = offset
        d = math.hypot(dx, dy)
        along = math.cos(math.atan2(dy, dx) - theta)
        if along > 0 and d - p.radius_m < SIDE_GAP_M + abs(v) * dt:
            return True
        if along <= 0:
            return False
        stop_s = abs(v) / limits.max_accel_mps2 + dt
        approach = 0.0
        if before:
            px, py = min(before, key=lambda b: math.hypot(b[0] - dx, b[1] - dy))
            if math.hypot(px - dx, py - dy) >= JUMP_M:  # another body than a tick ago
                before = ()
            else:
                approach = max((math.hypot(px, py) - d) / dt - v * along, 0.0)
        if along <= math.cos(AHEAD_RAD):
            return bool(before) and self._crossing(theta, v, offset, (px, py), stop_s,
                                                   self._older(px, py))
        return bool(d < self._hold_distance(abs(v), approach))

    def _hold_distance(self, speed: float, approach: float) -> float:
        """How near [m] a body's surface may come to the centre of a base driving at
        ``speed`` [m/s] before it holds: its radius, the guard and its braking distance,
        and what a body closing in at ``approach`` [m/s] covers while it stops."""
        p = self.params
        a, dt = p.controller.limits.max_accel_mps2, p.controller.dt_s
        braking = speed * speed / (2 * a) + speed * dt
        return p.radius_m + p.guard_m + braking + approach * (speed / a + dt)

    def _crossing(self, theta: float, v: float, offset: tuple[float, float],
                  before: tuple[float, float], stop_s: float,
                  older: tuple[float, float] | None = None) -> bool:
        """A moving body off to the side (its surface at ``offset`` [m], ``before`` a
        tick ago, ``older`` two ticks ago) holds the robot if, both going on as they go,
        it would come within CROSS_GAP_M of touching before the robot could stop (in
        ``stop_s`` [s]), unless it holds for the robot (``_yields``).
        Two robots whose routes crossed at 28-50 degrees each saw the other off to the
        side until they touched (turtlebot3_world, two robots in the completion)."""
        p = self.params
        dt = p.controller.dt_s
        (dx, dy), (px, py) = offset, before
        ux, uy = (dx - px) / dt, (dy - py) / dt  # the reading's motion [m/s]
        bx, by = ux + v * math.cos(theta), uy + v * math.sin(theta)  # the body's own
        if math.hypot(bx, by) < CROSS_MOVING_MPS:
            return False
        if self._yields(theta, v, offset, (bx, by), before, older):
            return False
        closing2 = ux * ux + uy * uy
        if closing2 < 1e-12:  # it keeps its distance (it drives alongside)
            return False
        t = min(max(-(dx * ux + dy * uy) / closing2, 0.0), stop_s + CROSS_AHEAD_S)
        return math.hypot(dx + ux * t, dy + uy * t) < p.radius_m + CROSS_GAP_M

    def _yields(self, theta: float, v: float, offset: tuple[float, float],
                body_v: tuple[float, float], before: tuple[float, float],
                older: tuple[float, float] | None) -> bool:
        """The body off to the side, moving at ``body_v`` [m/s] with the robot ahead of
        it (+-60 degrees), is taken to hold for the robot, as a robot base does
        (``holds``): while it is farther than where a base would hold (its guard, its
        braking distance, what this robot closes in while it stops, and a tick), or
        once it brakes.  A person keeps walking, and is held for: one walking at a
        backing robot from 60 degrees touched it (the bundled map, two people), and a
        person walking at a robot from 70-85 degrees did."""
        limits = self.params.controller.limits
        dt = self.params.controller.dt_s
        dx, dy = offset
        bx, by = body_v
        if math.cos(math.atan2(-dy, -dx) - math.atan2(by, bx)) <= math.cos(AHEAD_RAD):
            return False  # the robot is off to its side too: it does not hold
        speed = math.hypot(bx, by)
        closing = max(v * math.cos(math.atan2(dy, dx) - theta), 0.0)
        if math.hypot(dx, dy) > self._hold_distance(speed, closing) + (speed + closing) * dt:
            return True
        if older is None:
            return False
        (px, py), (ox, oy) = before, older
        was_x = (px - ox) / dt + self.last_velocity[0]
        was_y = (py - oy) / dt + self.last_velocity[1]
        return math.hypot(was_x, was_y) - speed >= \
            YIELDING_DECEL_SHARE * limits.max_accel_mps2 * dt

    def _older(self, px: float, py: float) -> tuple[float, float] | None:
        """The reading two ticks ago of the body read at (px, py) a tick ago, if any."""
        if not self.older_readings:
            return None
        ox, oy = min(self.older_readings, key=lambda b: math.hypot(b[0] - px, b[1] - py))
        return (ox, oy) if math.hypot(ox - px, oy - py) < JUMP_M else None

    def _held(self, theta: float, v: float) -> bool:
        return any(self.holds(theta, v, b, self.last_readings) for b in self.readings)

    def _drop(self, kind: EventKind) -> tuple[tuple[float, float], EventKind]:
        self.cancel()
        return (0.0, 0.0), kind

    def control(self, tick: int, x: float, y: float, theta: float, v: float, omega: float,
                collisions: int, near: tuple[float, float] | None,
                bodies: tuple[tuple[float, float], ...] = ()
                ) -> tuple[tuple[float, float], EventKind | None]:
        """(command (v [m/s], omega [rad/s]), event or None) for this tick's state.

        ``collisions`` is the robot's contact count so far; ``bodies`` the offsets [m]
        to the surfaces of the other bodies in proximity range, or, for a sensor with
        one reading, ``near`` (None when nothing is in range)."""
        bumped = collisions > self.bumps
        self.bumps = collisions
        if tick != self.readings_tick:  # a new tick (control may run twice in one)
            self.older_readings, self.last_readings = self.last_readings, self.readings
            self.last_velocity, self.readings_tick = self.velocity, tick
            self.readings = bodies or ((near,) if near is not None else ())
            self.velocity = (v * math.cos(theta), v * math.sin(theta))
        if self.follower is None:
            if self.wake_tick is not None and tick >= self.wake_tick:
                self.wake_tick = None
                return (0.0, 0.0), EventKind.WAKE
            return (0.0, 0.0), None
        if bumped:
            return self._drop(EventKind.BUMPED)
        command = self.follower.command(x, y, theta, v, omega)
        if self.follower.done:
            return self._drop(EventKind.DONE)
        driving_on = command[0] > 0
        if self.follower.reverse:
            # Backing up: what is behind the robot is in the way (the mirrored frame).
            theta, v, driving_on = theta + math.pi, -v, command[0] < 0
        if driving_on and self._held(theta, v):
            self.no_progress += 1
            if self.no_progress > self.params.stuck_ticks:
                return self._drop(EventKind.BLOCKED)
            return (0.0, command[1] if abs(v) < 1e-6 else 0.0), None
        index = self.follower.index
        tx, ty = self.follower.target
        dist = math.hypot(tx - x, ty - y)
        turning = abs(omega) > 1e-3 and abs(v) < 1e-3
        if index != self.last_index:
            self.last_index, self.last_distance = index, math.inf
        if dist < self.last_distance - 1e-4 or turning:
            self.last_distance = min(dist, self.last_distance)
            self.no_progress = 0
        else:
            self.no_progress += 1
        if self.no_progress > self.params.stuck_ticks:
            return self._drop(EventKind.STUCK)
        if self.lookahead_m > 0 and index == len(self.follower.waypoints) - 1 and \
                dist < self.lookahead_m:
            self.lookahead_m = 0.0  # once per route or extension
            return command, EventKind.NEAR_END
        return command, None
