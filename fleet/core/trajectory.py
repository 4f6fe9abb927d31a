"""Timed trajectories of offline plans: turn in place, then drive straight.

A path is a polyline in the map frame [m].  The robot starts facing along the first
segment, rotates in place at each vertex at ``turn_rate_rps`` [rad/s] and drives each
segment at ``speed_mps`` [m/s].  Samples are taken every ``dt_s`` [s] and at every
vertex, so the sampled polyline is the path itself (no cut corners).
"""

from __future__ import annotations

import numpy as np


def timed_trajectory(points_xy: np.ndarray, speed_mps: float, turn_rate_rps: float,
                     dt_s: float = 0.1) -> np.ndarray:
    """(K, 4) array of rows (t [s], x [m], y [m], theta [rad]) along the path."""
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
    # Phase boundaries: [turn_k, drive_k] for each segment k.
    turn_t = turn / turn_rate_rps
    drive_t = length / speed_mps
    durations = np.column_stack([turn_t, drive_t]).ravel()
    ends = np.cumsum(durations)
    starts = ends - durations
    total = float(ends[-1])
    t = np.union1d(np.arange(0.0, total, dt_s), np.r_[starts, total])
    phase = np.clip(np.searchsorted(ends, t, side="left"), 0, len(durations) - 1)
    seg = phase // 2
    driving = phase % 2 == 1
    frac = np.where(durations[phase] > 0, (t - starts[phase]) / np.maximum(durations[phase],
                                                                           1e-12), 1.0)
    frac = np.clip(frac, 0.0, 1.0)
    prev_heading = np.r_[heading[0], heading[:-1]]
    theta = np.where(driving, heading[seg],
                     prev_heading[seg] + (heading[seg] - prev_heading[seg]) * frac)
    along = np.where(driving, frac, 0.0)[:, None]
    xy = pts[seg] + along * steps[seg]
    theta = np.angle(np.exp(1j * theta))
    return np.column_stack([t, xy, theta])
