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
"""

from __future__ import annotations

import numpy as np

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


def timed_trajectory(points_xy: np.ndarray, limits: DriveLimits | None = None,
                     dt_s: float = 0.1, straight_rad: float = STRAIGHT_RAD) -> np.ndarray:
    """(K, 4) array of rows (t [s], x [m], y [m], theta [rad]) along the path."""
    lim = limits or DriveLimits()
    pts = np.asarray(points_xy, dtype=np.float64)
    steps = np.diff(pts, axis=0)
    keep = np.r_[True, np.hypot(*steps.T) > 1e-12]
    pts = pts[keep]
    if len(pts) < 2:
        return np.array([[0.0, pts[0, 0], pts[0, 1], 0.0]])
    steps = np.diff(pts, axis=0)
    length = np.hypot(*steps.T)
    heading = np.unwrap(np.arctan2(steps[:, 1], steps[:, 0]))
    turn = np.abs(np.diff(heading, prepend=heading[0]))
    # Straight runs: a new run starts at every segment that turns.
    starts_run = turn > straight_rad
    starts_run[0] = True
    run = np.cumsum(starts_run) - 1
    run_length = np.bincount(run, weights=length)
    run_turn = turn[starts_run]
    run_turn[0] = 0.0
    turn_t, turn_peak = _profile(run_turn, lim.max_turn_rate_rps, lim.max_angular_accel_rps2)
    drive_t, drive_peak = _profile(run_length, lim.max_speed_mps, lim.max_accel_mps2)
    durations = np.column_stack([turn_t, drive_t]).ravel()  # [turn_k, drive_k] per run
    ends = np.cumsum(durations)
    begins = ends - durations
    total = float(ends[-1])
    # Each segment's share of its run: where the run's progress reaches the segment.
    before = np.cumsum(length) - length  # path length before each segment
    run_begin = np.cumsum(run_length) - run_length
    seg_from = before - run_begin[run]  # along its run [m]
    vertex_s = np.r_[before, before[-1] + length[-1]]
    # Times of the vertices: a vertex inside a run is passed when the run's progress
    # reaches it.
    t = np.arange(0.0, total, dt_s)
    t = np.union1d(t, np.r_[begins, total])
    phase = np.clip(np.searchsorted(ends, t, side="left"), 0, len(durations) - 1)
    k = phase // 2
    driving = phase % 2 == 1
    along = np.where(driving, _progress(t - begins[phase], durations[phase], drive_peak[k],
                                        lim.max_accel_mps2, run_length[k]), 0.0)
    s = run_begin[k] + along * run_length[k]  # path length done [m]
    # Inner vertices of runs as samples too (the sampled polyline is the path).
    inner = np.nonzero(~starts_run)[0]
    if len(inner):
        kk = run[inner]
        share = seg_from[inner] / np.maximum(run_length[kk], 1e-12)
        t_inner = begins[2 * kk + 1] + _time_at(share, drive_t[kk], drive_peak[kk],
                                                lim.max_accel_mps2, run_length[kk])
        order = np.argsort(np.r_[t, t_inner], kind="stable")
        t = np.r_[t, t_inner][order]
        s = np.r_[s, run_begin[kk] + seg_from[inner]][order]
        k = np.r_[k, kk][order]
        driving = np.r_[driving, np.ones(len(inner), dtype=bool)][order]
        phase = np.r_[phase, 2 * kk + 1][order]
    seg = np.clip(np.searchsorted(vertex_s, s, side="right") - 1, 0, len(length) - 1)
    frac = np.clip((s - vertex_s[seg]) / np.maximum(length[seg], 1e-12), 0.0, 1.0)
    xy = pts[seg] + frac[:, None] * steps[seg]
    # Heading: along the segment while driving; turning from the last run's heading.
    first_seg = np.nonzero(starts_run)[0]
    run_heading = heading[first_seg]
    prev_heading = np.r_[run_heading[0], heading[first_seg[1:] - 1]]
    turned = _progress(t - begins[2 * k], turn_t[k], turn_peak[k],
                       lim.max_angular_accel_rps2, run_turn[k])
    theta = np.where(driving, heading[seg],
                     prev_heading[k] + (run_heading[k] - prev_heading[k]) * turned)
    theta = np.angle(np.exp(1j * theta))
    return np.column_stack([t, xy, theta])


def _time_at(share: np.ndarray, duration: np.ndarray, peak: np.ndarray, accel: float,
             distance: np.ndarray) -> np.ndarray:
    """Time [s] into a trapezoid move at which ``share`` of it is done (inverse of
    ``_progress``)."""
    d = share * distance
    ramp = peak / accel
    ramp_d = 0.5 * accel * ramp * ramp
    up = np.sqrt(2.0 * d / accel)
    cruise = ramp + (d - ramp_d) / np.maximum(peak, 1e-12)
    down = duration - np.sqrt(np.maximum(2.0 * (distance - d) / accel, 0.0))
    return np.where(d < ramp_d, up, np.where(d <= distance - ramp_d, cruise, down))
