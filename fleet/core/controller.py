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
* on a route reached within a tight tolerance (``tolerance_m``: routes along walls,
  checked a few millimetres clear) the straight drive tracks the segment from the last
  waypoint instead of steering at the next one, with the curve tracker's feedback below
  (omega = -k_theta e_theta - k_y v e_y against the segment), so that neither a stop a
  few millimetres off a waypoint nor the heading tolerance carries the robot off the
  checked segment.

A lane's U-turn is the other exception: an extension whose ``flow`` holds 0 asks for
the turn from the old last waypoint (a lane's end) through the extension's first (the
shift) to its second (the next lane's start) to be driven as one curve
(``fleet.core.cornering.uturn_curve``, checked by the agent), entered at speed from the
straight run towards the lane's end.  Its end is a stop unless the route goes on
straight from there when extended; then the curve ends at the speed that run allows.
A robot too late for the curve (it already brakes for the lane's end) drives the turn
point-and-go.

A stop whose way on lies behind the robot (a turn above REVERSE_RAD: out of a dead
end, back from a point by a wall) is driven backwards when the leg on from there is at
most ``reverse_max_m`` long, instead of turning round.  A differential drive backing up
is the same robot driving forwards with its heading turned by pi and its speed negated:
the controller computes the command in that mirrored frame, and the base's safety
checks the way the robot moves (``RobotBase``).  The direction is chosen afresh at every
stop; a leg too long to back up, and every curve (a lane's U-turn too), is driven
forwards, as ``fleet.core.trajectory`` times them.  A robot backs up at most
``reverse_max_m`` at a stretch: waypoints appended in line beyond that are driven after
a stop and a turn round (unbounded, lanes appended one cell at a time were swept
backwards: a third of the bundled map's path, up to 34 m at a stretch).

This avoids the overshoot of pure pursuit in corners, which drove the reference
study's robot into walls: the robot only ever moves along the segment towards a
waypoint and stops on it before it turns.

Waypoints a route marks as driven through (``flow``, checked by whoever made the route)
are the exception: a leg from a stop to the next stop whose inner vertices are marked
is driven as one curve (``fleet.core.cornering``: the vertices rounded off, the
curvature one the robot can follow, a speed profile within the drive limits), tracked
with the curve's curvature fed forward and feedback on the lateral and heading errors
e_y, e_theta:

    omega = v kappa(s + v dt) - k_theta e_theta - k_y v e_y,
    k_y = 1 / TRACK_LENGTH_M^2,  k_theta = 2 v / TRACK_LENGTH_M + TRACK_HEADING_GAIN

(critically damped at the length scale TRACK_LENGTH_M: e_y'' = v e_theta'
= -k_theta e_y' - k_y v^2 e_y).  A robot thrown off the curve (held, pushed: e_y or
e_theta beyond TRACK_ABORT_M, TRACK_ABORT_RAD) stops and goes on point-and-go, waypoint
by waypoint, to the leg's end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fleet.core.cornering import Curve, leg_curve, uturn_curve, uturn_points, with_end_speed
from fleet.core.kinematics import DriveLimits, wrap_angle

TRACK_LENGTH_M = 0.05  # the curve tracker's length scale [m]
TRACK_HEADING_GAIN = 0.5  # heading gain at standstill [1/s]
TRACK_ABORT_M = 0.02  # a lateral error this large ends the curve [m]
TRACK_ABORT_RAD = 0.5  # so does a heading error this large [rad]
TRACK_WINDOW = 40  # samples searched ahead for the robot's place on the curve
# The end of a curve counts as reached within the tolerance only over its last
# END_ARC_M: a closed ring's leg starts where it ends, and a robot at its start
# took it as done at once (fleet edge pass round a pillar, turtlebot3_world).
END_ARC_M = 0.05
LINE_END_M = 0.01  # the last this of a tracked segment is steered at its end [m]
# Segments shorter than this are steered at their end: the drift is small over them, and
# tracking a few centimetres of segment from a stop a few millimetres off it asked for
# turns the robot stopped for (a curve's short legs driven point-and-go 20 % slower).
LINE_MIN_M = 0.1
# A robot driving on turns in place only once its heading error exceeds this many
# heading tolerances; one passing a waypoint faster than ROLLING_MPS [m/s] too.
DRIVING_BAND = 3.0
ROLLING_MPS = 0.05
# A stop turning by more than this may back up the leg on instead [rad]: a turn of
# 2 rad takes 1.8 s by the drive limits, backing up none.
REVERSE_RAD = 2.0


def turns_about(error: float, backing: bool, backed_m: float, leg_m: float,
                limit_m: float) -> bool:
    """At a stop, turning by ``error`` [rad] onto a leg of ``leg_m`` [m]: whether to
    change between driving forwards and backing up (``backing``, ``backed_m`` [m] so
    far).  Backing up where the turn is above REVERSE_RAD and the leg at most
    ``limit_m``, and no farther than ``limit_m`` at a stretch; forwards otherwise."""
    if limit_m <= 0 and not backing:
        return False
    about = abs(error) > REVERSE_RAD
    if backing and not about:
        return backed_m + leg_m > limit_m  # too long to back up on
    return about and (backing or leg_m <= limit_m)


@dataclass
class _Run:
    """A leg being driven as a curve: its first and last waypoint (both stops) and the
    sample the robot was last nearest to."""

    curve: Curve
    first: int
    last: int
    sample: int = 0
    entered_mps: float = 0.0  # the speed the curve may start at (a U-turn's: entered moving)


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
        reverse_max_m: legs up to this long that lie behind the robot are driven
            backwards instead of turning round [m]; 0: always forwards.  1 m (the
            default) made 13 shared maps' fleet runs 2.7 % faster (geometric mean)
            and cut their rotation by 8 % (BENCHMARKS.md, sessions 20 and 21).
    """

    limits: DriveLimits = field(default_factory=DriveLimits)
    dt_s: float = 0.05
    position_tolerance_m: float = 0.02
    heading_tolerance_rad: float = 0.01
    heading_gain: float = 2.0
    straight_rad: float = 0.02
    reverse_max_m: float = 1.0


@dataclass
class WaypointFollower:
    """Follows ``waypoints`` (N, 2) [m]; ``index`` is the waypoint being approached.
    ``flow``: indices of waypoints that may be driven through (see the module; the
    first waypoint, reached from wherever the robot stands, is always a stop);
    ``tolerance_m`` > 0 replaces the position tolerance (a route along a wall, planned
    a few millimetres clear, has its stops reached that closely)."""

    waypoints: np.ndarray
    params: ControllerParams = field(default_factory=ControllerParams)
    index: int = 0
    turning: bool = True
    flow: tuple[int, ...] = ()
    tolerance_m: float = 0.0

    def __post_init__(self) -> None:
        self.waypoints = np.asarray(self.waypoints, dtype=float).reshape(-1, 2)
        self._xy = [(float(a), float(b)) for a, b in self.waypoints]  # fast per-tick reads
        self._marked = {k for k in self.flow if k >= 1}
        self._starts = {0}  # first waypoints of the route and of each extension: stops
        self._run: _Run | None = None  # the curve being driven
        self._next_run: _Run | None = None  # the curve to drive once turned onto it
        # (a lane's end, the next lane's start) of a U-turn to drive as a curve
        self._uturn_at: tuple[int, int] | None = None
        self.reverse = False  # backing up: driving forwards in the mirrored frame
        self._faced = -1  # the waypoint the direction was last chosen for
        self._backed_m = 0.0  # backed up since the robot last turned round [m]
        self._last_xy: tuple[float, float] | None = None

    def extend(self, points: np.ndarray, flow: tuple[int, ...] = ()) -> None:
        """Append waypoints (N, 2) [m] to the chain; ``flow`` indexes ``points``.  The
        old last waypoint stays a stop (a curve being driven ends there), unless
        ``flow`` holds 0 (a lane's U-turn through it, see the module) or the route goes
        on straight from the end of the curve being driven."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        base = len(self._xy)
        self.waypoints = np.vstack([self.waypoints, points])
        self._xy += [(float(a), float(b)) for a, b in points]
        self._marked |= {base + k for k in flow if k >= 1}
        self._starts.add(base)
        if 0 in flow and base >= 2 and len(points) >= 2 and self._run is None:
            self._uturn_at = (base - 1, len(self._xy) - 1)
        run = self._run
        if run is not None and run.last == base - 1 and 0 not in flow and len(points):
            end = self._exit_mps(run.last)
            if end > 0:
                run.curve = with_end_speed(run.curve, self.params.limits, run.entered_mps, end)

    @property
    def done(self) -> bool:
        return self.index >= len(self._xy)

    @property
    def target(self) -> tuple[float, float]:
        """The waypoint being approached [m]."""
        return self._xy[self.index]

    @property
    def on_curve(self) -> bool:
        """True while a leg is being driven as a curve."""
        return self._run is not None

    def _turns_at(self, k: int) -> bool:
        """Waypoint k (not the first or last) turns by more than straight_rad."""
        (ax, ay), (bx, by), (cx, cy) = self._xy[k - 1], self._xy[k], self._xy[k + 1]
        turn = wrap_angle(math.atan2(cy - by, cx - bx) - math.atan2(by - ay, bx - ax))
        return abs(turn) > self.params.straight_rad

    def _straight_from(self, k: int) -> float:
        """The length [m] of the straight run of waypoints on from waypoint k, in line
        with the way into it (0 where the route turns there or ends)."""
        pts = self._xy
        if k < 1 or k + 1 >= len(pts):
            return 0.0
        heading = math.atan2(pts[k][1] - pts[k - 1][1], pts[k][0] - pts[k - 1][0])
        total = 0.0
        for j in range(k, len(pts) - 1):
            dx, dy = pts[j + 1][0] - pts[j][0], pts[j + 1][1] - pts[j][1]
            if j in self._marked or abs(wrap_angle(math.atan2(dy, dx) - heading)) > \
                    self.params.straight_rad:
                break
            total += math.hypot(dx, dy)
        return total

    def _exit_mps(self, k: int) -> float:
        """The speed [m/s] a curve may end at on waypoint k: what the straight run on
        from there allows, braking to its end (0 where the route turns there or ends)."""
        lim = self.params.limits
        return min(lim.max_speed_mps,
                   math.sqrt(2 * lim.max_accel_mps2 * self._straight_from(k)))

    def _enter_uturn(self, x: float, y: float, v: float) -> None:
        """Onto the U-turn's curve from the straight run towards the lane's end, if the
        robot is on that run and no faster than the curve allows where it is; else the
        turn is driven point-and-go."""
        k, last = self._uturn_at
        if self.index < k or self.turning:
            return  # not yet on the run into the lane's end
        self._uturn_at = None
        if self.index > k:
            return
        pts = uturn_points(self.waypoints[k - 1], self.waypoints[k:last + 1])
        if pts is None:
            return
        lim = self.params.limits
        curve = uturn_curve(pts, lim, self._exit_mps(last))
        # Where the curve passes each of the route's waypoints, the lane's end among
        # them (not a point of the curve where the turn reaches past it).
        at = [0.0]
        for j in range(k, last + 1):
            lo = int(np.searchsorted(curve.s, at[-1]))
            gap = np.hypot(curve.xy[lo:, 0] - self._xy[j][0], curve.xy[lo:, 1] - self._xy[j][1])
            at.append(float(curve.s[lo + int(np.argmin(gap))]))
        at[-1] = float(curve.s[-1])
        curve = Curve(curve.xy, curve.s, curve.theta, curve.kappa, curve.speed, np.array(at))
        seg = pts[1] - pts[0]
        length = float(np.hypot(*seg))
        along = ((x - pts[0][0]) * seg[0] + (y - pts[0][1]) * seg[1]) / length
        across = ((y - pts[0][1]) * seg[0] - (x - pts[0][0]) * seg[1]) / length
        j = int(np.searchsorted(curve.s, max(along, 0.0)))
        if not 0 <= along < curve.vertex_s[1] or j >= len(curve.s) or \
                abs(across) > TRACK_ABORT_M / 2 or \
                abs(v) > curve.speed[j] + lim.max_accel_mps2 * self.params.dt_s:
            return
        self._run = _Run(curve, k - 1, last, j, lim.max_speed_mps)

    def _curve_from(self, first: int) -> _Run | None:
        """The leg from stop ``first`` to the next stop as a curve, when it has a marked
        vertex (the legs the route's maker checked: ``fleet.core.cornering.legs``)."""
        if first not in self._starts and (first in self._marked or not self._turns_at(first)):
            return None  # not where a leg starts (the robot came off a curve)
        last, marked = self._leg_from(first)
        if not marked:
            return None
        pts = self.waypoints[first:last + 1]
        inner = np.ones(len(pts), dtype=bool)
        return _Run(leg_curve(pts, inner, self.params.limits), first, last)

    def _leg_from(self, first: int) -> tuple[int, bool]:
        """The stop that ends the leg from waypoint ``first`` (the next start, or the
        next vertex that turns and is not marked), and whether the leg has a marked
        vertex."""
        n = len(self._xy)
        last = first + 1
        marked = False
        while last < n - 1 and last not in self._starts and (
                last in self._marked or not self._turns_at(last)):
            marked |= last in self._marked
            last += 1
        return last, marked

    def _starts_curve(self, k: int) -> bool:
        """Waypoint k starts a leg driven as a curve (a route's or an extension's first
        waypoint): the robot must stand there, as the curve's speed profile does."""
        return bool(self._marked) and k in self._starts and self._leg_from(k)[1]

    def _speed_limit(self, x: float, y: float, v: float) -> float:
        """The largest speed [m/s] from which the robot can still brake to a stop at the
        next vertex that turns, one control period of travel held back for the
        command's delay."""
        p = self.params
        lim = p.limits
        pts = self._xy
        tx, ty = pts[self.index]
        s = math.hypot(tx - x, ty - y)
        heading = math.atan2(ty - y, tx - x)
        reach = lim.max_speed_mps ** 2 / (2 * lim.max_accel_mps2) + lim.max_speed_mps * p.dt_s
        for k in range(self.index, len(pts)):
            if k + 1 >= len(pts) or self._starts_curve(k):
                # The route's end, or a curve that starts from a stop there: a route's
                # first waypoint in line with the way to it was driven through at full
                # speed onto a curve (turtlebot3_world: off it and into a pillar).
                break
            dx, dy = pts[k + 1][0] - pts[k][0], pts[k + 1][1] - pts[k][1]
            length = math.hypot(dx, dy)
            if length < 1e-9:
                continue
            # Against the run's heading (not segment by segment): small turns do not
            # add up to a drift the robot would drive through.  The route's first
            # waypoint is passed only with the way on within the heading tolerance
            # (``_passed``): else it is a stop.  Driven at full speed towards one whose
            # way on turned by 0.017 rad, the robot went past it, not within its 3 mm,
            # turned back to it while braking, and swung into a wall (ipa_office_e).
            bend = p.heading_tolerance_rad if k == 0 else p.straight_rad
            if abs(wrap_angle(math.atan2(dy, dx) - heading)) > bend or \
                    (self.reverse and self._backed_m + s + length > p.reverse_max_m + 1e-9):
                break  # a stop: a turn, or where a robot backing up turns round
            s += length
            if s > reach:
                return lim.max_speed_mps
        return min(lim.max_speed_mps, math.sqrt(2 * lim.max_accel_mps2 *
                                                max(s - abs(v) * p.dt_s, 0.0)))

    def _track(self, x: float, y: float, theta: float, v: float) -> tuple[float, float] | None:
        """The command on the curve being driven, or None once it is over (the robot at
        its end, or thrown off it: then a stop)."""
        run = self._run
        c = run.curve
        p = self.params
        lim = p.limits
        lo = run.sample
        hi = min(lo + TRACK_WINDOW, len(c.s))
        gap = (c.xy[lo:hi, 0] - x) ** 2 + (c.xy[lo:hi, 1] - y) ** 2
        j = lo + int(np.argmin(gap))
        run.sample = j
        while self.index < run.last and c.vertex_s[self.index - run.first] <= c.s[j]:
            self.index += 1
        th = float(c.theta[j])
        e_y = math.cos(th) * (y - c.xy[j, 1]) - math.sin(th) * (x - c.xy[j, 0])
        e_th = wrap_angle(theta - th)
        tolerance = self.tolerance_m if self.tolerance_m > 0 else p.position_tolerance_m
        ex, ey = self._xy[run.last]
        if j == len(c.s) - 1 or (math.hypot(ex - x, ey - y) <= tolerance
                                 and float(c.s[-1] - c.s[j]) <= END_ARC_M):
            self._run = None
            self.index = run.last  # reached, or the last few millimetres point-and-go
            return None
        if abs(e_y) > TRACK_ABORT_M or abs(e_th) > TRACK_ABORT_RAD:
            self._run = None
            self.turning = True
            return None
        ahead = float(c.s[j]) + abs(v) * p.dt_s
        v_ref = float(np.interp(ahead, c.s, c.speed))
        v_ref = max(v_ref, min(0.02, math.sqrt(2 * lim.max_accel_mps2 *
                                              max(float(c.s[-1]) - ahead, 0.0))))
        dv = lim.max_accel_mps2 * p.dt_s
        v_next = min(max(v_ref, v - dv), v + dv)
        k_th = 2 * v_next / TRACK_LENGTH_M + TRACK_HEADING_GAIN
        omega = v_next * float(np.interp(ahead, c.s, c.kappa)) - k_th * e_th - \
            v_next * e_y / TRACK_LENGTH_M ** 2
        return v_ref, max(-lim.max_turn_rate_rps, min(lim.max_turn_rate_rps, omega))

    def command(self, x: float, y: float, theta: float, v: float = 0.0,
                omega: float = 0.0) -> tuple[float, float]:
        """(v [m/s], omega [rad/s]) to send for pose (x, y, theta) and velocity (v, omega);
        v < 0 while the robot backs up."""
        if self.reverse:
            if self._last_xy is not None:
                self._backed_m += math.hypot(x - self._last_xy[0], y - self._last_xy[1])
            theta, v = theta + math.pi, -v
        self._last_xy = (x, y)
        speed, turn = self._command(x, y, theta, v, omega)
        return (-speed if self.reverse else speed), turn

    def _command(self, x: float, y: float, theta: float, v: float,
                 omega: float) -> tuple[float, float]:
        """``command`` in the frame the robot drives forwards in."""
        p = self.params
        lim = p.limits
        if self._uturn_at is not None and self._run is None:
            if self.reverse:
                self._uturn_at = None  # backing up: its turns are stops, within the budget
            else:
                self._enter_uturn(x, y, v)
        if self._run is not None:
            tracked = self._track(x, y, theta, v)
            if tracked is not None:
                return tracked
        tolerance = self.tolerance_m if self.tolerance_m > 0 else p.position_tolerance_m
        while not self.done:
            tx, ty = self._xy[self.index]
            if math.hypot(tx - x, ty - y) <= tolerance or self._passed(x, y, theta):
                self.index += 1
                # A leg that starts here and is driven as a curve is turned onto along
                # the curve's own first heading (the bearing to the next waypoint from
                # a few millimetres off the stop is not it).
                self._next_run = self._curve_from(self.index - 1) \
                    if self._marked and not self.done else None
                # Passed at speed (in line, or off a curve's end onto the straight run
                # on): within the driving band of the heading error, not a turn in
                # place.  A waypoint turning by 0.017 rad, under STRAIGHT_RAD, was
                # passed at 0.28 m/s and the robot told to turn by that much in place
                # swung round as it braked, into a wall 3 mm off (ipa_office_e).
                slack = DRIVING_BAND if abs(v) > ROLLING_MPS else 1.0
                self.turning = self.done or self._needs_turn(x, y, theta, slack) or (
                    self.reverse and (self._next_run is not None  # a curve: forwards
                                      or self._over_budget(self.index, x, y)))
                continue
            break
        if self.done:
            return 0.0, 0.0
        error = self._heading_error(x, y, theta)
        if self.turning and self._faced != self.index:
            # Chosen as the robot reaches the stop: turning towards the way on while it
            # still rolls and then backing up swung it 0.1 rad out and back.
            self._faced = self.index
            if self._faces_about(x, y, error):
                self.reverse = not self.reverse
                self._backed_m = 0.0
                theta, v = theta + math.pi, -v
                error = wrap_angle(error + math.pi)
        if self.turning and abs(error) <= p.heading_tolerance_rad and abs(omega) < 0.2:
            self.turning = False
        elif not self.turning and abs(error) > DRIVING_BAND * p.heading_tolerance_rad:
            self.turning = True
        rate = min(lim.max_turn_rate_rps,
                   math.sqrt(2 * lim.max_angular_accel_rps2 * max(abs(error) - 0.5 *
                                                                   abs(omega) * p.dt_s, 0.0)))
        if self.turning:
            return 0.0, math.copysign(rate, error)
        if self._next_run is not None:
            self._run, self._next_run = self._next_run, None
            tracked = self._track(x, y, theta, v)
            if tracked is not None:
                return tracked
            error = self._heading_error(x, y, theta)
        speed = self._speed_limit(x, y, v)
        omega_cmd = p.heading_gain * error
        line = self._line(x, y, theta, speed)
        if line is not None:
            omega_cmd = line
        turn = max(-lim.max_turn_rate_rps, min(lim.max_turn_rate_rps, omega_cmd))
        return speed, turn

    def _faces_about(self, x: float, y: float, error: float) -> bool:
        """At a stop, turning by ``error`` [rad] onto the way on: whether to change
        between driving forwards and backing up.  Backing up where the turn is above
        REVERSE_RAD and the leg on is at most ``reverse_max_m``; forwards where the leg
        is longer, or the way on lies ahead of the robot's front."""
        limit = self.params.reverse_max_m
        if limit <= 0 and not self.reverse:
            return False  # off: no leg to measure
        return turns_about(error, self.reverse, self._backed_m, self._leg_m(x, y), limit)

    def _over_budget(self, k: int, x: float, y: float) -> bool:
        """Backing up, the robot at (x, y) would pass ``reverse_max_m`` before it reaches
        waypoint k: it stops before it and turns round."""
        if not self.reverse or k >= len(self._xy):
            return False
        tx, ty = self._xy[k]
        return self._backed_m + math.hypot(tx - x, ty - y) > self.params.reverse_max_m + 1e-9

    def _leg_m(self, x: float, y: float) -> float:
        """The length [m] of the straight leg from (x, y) to the next stop, through the
        waypoints in line; infinite where a curve starts (driven forwards)."""
        if self._next_run is not None:
            return math.inf
        pts = self._xy
        tx, ty = pts[self.index]
        total = math.hypot(tx - x, ty - y)
        heading = math.atan2(ty - y, tx - x)
        for k in range(self.index, len(pts) - 1):
            if self._starts_curve(k) or k in self._marked:
                break
            dx, dy = pts[k + 1][0] - pts[k][0], pts[k + 1][1] - pts[k][1]
            if abs(wrap_angle(math.atan2(dy, dx) - heading)) > self.params.straight_rad:
                break
            total += math.hypot(dx, dy)
        return total

    def _line(self, x: float, y: float, theta: float, v: float) -> float | None:
        """On a route reached within a tight tolerance (``tolerance_m``: along walls),
        the turn rate that keeps the robot on the segment from the last waypoint to the
        one it approaches (lateral error e_y, heading error e_theta against the
        segment's heading; the gains of the curve tracker), or None: elsewhere the
        robot steers at the waypoint.  A robot that stopped a few millimetres off a
        waypoint and steered at the next drove that far off the checked segment along
        its whole length (an edge-pass leg 2 mm clear of a wall)."""
        k = self.index
        if self.tolerance_m <= 0 or k == 0 or k in self._starts:
            return None
        (ax, ay), (bx, by) = self._xy[k - 1], self._xy[k]
        length = math.hypot(bx - ax, by - ay)
        if length < LINE_MIN_M or math.hypot(bx - x, by - y) < LINE_END_M:
            return None  # the last centimetres: at the waypoint itself
        heading = math.atan2(by - ay, bx - ax)
        e_y = ((y - ay) * (bx - ax) - (x - ax) * (by - ay)) / length
        e_th = wrap_angle(theta - heading)
        k_th = 2 * v / TRACK_LENGTH_M + TRACK_HEADING_GAIN
        return -k_th * e_th - v * e_y / TRACK_LENGTH_M ** 2

    def _passed(self, x: float, y: float, theta: float) -> bool:
        """The robot has driven past the waypoint it approaches, one it drives through in
        line (not the last, no curve starting there, turning less than straight_rad;
        the first one: the way on within the heading tolerance of the robot's heading),
        on the line to the next within the default position tolerance.  A tight
        ``tolerance_m`` (3 mm on visit routes) is not met by a robot that moves 1.5 cm a
        tick at full speed: it overshot such a waypoint, stopped and turned back."""
        k = self.index
        if k + 1 >= len(self._xy) or self._starts_curve(k):
            return False
        (tx, ty), (nx, ny) = self._xy[k], self._xy[k + 1]
        dx, dy = nx - tx, ny - ty
        length = math.hypot(dx, dy)
        if length < 1e-9:
            return True
        if k == 0:
            if abs(wrap_angle(math.atan2(dy, dx) - theta)) > self.params.heading_tolerance_rad:
                return False
        elif self._turns_at(k):
            return False
        if self._over_budget(k + 1, x, y):
            return False  # backing up ends here
        along = ((x - tx) * dx + (y - ty) * dy) / length
        across = abs((x - tx) * dy - (y - ty) * dx) / length
        return along >= 0.0 and across <= self.params.position_tolerance_m

    def _heading_error(self, x: float, y: float, theta: float) -> float:
        """The heading to turn by [rad]: onto the curve about to be driven, else towards
        the waypoint being approached."""
        if self._next_run is not None:
            return wrap_angle(float(self._next_run.curve.theta[0]) - theta)
        tx, ty = self._xy[self.index]
        return wrap_angle(math.atan2(ty - y, tx - x) - theta)

    def _needs_turn(self, x: float, y: float, theta: float, slack: float = 1.0) -> bool:
        return abs(self._heading_error(x, y, theta)) > slack * self.params.heading_tolerance_rad
