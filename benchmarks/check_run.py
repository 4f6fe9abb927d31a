"""Recompute a fleet run record's claims from the map and trajectories.csv alone.

    python benchmarks/check_run.py RUN_DIR [RUN_DIR ...]

Uses the tests' independent checker (tests/checkers.py: its own geometry, no project
planner code) with the record's robot radius and coverage width: coverage of the
footprint-reachable floor [%], trajectory points whose footprint overlaps a wall or
leaves the map, and the smallest distance between two robot centres at the same tick
[m] (it must be at least two radii).  Prints one line per run.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from checkers import (
    colliding_points,
    disk_union,
    reachable_floor,
    read_csv,
    to_pixel,
)

from fleet.core.maps import load_map


def check_run(run_dir: Path) -> dict:
    """coverage_pct, wall_overlaps (points) and min_centre_gap_m of one run record."""
    record = json.loads((run_dir / "run.json").read_text())
    occ = load_map(record["map"])
    radius_m, width_m = record["robot_radius_m"], record["coverage_width_m"]
    radius_px = radius_m / occ.resolution_m
    cover_px = width_m / 2 / occ.resolution_m
    trajs = read_csv(run_dir / "trajectories.csv")
    rows = np.concatenate(list(trajs.values()))
    r, c = to_pixel(occ, rows[:, 1], rows[:, 2])
    first = next(iter(trajs.values()))[0]
    r0, c0 = to_pixel(occ, first[1:2], first[2:3])
    floor = reachable_floor(occ, (r0[0], c0[0]), radius_px, cover_px)
    coverage = 100.0 * (disk_union(occ.shape, r, c, cover_px) & floor).sum() / floor.sum()
    overlaps = int(colliding_points(occ, r, c, radius_px).sum())
    gap = np.inf
    ids = sorted(trajs)
    n = min(len(t) for t in trajs.values())
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            ta, tb = trajs[a][:n], trajs[b][:n]
            assert np.allclose(ta[:, 0], tb[:, 0]), "rows of different robots at different times"
            gap = min(gap, float(np.hypot(*(ta[:, 1:3] - tb[:, 1:3]).T).min()))
    return {"coverage_pct": float(coverage), "wall_overlaps": overlaps,
            "min_centre_gap_m": gap, "two_radii_m": 2 * radius_m}


def main() -> None:
    for arg in sys.argv[1:]:
        out = check_run(Path(arg))
        print(f"{arg}: coverage {out['coverage_pct']:.2f} %, {out['wall_overlaps']} points "
              f"overlap walls, closest centres {out['min_centre_gap_m']:.4f} m "
              f"(two radii {out['two_radii_m']:.2f} m)")


if __name__ == "__main__":
    main()
