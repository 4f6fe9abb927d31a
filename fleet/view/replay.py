"""`fleet replay`: the Rerun recording of a run, rebuilt from its run record alone.

Reads ``run.json`` (map, robot, starts, decomposition method) and
``trajectories.csv``; lays the same world and first partition as the coordinator did,
and plays the trajectories through the same ``SweepTracker`` and ``FleetView`` the live
view uses, in steps of STEP_S sim seconds.  What the record does not hold is left out:
re-assignments after a lost robot or a rebalance, and the robots' announced next cells.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from fleet.coordinator.coverage_book import CoverageBook
from fleet.core.fleet_world import FleetWorld, build_world
from fleet.core.footprint import RobotSpec
from fleet.core.maps import MapError, load_map
from fleet.core.run_record import RUN_FORMAT, read_trajectories
from fleet.view.rerun_view import FleetView, open_recording
from fleet.view.view_layers import SweepTracker

STEP_S = 1.0  # robots and metrics every sim second
MAX_GRID_FRAMES = 200  # coverage images per recording, at most


class ReplayError(ValueError):
    """A run record that cannot be replayed; the text says why."""


def load_record(run_dir: Path) -> tuple[dict, dict[str, np.ndarray]]:
    """run.json and the trajectories of a run directory (ReplayError when unusable)."""
    record_path, traj_path = run_dir / "run.json", run_dir / "trajectories.csv"
    for p in (record_path, traj_path):
        if not p.is_file():
            raise ReplayError(f"{p}: missing; a run record holds run.json and trajectories.csv")
    try:
        record = json.loads(record_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ReplayError(f"{record_path}: cannot be read ({exc})") from None
    if not isinstance(record, dict) or record.get("format") != RUN_FORMAT:
        raise ReplayError(f"{record_path}: not a {RUN_FORMAT} run record")
    for k in ("map", "robot_radius_m", "coverage_width_m", "robots"):
        if k not in record:
            raise ReplayError(f"{record_path}: lacks {k!r}")
    try:
        trajectories = read_trajectories(traj_path)
    except (OSError, ValueError) as exc:
        raise ReplayError(str(exc)) from None
    return record, trajectories


def record_world(record: dict, run_dir: Path) -> tuple[FleetWorld, list[str], np.ndarray]:
    """The run's world, its robot ids and each cell's first owner (robot index, -1 none)."""
    map_path = Path(record["map"])
    if not map_path.is_absolute():
        map_path = (run_dir / map_path) if (run_dir / map_path).exists() else map_path
    try:
        occ = load_map(map_path)
        robots = sorted(record["robots"])
        starts = {r: record["robots"][r]["start"] for r in robots}
        robot = RobotSpec(float(record["robot_radius_m"]), float(record["coverage_width_m"]))
        first = starts[robots[0]]
        world = build_world(occ, robot, (float(first[0]), float(first[1])))
    except MapError as exc:
        raise ReplayError(str(exc)) from None
    except (KeyError, TypeError, IndexError, ValueError) as exc:
        raise ReplayError(f"{run_dir / 'run.json'}: bad robots or robot "
                          f"({exc.__class__.__name__}: {exc})") from None
    book = CoverageBook(world, robots, record.get("params", {}).get("method", "geodesic"))
    book.partition({r: world.cell_of(float(s[0]), float(s[1])) for r, s in starts.items()})
    return world, robots, book.owner.copy()


def build_recording(run_dir: Path, save: str | None = None, grpc_url: str | None = None,
           on_step: Callable[[float, float], None] | None = None) -> float:
    """Write the run's recording; returns the last coverage % it logged.

    ``on_step(t, end_t)`` is called after every step (progress reporting).
    """
    record, trajectories = load_record(run_dir)
    world, robots, owner = record_world(record, run_dir)
    rec = open_recording(run_dir.resolve().name, save, grpc_url)
    view = FleetView(rec, world, robots)
    tracker = SweepTracker(world, robots)
    view.log_static()
    view.set_time(0.0)
    for i, r in enumerate(robots):
        view.log_assignment(r, np.nonzero(owner == i)[0].tolist())
    view.log_regions()
    end_t = max((float(t[-1, 0]) for t in trajectories.values() if len(t)), default=0.0)
    grid_every = max(STEP_S, end_t / MAX_GRID_FRAMES)
    cursor = {r: 0 for r in trajectories}
    t, next_grid = 0.0, 0.0
    while True:
        batch = {}
        for r, traj in trajectories.items():
            stop = int(np.searchsorted(traj[:, 0], t, side="right"))
            if stop > cursor[r]:
                batch[r] = traj[cursor[r]:stop]
                cursor[r] = stop
        view.set_time(t)
        for r, rows in batch.items():
            tracker.add(r, rows)
        view.log_robots(batch, t)
        view.log_metrics(tracker)
        last = t >= end_t
        if t >= next_grid or last:
            view.log_coverage(tracker)
            next_grid = t + grid_every
        if on_step is not None:
            on_step(t, end_t)
        if last:
            break
        t = min(t + STEP_S, end_t)
    rec.flush()
    return tracker.coverage_pct
