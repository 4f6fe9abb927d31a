"""Turns driven through as curves: which vertices of a route the robot may take without
stopping, the curve it drives there, and how fast (pure).

The point-and-go base stops at every vertex that turns and turns in place, which is
what keeps it on the checked segments.  An edge pass along a wall made of map pixels
turns by 0.1-0.5 rad every few centimetres (each pixel corner's offset is an arc), and
a stop at each costs about a second.  The vertices a route marks (``flow``) are rounded
off instead, and the robot drives the rounded route as one curve:

* **Fillets.**  A vertex V turning by phi between segments of lengths L1 and L2 is
  rounded by the circular arc tangent to both segments at the distance

      d = min(L1 / 2, L2 / 2, CORNER_CUT_M / tan(|phi| / 4))

  from V (radius rho = d / tan(|phi| / 2); the arc passes d tan(|phi| / 4) inside V).
  Half a segment at most: fillets never overlap and do not depend on whether the
  neighbours are rounded too, and on an offset arc's vertices they join into the arc.
* **A curvature the robot can follow.**  A curvature step asks for a step of the turn
  rate, which the angular acceleration limit does not allow.  The heading along the
  rounded leg is averaged over SMOOTHING_M (the curvature then ramps into and out of
  each fillet; over less towards the stops, so that the leg still starts and ends along
  its first and last segments) and the curve is the integral of that heading from the
  leg's start, shifted by the fraction of a millimetre that makes it end on the leg's
  last vertex.
* **Speed.**  On curvature kappa the turn rate v kappa stays within TURN_SHARE of the
  turn-rate limit, and the turn rate changes at d(omega)/dt = v^2 dkappa/ds +
  kappa dv/dt: each term is kept within ANGULAR_SHARE of the angular acceleration
  limit alpha (v <= sqrt(share alpha / |dkappa/ds|), |dv/dt| <= share alpha / |kappa|).
  A forward and a backward pass from a stop at both ends give the speed profile.

Whoever makes a route checks the curve itself against the map (``flow_vertices``: its
SAMPLE_M chords, with the radius the caller checks its routes with, which allows for
the tracker's millimetre) and leaves the marks where it is clear; the base
(``fleet.core.controller``) builds the same curve from the same waypoints and tracks
it, and ``fleet plan`` times its plan with the same profile (``fleet.core.trajectory``).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np

from fleet.core.geometry import blocked_segments
from fleet.core.kinematics import DriveLimits

FLOW_MAX_RAD = 0.6  # turns up to this are rounded off [rad]
CORNER_CUT_M = 0.01  # a fillet passes at most this inside its vertex [m]
SMOOTHING_M = 0.04  # the curvature is averaged over this arc length [m]
SAMPLE_M = 0.005  # the curve's sample spacing [m]
TURN_SHARE = 0.8  # of the turn-rate limit, on a curve
ANGULAR_SHARE = 0.4  # of the angular acceleration limit, for each of its two terms
MIN_CORNER_SPEED_MPS = 0.03  # a curve slower than this somewhere: a stop is as good
# A lane's U-turn (its end, the shift to the next lane, that lane's start: two quarter
# turns one lane apart) is driven as one curve from this far before the lane's end [m]:
# fillets of up to half the shift, the curvature ramped over UTURN_SMOOTHING_M.  Turned
# in place, each quarter turn costs about 2.15 s more than driving straight on.
UTURN_LEAD_M = 0.3
UTURN_CUT_M = 0.07  # a U-turn's fillet passes at most this inside its vertex [m]
UTURN_SMOOTHING_M = 0.16
UTURN_TURN_RAD = (1.2, 1.95)  # each of a U-turn's two turns, same side [rad]


def turn_angles(points: np.ndarray) -> np.ndarray:
    """|heading change| [rad] at each vertex of a polyline (0 at both ends)."""
    return np.abs(signed_turns(points))


def signed_turns(points: np.ndarray) -> np.ndarray:
    """Heading change [rad, left +] at each vertex of a polyline (0 at both ends)."""
    steps = np.diff(np.asarray(points, dtype=float), axis=0)
    heading = np.arctan2(steps[:, 1], steps[:, 0])
    return np.r_[0.0, np.angle(np.exp(1j * np.diff(heading))), 0.0]


@dataclass(frozen=True)
class Curve:
    """One leg of a route driven as a curve, from a stop to a stop.

    Attributes:
        xy: (N, 2) samples [m], SAMPLE_M apart along the curve (the last one closer).
        s: (N,) arc length of each sample [m].
        theta: (N,) heading [rad] (unwrapped).
        kappa: (N,) curvature [1/m], left positive.
        speed: (N,) speed profile [m/s], 0 at both ends.
        vertex_s: arc length [m] at which the curve passes each of the leg's points.
    """

    xy: np.ndarray
    s: np.ndarray
    theta: np.ndarray
    kappa: np.ndarray
    speed: np.ndarray
    vertex_s: np.ndarray

    @property
    def times_s(self) -> np.ndarray:
        """(N,) time [s] at which the robot passes each sample, at the speed profile
        (the mean of the two samples' speeds over each step)."""
        mean = 0.5 * (self.speed[:-1] + self.speed[1:])
        return np.r_[0.0, np.cumsum(np.diff(self.s) / np.maximum(mean, 1e-9))]


def fillet_distances(points: np.ndarray, rounded: np.ndarray,
                     cut_m: float = CORNER_CUT_M) -> np.ndarray:
    """d [m] per vertex of a leg (see the module; ``cut_m`` in place of CORNER_CUT_M): 0
    where the vertex is not rounded."""
    pts = np.asarray(points, dtype=float)
    n = len(pts)
    length = np.hypot(*np.diff(pts, axis=0).T)
    turn = np.abs(signed_turns(pts))
    d = np.zeros(n)
    for k in range(1, n - 1):
        if not rounded[k] or turn[k] <= 0.0:
            continue
        d[k] = min(length[k - 1] / 2, length[k] / 2, cut_m / math.tan(turn[k] / 4))
    return d


def leg_curve(points_m: np.ndarray, rounded: np.ndarray, limits: DriveLimits,
              cut_m: float = CORNER_CUT_M, smoothing_m: float = SMOOTHING_M,
              start_mps: float = 0.0, end_mps: float = 0.0) -> Curve:
    """The curve of a leg (points [m], from a stop to a stop) whose ``rounded`` inner
    vertices are rounded off (see the module); other inner vertices keep their kink.
    ``cut_m`` and ``smoothing_m`` replace CORNER_CUT_M and SMOOTHING_M; ``start_mps``,
    ``end_mps`` > 0: the leg starts or ends at up to that speed instead of a stop."""
    pts = np.asarray(points_m, dtype=float)
    rounded = np.asarray(rounded, dtype=bool).copy()
    rounded[0] = rounded[-1] = False
    steps = np.diff(pts, axis=0)
    length = np.hypot(*steps.T)
    heading = np.unwrap(np.arctan2(steps[:, 1], steps[:, 0]))
    turn = np.abs(np.diff(heading))
    d = fillet_distances(pts, rounded, cut_m)
    arc = np.zeros(len(pts))
    inner = d[1:-1] > 0
    # A fillet's arc is d / tan(turn / 2) x turn, 2 d in the limit of no turn (a vertex
    # in line whose turn two computations round differently: 0 / tan(0) was NaN).
    bent = inner & (turn > 1e-9)
    arc[1:-1][bent] = d[1:-1][bent] / np.tan(turn[bent] / 2) * turn[bent]
    arc[1:-1][inner & ~bent] = 2 * d[1:-1][inner & ~bent]
    # Where the curve passes each vertex (its fillet's middle), and the heading as a
    # function of arc length: piecewise linear, turning over each fillet.
    vertex_s = np.r_[0.0, np.cumsum(length)] - np.cumsum(2 * d - arc) + (d - arc / 2)
    vertex_s[0] = 0.0
    total = float(vertex_s[-1])
    knots_s = np.r_[0.0, np.column_stack([vertex_s[1:-1] - arc[1:-1] / 2,
                                          vertex_s[1:-1] + arc[1:-1] / 2]).ravel(), total]
    knots_th = np.r_[heading[0], np.column_stack([heading[:-1], heading[1:]]).ravel(),
                     heading[-1]]
    n = max(math.ceil(total / SAMPLE_M), 1)
    s = np.r_[np.arange(n) * SAMPLE_M, total]
    # The heading averaged over SMOOTHING_M (the curvature then is the average of the
    # fillets' over it), over less towards the stops, so that the leg starts and ends
    # along its first and last segments (at a stop the turn rate may change at once).
    raw = np.interp(s, knots_s, knots_th)
    cum = np.r_[0.0, np.cumsum(0.5 * (raw[:-1] + raw[1:]) * np.diff(s))]
    idx = np.arange(len(s))
    half = np.minimum.reduce([np.full(len(s), round(smoothing_m / 2 / SAMPLE_M)), idx,
                              len(s) - 1 - idx])
    lo, hi = idx - half, idx + half
    width = s[hi] - s[lo]
    theta = np.where(half > 0, (cum[hi] - cum[lo]) / np.maximum(width, 1e-12), raw)
    smooth = np.diff(theta)  # per cell [rad]
    mid_theta = theta[:-1] + 0.5 * smooth
    ds = np.diff(s)
    xy = pts[0] + np.r_[np.zeros((1, 2)), np.cumsum(
        ds[:, None] * np.column_stack([np.cos(mid_theta), np.sin(mid_theta)]), axis=0)]
    # The averaging leaves the end a little off the last point (a fraction of a
    # millimetre): shifted back along the way, in proportion to the arc length.
    xy -= (xy[-1] - pts[-1]) * (s / max(total, 1e-12))[:, None]
    per_cell = smooth / np.maximum(ds, 1e-12)
    kappa = np.zeros(len(s))
    kappa[:-1] += 0.5 * per_cell
    kappa[1:] += 0.5 * per_cell
    cap, accel = speed_caps(s, kappa, limits, start_mps, end_mps)
    return Curve(xy, s, theta, kappa, _passes(s, cap, accel), vertex_s)


def with_end_speed(curve: Curve, limits: DriveLimits, start_mps: float, end_mps: float
                   ) -> Curve:
    """The curve with its speed profile made again for a start and an end at up to
    ``start_mps`` and ``end_mps`` (0: a stop)."""
    cap, accel = speed_caps(curve.s, curve.kappa, limits, start_mps, end_mps)
    return Curve(curve.xy, curve.s, curve.theta, curve.kappa, _passes(curve.s, cap, accel),
                 curve.vertex_s)


def speed_caps(s: np.ndarray, kappa: np.ndarray, limits: DriveLimits,
               start_mps: float = 0.0, end_mps: float = 0.0
               ) -> tuple[np.ndarray, np.ndarray]:
    """(speed cap [m/s], acceleration limit [m/s^2]) per sample of a curve (see the
    module); the caps at both ends are ``start_mps`` and ``end_mps`` (0: stops)."""
    lim = limits
    k = np.abs(kappa)
    dk = np.abs(np.gradient(kappa, s)) if len(s) > 2 else np.zeros_like(s)
    alpha = ANGULAR_SHARE * lim.max_angular_accel_rps2
    cap = np.minimum(lim.max_speed_mps, TURN_SHARE * lim.max_turn_rate_rps / np.maximum(k, 1e-9))
    cap = np.minimum(cap, np.sqrt(alpha / np.maximum(dk, 1e-9)))
    accel = np.minimum(lim.max_accel_mps2, alpha / np.maximum(k, 1e-9))
    cap[0] = min(cap[0], start_mps)
    cap[-1] = min(cap[-1], end_mps)
    return cap, accel


@numba.njit(cache=True)
def _passes(s, cap, accel):
    """Forward and backward passes: the fastest speeds under ``cap`` that accelerate and
    brake within ``accel`` between samples."""
    v = cap.copy()
    for i in range(1, len(s)):
        a = min(accel[i - 1], accel[i])
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2.0 * a * (s[i] - s[i - 1])))
    for i in range(len(s) - 2, -1, -1):
        a = min(accel[i], accel[i + 1])
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2.0 * a * (s[i + 1] - s[i])))
    return v


