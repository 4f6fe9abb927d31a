"""Metric definitions on hand-computed cases; trajectories and run records."""

from __future__ import annotations

import numpy as np
import pytest

from fleet.core.kinematics import DriveLimits
from fleet.core.metrics import (
    coverage_metrics,
    heading_rotation,
    overlap_pct,
    path_length,
    swept_mask,
    turns_and_rotation,
)
from fleet.core.run_record import read_trajectories, write_trajectories
from fleet.core.trajectory import timed_trajectory


def test_swept_band_of_a_straight_segment():
    # Segment along row 10.5 from col 5.5 to col 15.5, radius 2: pixel centres within 2.
    mask = swept_mask((21, 21), np.array([[10.5, 5.5], [10.5, 15.5]]), 2.0)
    rows, _ = np.nonzero(mask)
    assert set(rows) == {8, 9, 10, 11, 12}
    # Between the end caps the band is 5 rows high; the caps add the disk halves.
    assert mask[8:13, 5:16].all()
    cap = np.zeros((21, 21), dtype=bool)
    for r in range(21):
        for c in range(21):
            d = min(np.hypot(r + 0.5 - 10.5, c + 0.5 - 5.5), np.hypot(r + 0.5 - 10.5,
                                                                       c + 0.5 - 15.5))
            along = 5.5 <= c + 0.5 <= 15.5 and abs(r + 0.5 - 10.5) <= 2.0
            cap[r, c] = d <= 2.0 or along
    assert np.array_equal(mask, cap)


def test_path_length_turns_and_rotation_of_an_l_and_a_u():
    l_shape = np.array([[0, 0], [3, 0], [3, 4]], dtype=float)
    assert path_length(l_shape) == 7.0
    assert turns_and_rotation(l_shape) == (1, pytest.approx(np.pi / 2))
    u_shape = np.array([[0, 0], [2, 0], [2, 1], [0, 1]], dtype=float)
    turns, rotation = turns_and_rotation(u_shape)
    assert turns == 2 and rotation == pytest.approx(np.pi)
    # Collinear points and repeated points are no turns.
    straight = np.array([[0, 0], [1, 0], [1, 0], [2, 0], [5, 0]], dtype=float)
    assert turns_and_rotation(straight) == (0, 0.0)
    # A reversal is one turn of pi.
    back = np.array([[0, 0], [2, 0], [1, 0]], dtype=float)
    assert turns_and_rotation(back) == (1, pytest.approx(np.pi))


def test_what_a_robot_turned_is_its_heading_change_not_its_paths():
    # Backing up the way it came: the path turns round, the robot does not.
    assert heading_rotation(np.zeros(3)) == 0.0
    # A full circle in place, across the +-pi seam, then half of it back.
    h = np.pi / 2
    theta = np.array([0.0, h, np.pi - 0.05, 0.05 - np.pi, -h, 0.0, -h, 0.05 - np.pi, np.pi])
    assert heading_rotation(theta) == pytest.approx(3 * np.pi)
    assert heading_rotation(np.array([2.0])) == 0.0


def test_overlap_counts_repeated_cell_visits():
    assert overlap_pct([0, 1, 2, 1]) == pytest.approx(100 / 3)
    assert overlap_pct([4, 5, 6]) == 0.0


def test_coverage_and_redundancy_of_a_lawnmower():
    # Floor: 20 x 40 px at 0.05 m; two lanes 10 px apart with a 10 px wide band each
    # sweep it exactly: no repeated floor beyond the end caps.
    floor = np.zeros((20, 40), dtype=bool)
    floor[:, :] = True
    path = np.array([[5.0, 5.0], [5.0, 35.0], [15.0, 35.0], [15.0, 5.0]])
    m = coverage_metrics(floor, path, 0.05, 0.5, path * 0.05)
    swept = swept_mask((20, 40), path, (0.25 - 0.0015) / 0.05)
    assert m["coverage_pct"] == pytest.approx(100.0 * swept.sum() / 800)
    assert m["path_length_m"] == pytest.approx(70 * 0.05)
    assert m["covered_area_m2"] == pytest.approx(swept.sum() * 0.0025)
    assert m["redundancy"] == pytest.approx(3.5 * 0.5 / m["covered_area_m2"] - 1)
    assert m["turns"] == 2


def test_timed_trajectory_drives_runs_and_turns_within_the_drive_limits():
    """Rest-to-rest trapezoids, as the point-and-go base drives: accelerate at 0.5 m/s2
    to 0.3 m/s, brake to a stop where the path turns, turn in place at up to 1.5 rad/s
    (3 rad/s2); collinear vertices are driven through."""
    pts = np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [1.0, 0.5], [1.0, 0.6]])
    traj = timed_trajectory(pts, dt_s=0.01)
    t, xy, theta = traj[:, 0], traj[:, 1:3], traj[:, 3]
    assert np.all(np.diff(t) > 0) and np.diff(t).max() <= 0.01 + 1e-9
    run_1 = 1.0 / 0.3 + 0.3 / 0.5  # 1 m: cruise between the ramps
    turn = (np.pi / 2) / 1.5 + 1.5 / 3.0  # a quarter turn
    run_2 = 0.6 / 0.3 + 0.3 / 0.5
    assert t[-1] == pytest.approx(run_1 + turn + run_2)
    for vertex in pts:  # every vertex is a sample: no cut corners
        assert np.min(np.hypot(*(xy - vertex).T)) < 1e-9
    assert path_length(xy) == pytest.approx(1.6)
    v = np.hypot(*np.diff(xy, axis=0).T) / np.diff(t)
    assert v.max() <= 0.3 + 1e-9
    mid = np.argmin(np.hypot(*(xy - [0.5, 0.0]).T))
    assert v[mid - 1] == pytest.approx(0.3)  # through (0.5, 0) at full speed
    corner = (t > run_1 + 1e-9) & (t < run_1 + turn - 1e-9)
    assert np.allclose(xy[corner], [1.0, 0.0]) and np.all(np.diff(theta[corner]) > 0)
    assert theta[-1] == pytest.approx(np.pi / 2)
    # A short run never reaches full speed: a triangle, 2 sqrt(s / a).
    short = timed_trajectory(np.array([[0.0, 0.0], [0.1, 0.0]]), DriveLimits(), dt_s=0.01)
    assert short[-1, 0] == pytest.approx(2 * np.sqrt(0.1 / 0.5))


def test_trajectories_round_trip_through_csv(tmp_path):
    rng = np.random.default_rng(2)
    a = np.column_stack([np.arange(5) * 0.1, rng.normal(size=(5, 3))])
    b = np.column_stack([np.arange(3) * 0.1 + 0.05, rng.normal(size=(3, 3))])
    write_trajectories(tmp_path / "t.csv", {"robot_1": a, "robot_2": b})
    lines = (tmp_path / "t.csv").read_text().splitlines()
    assert lines[0] == "t,robot,x,y,theta"
    times = [float(line.split(",")[0]) for line in lines[1:]]
    assert times == sorted(times)
    back = read_trajectories(tmp_path / "t.csv")
    assert np.allclose(back["robot_1"], a, atol=1e-5)
    assert np.allclose(back["robot_2"], b, atol=1e-5)
