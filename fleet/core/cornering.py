"""Turns driven through: which vertices of a route the robot may take without stopping,
and how fast (pure).

The point-and-go base stops at every vertex that turns and turns in place, which is
what keeps it on the checked segments.  An edge pass along a wall made of map pixels,
or a string-pulled leg, turns by a few degrees at hundreds of vertices, and a stop at
each costs about a second.  Such a turn can be driven through instead, with a bounded
cut of the corner:

The robot turns by phi with the fastest rest-to-rest rate profile the angular
acceleration limit alpha allows (the in-place turn's profile: T = 2 sqrt(phi / alpha))
while driving on at speed v, starting D = v sqrt(phi / alpha) before the vertex (half
the distance it drives during the turn) and aiming at the next waypoint from there.
Its path then stays inside the triangle of the switching point S, the vertex V and the
next waypoint W, at most D sin(phi) from V (the distance from V to the chord S-W).
With the cut bounded by CORNER_CUT_M:

    v_k = min(v_max, cut / (sin(phi) sqrt(phi / alpha)), (L / 4) / sqrt(phi / alpha))

(L the shorter of the two segments at the vertex: a turn is over well before the next
one's window), for phi up to FLOW_MAX_RAD (the turn's peak rate sqrt(phi alpha) stays
below the turn-rate limit) and segments of at least MIN_FLOW_SEGMENT_M: on an offset
arc's few-centimetre segments the robot aims at a waypoint so close that its heading
lags from one turn into the next, and it left the corner's triangle (6 mm towards a
wall, bundled map); such vertices stop.  Whoever makes a route checks that the footprint stays
clear along the chord S-W (``flow_vertices``): with the checked segments S-V and V-W,
the disk swept over the triangle is covered.  Other turns stop, as before.
"""

from __future__ import annotations

import math

import numpy as np

from fleet.core.geometry import segment_is_clear
from fleet.core.kinematics import DriveLimits

FLOW_MAX_RAD = 0.6  # turns up to this are driven through [rad]
CORNER_CUT_M = 0.01  # a turn driven through leaves the path by at most this, inwards [m]
MIN_CORNER_SPEED_MPS = 0.03  # slower than this a stop and a turn in place is as good
MIN_FLOW_SEGMENT_M = 0.1  # both segments at a turn driven through are this long [m]


def turn_angles(points: np.ndarray) -> np.ndarray:
    """|heading change| [rad] at each vertex of a polyline (0 at both ends)."""
    steps = np.diff(np.asarray(points, dtype=float), axis=0)
    heading = np.arctan2(steps[:, 1], steps[:, 0])
    turn = np.abs(np.angle(np.exp(1j * np.diff(heading))))
    return np.r_[0.0, turn, 0.0]


def corner_speed(turn_rad: float, before_m: float, after_m: float, limits: DriveLimits,
                 cut_m: float = CORNER_CUT_M) -> float:
    """The speed [m/s] to pass a vertex turning by ``turn_rad`` between segments of
    ``before_m`` and ``after_m`` (0 when it is not driven through: a stop)."""
    if turn_rad <= 0.0:
        return limits.max_speed_mps
    if turn_rad > FLOW_MAX_RAD or min(before_m, after_m) < MIN_FLOW_SEGMENT_M:
        return 0.0
    lag = math.sqrt(turn_rad / limits.max_angular_accel_rps2)  # D / v [s]
    v = min(limits.max_speed_mps, cut_m / (math.sin(turn_rad) * lag),
            0.25 * min(before_m, after_m) / lag)
    return v if v >= MIN_CORNER_SPEED_MPS else 0.0


def corner_window_m(turn_rad: float, speed_mps: float, limits: DriveLimits) -> float:
    """D [m]: how far before a vertex a robot at ``speed_mps`` starts its turn."""
    return speed_mps * math.sqrt(turn_rad / limits.max_angular_accel_rps2)


def flow_vertices(points_px: np.ndarray, blocked_padded: np.ndarray, radius_px: float,
                  px_m: float, limits: DriveLimits, straight_rad: float) -> np.ndarray:
    """Per vertex of a route [px]: True when the robot may drive through it (a turn
    above ``straight_rad`` with a corner speed, whose chord from the switching point to
    the next vertex keeps the disk of ``radius_px`` clear)."""
    pts = np.asarray(points_px, dtype=float)
    n = len(pts)
    out = np.zeros(n, dtype=bool)
    if n < 3:
        return out
    turn = turn_angles(pts)
    seg = np.hypot(*np.diff(pts, axis=0).T)
    for k in np.nonzero((turn > straight_rad) & (turn <= FLOW_MAX_RAD))[0]:
        v = corner_speed(float(turn[k]), seg[k - 1] * px_m, seg[k] * px_m, limits)
        if v <= 0.0:
            continue
        d_px = corner_window_m(float(turn[k]), v, limits) / px_m
        s = pts[k] - (pts[k] - pts[k - 1]) * (d_px / max(seg[k - 1], 1e-12))
        out[k] = segment_is_clear(blocked_padded, s[0], s[1], pts[k + 1, 0], pts[k + 1, 1],
                                  radius_px)
    return out
