"""Point-and-go controller for a chain of waypoints (pure: pose in, command out).

For the current waypoint at distance d and bearing error e (target bearing minus
heading):

* |e| above the heading tolerance: stop and turn in place.  The turn rate is capped by
  sqrt(2 alpha |e|) (alpha: angular acceleration limit), the largest rate from which the
  robot can still stop its turn at e = 0, so it does not swing past the bearing.
* otherwise: drive straight with heading correction omega = k e, at the largest speed
  from which the robot can brake to a stop at the point where it must turn next,
  v = min(v_max, sqrt(2 a s)), s the distance to the end of the straight run of
  waypoints (collinear waypoints are driven through without stopping).  One control
  period of travel is subtracted from s, so the one-step delay of the command does not
  carry the robot past the stop.
* a waypoint counts as reached within the position tolerance.

This avoids the overshoot of pure pursuit in corners, which drove the reference
study's robot into walls: the robot only ever moves along the segment towards a
waypoint and stops on it before it turns.

Waypoints a route marks as driven through (``flow``, checked by whoever made the route:
``fleet.core.cornering``) are the exception: the robot passes them at their corner
speed, turning with the in-place turn's rate profile from the corner's window on, and
stays within the corner's bounded cut.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fleet.core.cornering import FLOW_MAX_RAD, corner_speed, corner_window_m
from fleet.core.kinematics import DriveLimits, wrap_angle

FLOW_ABORT_RAD = FLOW_MAX_RAD + 0.2  # a bearing error this large ends a drive-through


@dataclass(frozen=True)
class ControllerParams:
    """Point-and-go settings.

    Attributes:
        limits: the robot's drive limits.
        dt_s: control period [s] (one simulator step).
        position_tolerance_m: a waypoint is reached within this distance [m].
        heading_tolerance_rad: turn in place until the bearing error is below this [rad].
        heading_gain: omega = heading_gain x bearing error while driving [1/s].
        straight_rad: waypoints whose turn is below this are driven through [rad].
    """

    limits: DriveLimits = field(default_factory=DriveLimits)
    dt_s: float = 0.05
    position_tolerance_m: float = 0.02
    heading_tolerance_rad: float = 0.01
    heading_gain: float = 2.0
    straight_rad: float = 0.02


@dataclass
class WaypointFollower:
    """Follows ``waypoints`` (N, 2) [m]; ``index`` is the waypoint being approached.
    ``flow``: indices of waypoints that may be driven through (see the module);
    ``tolerance_m`` > 0 replaces the position tolerance (a route along a wall, planned
    a few millimetres clear, has its stops reached that closely)."""

    waypoints: np.ndarray
    params: ControllerParams = field(default_factory=ControllerParams)
    index: int = 0
    turning: bool = True
    flow: tuple[int, ...] = ()
    flowing: float = 0.0  # the corner speed [m/s] of the turn being driven through; 0: none
    tolerance_m: float = 0.0

    def __post_init__(self) -> None:
        self.waypoints = np.asarray(self.waypoints, dtype=float).reshape(-1, 2)
        self._xy = [(float(a), float(b)) for a, b in self.waypoints]  # fast per-tick reads
        self._corner: dict[int, tuple[float, float]] = {}  # index -> (speed, turn)
        self._mark(self.flow)

    def extend(self, points: np.ndarray, flow: tuple[int, ...] = ()) -> None:
        """Append waypoints (N, 2) [m] to the chain; ``flow`` indexes ``points``."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        base = len(self._xy)
        self.waypoints = np.vstack([self.waypoints, points])
        self._xy += [(float(a), float(b)) for a, b in points]
        self._mark(tuple(base + k for k in flow))

    def _mark(self, flow: tuple[int, ...]) -> None:
        """Corner speeds of the waypoints to drive through (inner ones only: the first
        one's incoming leg starts wherever the robot stands)."""
        pts = self._xy
        for k in flow:
            if not 1 <= k < len(pts) - 1:
                continue
            (ax, ay), (bx, by), (cx, cy) = pts[k - 1], pts[k], pts[k + 1]
            turn = abs(wrap_angle(math.atan2(cy - by, cx - bx) - math.atan2(by - ay, bx - ax)))
            speed = corner_speed(turn, math.hypot(bx - ax, by - ay),
                                 math.hypot(cx - bx, cy - by), self.params.limits)
            if speed > 0.0 and turn > self.params.straight_rad:
                self._corner[k] = (speed, turn)

    @property
    def done(self) -> bool:
        return self.index >= len(self._xy)

    @property
    def target(self) -> tuple[float, float]:
        """The waypoint being approached [m]."""
        return self._xy[self.index]

    def _speed_limit(self, x: float, y: float, v: float) -> float:
        """The largest speed [m/s] from which the robot can still brake to a stop at the
        next vertex that turns, and to each corner speed before it (at the corner's
        window), one control period of travel held back for the command's delay."""
        p = self.params
        lim = p.limits
        pts = self._xy
        tx, ty = pts[self.index]
        s = math.hypot(tx - x, ty - y)
        heading = math.atan2(ty - y, tx - x)
        reach = lim.max_speed_mps ** 2 / (2 * lim.max_accel_mps2) + lim.max_speed_mps * p.dt_s
        hold = abs(v) * p.dt_s
        limit = lim.max_speed_mps
        for k in range(self.index, len(pts)):
            if k + 1 >= len(pts):
                break  # the route's end: a stop
            dx, dy = pts[k + 1][0] - pts[k][0], pts[k + 1][1] - pts[k][1]
            length = math.hypot(dx, dy)
            if length < 1e-9:
                continue
            # Against the run's heading (not segment by segment): small turns do not
            # add up to a drift the robot would drive through.
            if abs(wrap_angle(math.atan2(dy, dx) - heading)) > p.straight_rad:
                corner = self._corner.get(k)
                if corner is None:
                    break  # a stop
                speed, angle = corner
                gap = max(s - corner_window_m(angle, speed, lim) - hold, 0.0)
                limit = min(limit, math.sqrt(speed * speed + 2 * lim.max_accel_mps2 * gap))
                heading = math.atan2(dy, dx)
            s += length
            if s > reach:
                return limit
        return min(limit, math.sqrt(2 * lim.max_accel_mps2 * max(s - hold, 0.0)))

    def command(self, x: float, y: float, theta: float, v: float = 0.0,
                omega: float = 0.0) -> tuple[float, float]:
        """(v [m/s], omega [rad/s]) to send for pose (x, y, theta) and velocity (v, omega)."""
        p = self.params
        lim = p.limits
        tolerance = self.tolerance_m if self.tolerance_m > 0 else p.position_tolerance_m
        while not self.done:
            tx, ty = self._xy[self.index]
            d = math.hypot(tx - x, ty - y)
            corner = self._corner.get(self.index)
            if corner is not None and not self.turning and d <= max(
                    tolerance, corner_window_m(corner[1], min(abs(v), corner[0]), lim)):
                self.index += 1  # driven through: turn on the way, at the corner speed
                self.flowing = corner[0]
                continue
            if d <= tolerance:
                self.index += 1
                self.flowing = 0.0
                self.turning = self.done or self._needs_turn(x, y, theta)
                continue
            break
        if self.done:
            return 0.0, 0.0
        tx, ty = self._xy[self.index]
        d = math.hypot(tx - x, ty - y)
        error = wrap_angle(math.atan2(ty - y, tx - x) - theta)
        if self.flowing > 0.0:
            if abs(error) <= p.heading_tolerance_rad and abs(omega) < 0.2:
                self.flowing = 0.0  # the turn is done: on along the segment
            elif abs(error) > FLOW_ABORT_RAD:
                self.flowing, self.turning = 0.0, True  # thrown off (held, pushed): stop
        if self.turning and abs(error) <= p.heading_tolerance_rad and abs(omega) < 0.2:
            self.turning = False
        elif not self.turning and self.flowing == 0.0 and \
                abs(error) > 3 * p.heading_tolerance_rad:
            self.turning = True
        rate = min(lim.max_turn_rate_rps,
                   math.sqrt(2 * lim.max_angular_accel_rps2 * max(abs(error) - 0.5 *
                                                                   abs(omega) * p.dt_s, 0.0)))
        if self.turning:
            return 0.0, math.copysign(rate, error)
        speed = self._speed_limit(x, y, v)
        if self.flowing > 0.0:
            # The corner speed holds while the turn is under way; its last few
            # hundredths of a radian leave the path by a fraction of a millimetre.
            if abs(error) > 3 * p.heading_tolerance_rad:
                speed = min(speed, self.flowing)
            return speed, math.copysign(rate, error)
        turn = max(-lim.max_turn_rate_rps, min(lim.max_turn_rate_rps, p.heading_gain * error))
        return speed, turn

    def _needs_turn(self, x: float, y: float, theta: float) -> bool:
        tx, ty = self._xy[self.index]
        error = wrap_angle(math.atan2(ty - y, tx - x) - theta)
        return abs(error) > self.params.heading_tolerance_rad
