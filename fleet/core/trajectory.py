"""Timed trajectories of offline plans, as the point-and-go robot base drives them.

A path is a polyline in the map frame [m].  The robot starts facing along the first
segment and, like the base's controller (``fleet.core.controller``), drives each
straight run (consecutive segments turning by less than ``straight_rad`` are one run)
from a stop to a stop, and turns in place between runs.  Both motions follow the drive
limits (``fleet.core.kinematics.DriveLimits``) with a trapezoid profile: a straight run
of length s takes s / v + v / a when s >= v^2 / a (cruise at v between accelerating
and braking at a), else 2 sqrt(s / a); a turn by angle q takes q / w + w / alpha when
q >= w^2 / alpha, else 2 sqrt(q / alpha).  Constant speed and turn rate, as plans were
timed before, made the bundled map's plan 2,979 s where this gives 4,300.

Samples are taken every ``dt_s`` [s] and at every vertex, so the sampled polyline is
the path itself (no cut corners).

Vertices marked to drive through (``flow``, see ``fleet.core.cornering``) join their
legs into curves, timed with the speed profile the base tracks them at.

Where the way on from a stop lies behind the robot and the straight run from there is
short, the base backs it up instead of turning round (``fleet.core.controller``,
REVERSE_RAD and ``reverse_max_m``); so does the timed robot: the same rule at every
stop, its heading then pi off the way it moves.  Curves are driven forwards.
"""

from __future__ import annotations

import math

import numpy as np

from fleet.core.controller import ControllerParams, turns_about
from fleet.core.cornering import Curve, route_curves
from fleet.core.kinematics import DriveLimits

STRAIGHT_RAD = 0.02  # the controller drives through vertices turning less than this


def _profile(distance: np.ndarray, top: float, accel: float) -> tuple[np.ndarray, np.ndarray]:
    """(duration [s], peak rate) of rest-to-rest trapezoid moves of ``distance``."""
    full = distance >= top * top / accel
    peak = np.where(full, top, np.sqrt(distance * accel))
    duration = np.where(full, distance / top + top / accel, 2.0 * np.sqrt(distance / accel))
    return duration, peak


def _progress(t: np.ndarray, duration: np.ndarray, peak: np.ndarray, accel: float,
              distance: np.ndarray) -> np.ndarray:
    """Share [0, 1] of a trapezoid move done ``t`` [s] after its start."""
    t = np.clip(t, 0.0, duration)
    ramp = peak / accel
    up = 0.5 * accel * t * t
    cruise = 0.5 * accel * ramp * ramp + peak * (t - ramp)
    left = duration - t
    down = distance - 0.5 * accel * left * left
    done = np.where(t < ramp, up, np.where(t <= duration - ramp, cruise, down))
    return np.where(distance > 0, np.clip(done / np.maximum(distance, 1e-12), 0.0, 1.0), 1.0)


