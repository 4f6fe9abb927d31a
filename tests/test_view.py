"""The live view's layers and recordings, without processes (fleet.view.view_layers,
fleet.view.rerun_view, fleet.view.replay)."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from conftest import SMALL_MAP
from recordings import last_scalar, recording_contents

from fleet.coordinator.coverage_book import CoverageBook
from fleet.coordinator.fleet_record import fleet_metrics
from fleet.core.fleet_world import build_world
from fleet.core.footprint import RobotSpec
from fleet.core.maps import load_map
from fleet.core.metrics import path_length, turns_and_rotation
from fleet.core.run_record import write_run_json, write_trajectories
from fleet.view.rerun_view import FleetView, GridPacer, open_recording
from fleet.view.view_layers import (
    SweepTracker,
    floor_crop,
    pixel_cells,
    polyline_vertices,
    region_labels,
)
from fleet.view.viewer_app import start_viewer, stop_viewer, wait_for_port


@pytest.fixture(scope="module")
def world():
    return build_world(load_map(SMALL_MAP), RobotSpec(0.15), "center")


def wander(world, rng: np.random.Generator, n: int) -> np.ndarray:
    """(t, x, y, theta) rows hopping between random cell anchors, with pauses and
    collinear sub-steps (the cases the incremental metrics must get right)."""
    cells = rng.integers(0, world.n_cells, size=n // 4)
    xy = world.to_xy(world.grid.anchors[cells])
    rows = []
    for a, b in itertools.pairwise(xy):
        for f in (0.0, 0.0, 0.5, 0.75):  # a pause and collinear points
            rows.append(a + f * (b - a))
    rows = np.array(rows)
    t = 0.05 * np.arange(len(rows))
    return np.column_stack([t, rows, np.zeros(len(rows))])


def test_sweep_tracker_in_batches_equals_the_record_metrics(world):
    rng = np.random.default_rng(3)
    trajs = {"robot_1": wander(world, rng, 400), "robot_2": wander(world, rng, 300)}
    tracker = SweepTracker(world, sorted(trajs))
    for r, traj in trajs.items():
        cuts = np.sort(rng.choice(np.arange(1, len(traj)), size=25, replace=False))
        for part in np.split(traj, cuts):
            tracker.add(r, part)
    expected = fleet_metrics(world, trajs, CoverageBook(world, sorted(trajs)), 0.0)
    assert tracker.coverage_pct == pytest.approx(expected["coverage_pct"], abs=1e-12)
    assert 5.0 < tracker.coverage_pct < 100.0
    for r in trajs:
        tally, m = tracker.tallies[r], expected["robots"][r]
        assert tally.path_length_m == pytest.approx(m["path_length_m"], rel=1e-9)
        assert tally.turns == m["turns"] > 0
        assert tally.overlap_pct == pytest.approx(m["overlap_pct"], abs=1e-9)


def test_polyline_vertices_keep_the_same_line(world):
    rng = np.random.default_rng(5)
    xy = wander(world, rng, 200)[:, 1:3]
    kept = polyline_vertices(xy)
    assert len(kept) < 0.6 * len(xy)
    assert path_length(kept) == pytest.approx(path_length(xy), rel=1e-9)
    assert turns_and_rotation(kept)[0] == turns_and_rotation(xy)[0]
    assert np.array_equal(kept[0], xy[0]) and np.array_equal(kept[-1], xy[-1])


def test_region_labels_colour_each_floor_pixel_by_its_cells_owner(world):
    crop = floor_crop(world.measured_floor)
    assert world.measured_floor.sum() == crop.of(world.measured_floor).sum()  # nothing cut
    cells = pixel_cells(world, crop)
    owner = np.arange(world.n_cells) % 3
    labels = region_labels(cells, owner, crop.of(world.measured_floor))
    rng = np.random.default_rng(0)
    rows, cols = np.nonzero(crop.of(world.measured_floor))
    occ = world.floor.occ
    for k in rng.choice(len(rows), size=200, replace=False):
        r, c = rows[k] + crop.r0, cols[k] + crop.c0
        x, y = occ.pixel_to_world(np.array(r + 0.5), np.array(c + 0.5))
        cell = world.cell_of(float(x), float(y))
        assert labels[rows[k], cols[k]] == (owner[cell] + 1 if cell >= 0 else 0)
    assert not labels[~crop.of(world.measured_floor)].any()
    assert set(np.unique(labels)) == {0, 1, 2, 3}


def test_grid_pacer_bounds_the_rate():
    pacer = GridPacer(wall_s=0.0, sim_s=5.0)
    due = [t for t in np.arange(0.0, 60.0, 1.0) if pacer.due(float(t))]
    assert due == [0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0, 55.0]


def test_view_writes_the_entities_on_the_sim_timeline(world, tmp_path):
    path = tmp_path / "v.rrd"
    robots = ["robot_1", "robot_2"]
    rec = open_recording("t", str(path))
    view = FleetView(rec, world, robots)
    tracker = SweepTracker(world, robots)
    view.log_static()
    view.log_assignment("robot_1", list(range(0, world.n_cells, 2)))
    view.log_assignment("robot_2", list(range(1, world.n_cells, 2)))
    rng = np.random.default_rng(1)
    trajs = {r: wander(world, rng, 80) for r in robots}
    for step in range(4):
        batch = {r: t[20 * step:20 * (step + 1)] for r, t in trajs.items()}
        for r, rows in batch.items():
            tracker.add(r, rows)
        view.set_time(tracker.t)
        view.log_robots(batch, tracker.t)
        view.log_intent("robot_1", [3, 4])
        view.log_metrics(tracker)
        view.log_regions()
        view.log_coverage(tracker)
    rec.flush()
    del rec, view
    contents = recording_contents(path)
    for entity in ("/world/map", "/world/regions", "/world/coverage",
                   "/world/robots/robot_1/body", "/world/robots/robot_2/trail/0",
                   "/world/robots/robot_1/next", "/metrics/turns/robot_2"):
        assert entity in contents
    t, value = last_scalar(contents["/metrics/coverage_pct"])
    assert t == pytest.approx(tracker.t)
    assert value == pytest.approx(tracker.coverage_pct)
    assert contents["/world/map"][0][0] is None  # static


def test_replay_of_a_plan_record_and_bad_records(world, tmp_path):
    rng = np.random.default_rng(2)
    traj = wander(world, rng, 120)
    run = tmp_path / "run"
    run.mkdir()
    metrics = fleet_metrics(world, {"robot_1": traj}, CoverageBook(world, ["robot_1"]), 0.0)
    write_run_json(run / "run.json", map_path=str(SMALL_MAP), robot_radius_m=0.15,
                   coverage_width_m=0.3, robots={"robot_1": {"start": list(traj[0, 1:4])}},
                   params={}, metrics=metrics, completed=True)
    write_trajectories(run / "trajectories.csv", {"robot_1": traj})
    proc = subprocess.run([sys.executable, "-m", "fleet.cli", "replay", str(run)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    t, value = last_scalar(recording_contents(run / "recording.rrd")["/metrics/coverage_pct"])
    assert t == pytest.approx(traj[-1, 0])
    assert value == pytest.approx(metrics["coverage_pct"], abs=0.05)

    (run / "run.json").write_text(json.dumps({"format": "other"}))
    for target in (run, tmp_path / "missing"):
        proc = subprocess.run([sys.executable, "-m", "fleet.cli", "replay", str(target)],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 2
        assert "error" in proc.stderr and "Traceback" not in proc.stderr


def listening_addresses(port: int) -> set[str]:
    """IPv4 addresses with a TCP listener on ``port`` (from /proc/net/tcp)."""
    found = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        addr, p = local.split(":")
        if state == "0A" and int(p, 16) == port:
            found.add(".".join(str(int(addr[i:i + 2], 16)) for i in (6, 4, 2, 0)))
    return found


def test_web_viewer_serves_on_loopback_only():
    proc, grpc_url, web_url = start_viewer(web=True)
    try:
        grpc_port = int(grpc_url.rsplit(":", 1)[1].split("/")[0])
        web_port = int(web_url.split(":")[2].split("/")[0])
        assert wait_for_port(web_port, 20.0)
        assert listening_addresses(grpc_port) == {"127.0.0.1"}
        assert listening_addresses(web_port) == {"127.0.0.1"}
        with urllib.request.urlopen(web_url, timeout=10) as reply:
            assert reply.status == 200
    finally:
        stop_viewer(proc)
    assert proc.poll() is not None
    assert listening_addresses(grpc_port) == set()