def legs(turn: np.ndarray, marks: np.ndarray, straight_rad: float) -> list[tuple[int, int]]:
    """(first, last) vertex of each leg of a route: legs end at the vertices that turn
    by more than ``straight_rad`` and are not marked, and at the route's ends."""
    n = len(turn)
    stops = [0] + [k for k in range(1, n - 1) if turn[k] > straight_rad and not marks[k]] + \
        [n - 1]
    return list(itertools.pairwise(stops))


def route_curves(points_m: np.ndarray, marks: np.ndarray, limits: DriveLimits,
                 straight_rad: float) -> dict[int, Curve]:
    """The curve of each leg of a route [m] that rounds a marked vertex, by its first
    vertex (legs without one are driven point-and-go)."""
    pts = np.asarray(points_m, dtype=float)
    marks = np.asarray(marks, dtype=bool)
    turn = turn_angles(pts)
    out = {}
    for a, b in legs(turn, marks, straight_rad):
        inner = np.zeros(b - a + 1, dtype=bool)
        inner[1:-1] = True  # every inner vertex of a leg is rounded or nearly straight
        if marks[a + 1:b].any():
            out[a] = leg_curve(pts[a:b + 1], inner, limits)
    return out


def flow_vertices(points_m: np.ndarray, to_px: Callable[[np.ndarray], np.ndarray],
                  blocked_padded: np.ndarray, radius_px: float, limits: DriveLimits,
                  straight_rad: float) -> np.ndarray:
    """Per vertex of a route [m]: True when the robot may drive through it (see the
    module): a turn above ``straight_rad`` and up to FLOW_MAX_RAD, on a leg whose curve
    keeps the disk of ``radius_px`` clear and nowhere needs to be slower than
    MIN_CORNER_SPEED_MPS.  ``to_px`` maps (N, 2) points [m] to the pixels (row, col)
    of ``blocked_padded``.  Where a curve fails, the
    marked vertex nearest to the failure is left out and the legs are built again."""
    metres = np.asarray(points_m, dtype=float).reshape(-1, 2)
    n = len(metres)
    marks = np.zeros(n, dtype=bool)
    if n < 3:
        return marks
    turn = turn_angles(metres)
    marks[1:-1] = (turn[1:-1] > straight_rad) & (turn[1:-1] <= FLOW_MAX_RAD)
    queue = legs(turn, marks, straight_rad)
    while queue:  # legs are independent: a failing one is split where marks go
        a, b = queue.pop()
        if not marks[a + 1:b].any():
            continue
        curve = leg_curve(metres[a:b + 1], np.ones(b - a + 1, dtype=bool), limits)
        fail = _failing_samples(curve, to_px, blocked_padded, radius_px, limits)
        if not fail:
            continue
        candidates = np.arange(a + 1, b)[marks[a + 1:b]]
        at = curve.vertex_s[candidates - a]
        bad = sorted({int(candidates[np.argmin(np.abs(at - curve.s[f]))]) for f in fail})
        marks[bad] = False
        queue += list(itertools.pairwise([a, *bad, b]))
    return marks