def _speed_caps(pts: np.ndarray, lim: DriveLimits, straight_rad: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """(speed cap [m/s], stop) per vertex: a turn and the path's end stop (cap 0, a
    turn in place)."""
    turn = np.abs(np.angle(np.exp(1j * np.diff(np.arctan2(*np.diff(pts, axis=0).T[::-1])))))
    stops = np.r_[False, turn > straight_rad, True]
    cap = np.where(stops, 0.0, lim.max_speed_mps)
    cap[0] = 0.0  # from a standstill
    return cap, stops


def timed_trajectory(points_xy: np.ndarray, limits: DriveLimits | None = None,
                     dt_s: float = 0.1, straight_rad: float = STRAIGHT_RAD,
                     flow: np.ndarray | None = None,
                     reverse_max_m: float = ControllerParams().reverse_max_m) -> np.ndarray:
    """(K, 4) array of rows (t [s], x [m], y [m], theta [rad]) along the path.

    ``flow`` (one bool per vertex, see ``fleet.core.cornering``) marks the turns the
    robot drives through: each leg between stops with a marked vertex is a curve, driven
    at its speed profile; the rest is point-and-go, with turns in place between, and
    straight runs of up to ``reverse_max_m`` [m] behind the robot backed up (0: never).
    """
    lim = limits or DriveLimits()
    pts = np.asarray(points_xy, dtype=np.float64)
    keep = np.r_[True, np.hypot(*np.diff(pts, axis=0).T) > 1e-12]
    flow = np.zeros(len(pts), dtype=bool) if flow is None else np.asarray(flow, bool)[keep]
    pts = pts[keep]
    if len(pts) < 2:
        return np.array([[0.0, pts[0, 0], pts[0, 1], 0.0]])
    curves = route_curves(pts, flow, lim, straight_rad) if flow.any() else {}
    if not curves:
        return _point_and_go(pts, lim, dt_s, straight_rad, reverse_max_m)
    parts: list[np.ndarray] = []
    t, heading, plain_from = 0.0, None, 0
    for a in sorted(curves):
        curve = curves[a]
        if a > plain_from:
            rows = _point_and_go(pts[plain_from:a + 1], lim, dt_s, straight_rad,
                                 reverse_max_m, heading)
            t, heading = _append(parts, rows, t, heading, lim, dt_s)
        t, heading = _append(parts, _curve_rows(curve, dt_s), t, heading, lim, dt_s)
        plain_from = a + len(curve.vertex_s) - 1
    if plain_from < len(pts) - 1:
        rows = _point_and_go(pts[plain_from:], lim, dt_s, straight_rad, reverse_max_m, heading)
        t, heading = _append(parts, rows, t, heading, lim, dt_s)
    return np.concatenate(parts)


def _curve_rows(curve: Curve, dt_s: float) -> np.ndarray:
    """Rows (t, x, y, theta) of a curve driven at its speed profile, every ``dt_s``."""
    at = curve.times_s
    t = np.union1d(np.arange(0.0, at[-1], dt_s), [at[-1]])
    return np.column_stack([t, np.interp(t, at, curve.xy[:, 0]), np.interp(t, at, curve.xy[:, 1]),
                            np.angle(np.exp(1j * np.interp(t, at, curve.theta)))])


def _append(parts: list[np.ndarray], rows: np.ndarray, t: float, heading: float | None,
            lim: DriveLimits, dt_s: float) -> tuple[float, float]:
    """Append ``rows`` (timed from 0) after a turn in place from ``heading`` to their
    first heading; the time and heading at their end."""
    if heading is not None:
        turn = float(np.angle(np.exp(1j * (rows[0, 3] - heading))))
        duration, peak = _profile(np.array([abs(turn)]), lim.max_turn_rate_rps,
                                  lim.max_angular_accel_rps2)
        tau = np.r_[np.arange(dt_s, duration[0], dt_s), duration[0]] if duration[0] > 0 \
            else np.zeros(0)
        done = _progress(tau, duration, peak, lim.max_angular_accel_rps2, np.array([abs(turn)]))
        parts.append(np.column_stack([t + tau, np.full(len(tau), rows[0, 1]),
                                      np.full(len(tau), rows[0, 2]),
                                      np.angle(np.exp(1j * (heading + turn * done)))]))
        t += float(duration[0])
        rows = rows[1:]
    shifted = rows.copy()
    shifted[:, 0] += t
    parts.append(shifted)
    return float(shifted[-1, 0]) if len(shifted) else t, float(rows[-1, 3]) if len(rows) \
        else heading


def _facing(heading: np.ndarray, length: np.ndarray, stop: np.ndarray,
            reverse_max_m: float, start: float | None) -> np.ndarray:
    """The robot's heading [rad] along each segment (unwrapped: its differences are the
    turns), for segments of ``heading`` [rad] and ``length`` [m] with ``stop`` per
    vertex: at each stop the base's rule (``fleet.core.controller.turns_about``) chooses
    between driving on forwards and backing up the straight run to the next stop.
    ``start``: the heading it stands at first [rad]; None: along the first segment."""
    n = len(heading)
    run = np.empty(n)  # the straight run from each segment on to the next stop [m]
    acc = 0.0
    for k in range(n - 1, -1, -1):
        acc = length[k] + (0.0 if stop[k + 1] else acc)
        run[k] = acc
    facing = np.empty(n)
    backing, backed = False, 0.0  # backed: backed up since it last turned round [m]
    before = heading[0] if start is None else start
    for k in range(n):
        drive = before + (math.pi if backing else 0.0)  # the way the robot drives
        error = math.remainder(heading[k] - drive, 2 * math.pi)
        if stop[k] and not (k == 0 and start is None) and \
                turns_about(error, backing, backed, run[k], reverse_max_m):
            backing, backed = not backing, 0.0
            error = math.remainder(error + math.pi, 2 * math.pi)
        facing[k] = before + error
        before = facing[k]
        backed += length[k] if backing else 0.0
    return facing


def _point_and_go(pts: np.ndarray, lim: DriveLimits, dt_s: float, straight_rad: float,
                  reverse_max_m: float = 0.0, start: float | None = None) -> np.ndarray:
    """Rows (t, x, y, theta) of a path (>= 2 distinct points) driven point-and-go from
    a stop facing along its first segment, or at ``start`` [rad] (see the module); the
    first row's theta is the heading it drives the first segment at."""
    a = lim.max_accel_mps2
    cap, stop = _speed_caps(pts, lim, straight_rad)
    steps = np.diff(pts, axis=0)
    length = np.hypot(*steps.T)
    heading = np.unwrap(np.arctan2(steps[:, 1], steps[:, 0]))
    n = len(length)
    facing = _facing(heading, length, stop, reverse_max_m, start)
    turn = np.r_[0.0, np.abs(np.diff(facing)), 0.0]  # in place, per vertex
    v = cap.copy()  # vertex speeds: forward, then backward pass
    for k in range(n):
        v[k + 1] = min(v[k + 1], np.sqrt(v[k] ** 2 + 2 * a * length[k]))
    for k in range(n - 1, -1, -1):
        v[k] = min(v[k], np.sqrt(v[k + 1] ** 2 + 2 * a * length[k]))
    v0, v1 = v[:-1], v[1:]
    peak = np.minimum(lim.max_speed_mps, np.sqrt((2 * a * length + v0 ** 2 + v1 ** 2) / 2))
    peak = np.maximum(peak, np.maximum(v0, v1))
    t_up, t_down = (peak - v0) / a, (peak - v1) / a
    d_up, d_down = (peak ** 2 - v0 ** 2) / (2 * a), (peak ** 2 - v1 ** 2) / (2 * a)
    d_cruise = np.maximum(length - d_up - d_down, 0.0)
    t_cruise = d_cruise / np.maximum(peak, 1e-12)
    drive_t = t_up + t_cruise + t_down
    turn_in_place = np.where(stop[:-1], turn[:-1], 0.0)  # before each segment
    turn_t, turn_peak = _profile(turn_in_place, lim.max_turn_rate_rps,
                                 lim.max_angular_accel_rps2)
    durations = np.column_stack([turn_t, drive_t]).ravel()  # [turn_k, drive_k]
    ends = np.cumsum(durations)
    begins = ends - durations
    total = float(ends[-1])
    t = np.union1d(np.arange(0.0, total, dt_s), np.r_[begins, total])
    phase = np.clip(np.searchsorted(ends, t, side="left"), 0, len(durations) - 1)
    k = phase // 2
    driving = phase % 2 == 1
    tau = np.clip(t - begins[2 * k + 1], 0.0, drive_t[k])
    tau_c = tau - t_up[k]
    tau_d = tau_c - t_cruise[k]
    along = np.where(tau < t_up[k], v0[k] * tau + 0.5 * a * tau * tau,
                     np.where(tau_c < t_cruise[k], d_up[k] + peak[k] * tau_c,
                              d_up[k] + d_cruise[k] + peak[k] * tau_d - 0.5 * a * tau_d ** 2))
    frac = np.where(driving, np.clip(along / np.maximum(length[k], 1e-12), 0.0, 1.0), 0.0)
    xy = pts[k] + frac[:, None] * steps[k]
    # Heading: the facing while driving; turning from the last segment's facing.
    prev_facing = np.r_[facing[0], facing[:-1]]
    turned = _progress(t - begins[2 * k], turn_t[k], turn_peak[k],
                       lim.max_angular_accel_rps2, turn_in_place[k])
    theta = np.where(driving, facing[k], prev_facing[k] + (facing[k] - prev_facing[k]) * turned)
    theta = np.angle(np.exp(1j * theta))
    return np.column_stack([t, xy, theta])


