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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fleet.core.kinematics import DriveLimits, wrap_angle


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
    """Follows ``waypoints`` (N, 2) [m]; ``index`` is the waypoint being approached."""

    waypoints: np.ndarray
    params: ControllerParams = field(default_factory=ControllerParams)
    index: int = 0
    turning: bool = True

    def __post_init__(self) -> None:
        self.waypoints = np.asarray(self.waypoints, dtype=float).reshape(-1, 2)
        self._xy = [(float(a), float(b)) for a, b in self.waypoints]  # fast per-tick reads

    def extend(self, points: np.ndarray) -> None:
        """Append waypoints (N, 2) [m] to the chain."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        self.waypoints = np.vstack([self.waypoints, points])
        self._xy += [(float(a), float(b)) for a, b in points]

    @property
    def done(self) -> bool:
        return self.index >= len(self._xy)

    @property
    def target(self) -> tuple[float, float]:
        """The waypoint being approached [m]."""
        return self._xy[self.index]

    def _run_end(self, x: float, y: float) -> float:
        """Distance [m] along the straight run that starts at the current waypoint."""
        pts = self._xy
        tx, ty = pts[self.index]
        s = math.hypot(tx - x, ty - y)
        heading = math.atan2(ty - y, tx - x)
        for k in range(self.index + 1, len(pts)):
            dx, dy = pts[k][0] - pts[k - 1][0], pts[k][1] - pts[k - 1][1]
            length = math.hypot(dx, dy)
            if length < 1e-9:
                continue
            if abs(wrap_angle(math.atan2(dy, dx) - heading)) > self.params.straight_rad:
                break
            s += length
        return s

    def command(self, x: float, y: float, theta: float, v: float = 0.0,
                omega: float = 0.0) -> tuple[float, float]:
        """(v [m/s], omega [rad/s]) to send for pose (x, y, theta) and velocity (v, omega)."""
        p = self.params
        lim = p.limits
        while not self.done:
            tx, ty = self._xy[self.index]
            d = math.hypot(tx - x, ty - y)
            if d <= p.position_tolerance_m:
                self.index += 1
                self.turning = self.done or self._needs_turn(x, y, theta)
                continue
            break
        if self.done:
            return 0.0, 0.0
        tx, ty = self._xy[self.index]
        d = math.hypot(tx - x, ty - y)
        error = wrap_angle(math.atan2(ty - y, tx - x) - theta)
        if self.turning and abs(error) <= p.heading_tolerance_rad and abs(omega) < 0.2:
            self.turning = False
        elif not self.turning and abs(error) > 3 * p.heading_tolerance_rad:
            self.turning = True
        if self.turning:
            rate = min(lim.max_turn_rate_rps,
                       math.sqrt(2 * lim.max_angular_accel_rps2 * max(abs(error) - 0.5 *
                                                                       abs(omega) * p.dt_s,
                                                                       0.0)))
            return 0.0, math.copysign(rate, error)
        s = max(self._run_end(x, y) - abs(v) * p.dt_s, 0.0)
        speed = min(lim.max_speed_mps, math.sqrt(2 * lim.max_accel_mps2 * s))
        turn = max(-lim.max_turn_rate_rps, min(lim.max_turn_rate_rps, p.heading_gain * error))
        return speed, turn

    def _needs_turn(self, x: float, y: float, theta: float) -> bool:
        tx, ty = self._xy[self.index]
        error = wrap_angle(math.atan2(ty - y, tx - x) - theta)
        return abs(error) > self.params.heading_tolerance_rad