def _failing_samples(curve: Curve, to_px: Callable[[np.ndarray], np.ndarray],
                     blocked_padded: np.ndarray, radius_px: float,
                     limits: DriveLimits) -> list[int]:
    """Samples of a curve that end a chord that is not clear (chords of SAMPLE_M: on a
    4 cm radius their sagitta is below 0.1 mm); else the slowest one when its speed cap
    is below MIN_CORNER_SPEED_MPS."""
    px = np.ascontiguousarray(to_px(curve.xy), dtype=np.float64)
    out = (np.flatnonzero(blocked_segments(blocked_padded, px, radius_px)) + 1).tolist()
    cap, _ = speed_caps(curve.s, curve.kappa, limits)
    cap[0] = cap[-1] = math.inf
    if not out and cap.min() < MIN_CORNER_SPEED_MPS:
        out.append(int(np.argmin(cap)))
    return out


def uturn_points(before: np.ndarray, through: np.ndarray) -> np.ndarray | None:
    """The points [m] of a lane's U-turn driven as a curve: from UTURN_LEAD_M before the
    lane's end ``through[0]`` (on the way from ``before``) through ``through`` (the end,
    the shift, the next lane's start; the shift may lie beyond the end, the turn then
    reaching past it); None when the route does not turn there as a U (two turns, each
    within UTURN_TURN_RAD, to the same side).  Points in line on the way are left out."""
    end = np.asarray(through[0], dtype=float)
    way = end - np.asarray(before, dtype=float)
    gap = float(np.hypot(*way))
    if gap < 1e-9:
        return None
    pts = np.vstack([end - way / gap * UTURN_LEAD_M, np.asarray(through, dtype=float)])
    turn = signed_turns(pts)
    bent = np.abs(turn) > 1e-6
    bends = turn[bent]
    lo, hi = UTURN_TURN_RAD
    if len(bends) != 2 or bends[0] * bends[1] <= 0 or \
            not (lo <= abs(bends[0]) <= hi and lo <= abs(bends[1]) <= hi):
        return None
    # Points in line dropped: a fillet reaches up to half of each segment beside it.
    bent[0] = bent[-1] = True
    return pts[bent]


def uturn_curve(points_m: np.ndarray, limits: DriveLimits, end_mps: float = 0.0) -> Curve:
    """The curve of a U-turn's points (``uturn_points``), entered at speed."""
    return leg_curve(points_m, np.ones(len(points_m), dtype=bool), limits, UTURN_CUT_M,
                     UTURN_SMOOTHING_M, limits.max_speed_mps, end_mps)


def uturn_is_clear(points_m: np.ndarray, to_px: Callable[[np.ndarray], np.ndarray],
                   blocked_padded: np.ndarray, radius_px: float, limits: DriveLimits) -> bool:
    """The U-turn's curve keeps the disk of ``radius_px`` clear and is nowhere slower
    than MIN_CORNER_SPEED_MPS (see ``flow_vertices``)."""
    return not _failing_samples(uturn_curve(points_m, limits), to_px, blocked_padded,
                                radius_px, limits)
