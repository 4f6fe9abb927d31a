"""How long an offline plan takes: its timing in `fleet plan` against a robot.

    python benchmarks/bench_plan_timing.py MAP.yaml [MAP.yaml ...]

Per map (robot radius 0.15 m, start at the centre): the plan's makespan as `fleet plan`
times it now (trapezoid profiles within the drive limits, fleet/core/trajectory.py) and
as it was timed before (constant speed 0.3 m/s and turn rate 1.5 rad/s); the plan
driven by the fleet's robot base in the simulator (benchmarks/drive_plan.py: first the
plan itself, with its contacts with walls, then the plan laid 1 cm clear of the radius,
as the fleet plans); and a 1-robot `fleet up` run from the same start, whose makespan
the plan's should match.  Progress goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from drive_plan import drive_plan

from fleet.core.floor import prepare_floor
from fleet.core.footprint import RobotSpec
from fleet.core.maps import load_map
from fleet.offline.offline_plan import plan_offline, trajectory_of


def constant_rate_makespan(points: np.ndarray, speed: float, turn_rate: float) -> float:
    """The old timing: every segment at ``speed``, every turn at ``turn_rate``."""
    steps = np.diff(points, axis=0)
    steps = steps[np.hypot(*steps.T) > 1e-12]
    heading = np.unwrap(np.arctan2(steps[:, 1], steps[:, 0]))
    return float(np.hypot(*steps.T).sum() / speed + np.abs(np.diff(heading)).sum() / turn_rate)


def fleet_makespan(map_path: Path, out: Path) -> float:
    subprocess.run([sys.executable, "-m", "fleet.cli", "up", "--robots", "1", "--map",
                    str(map_path), "--out", str(out), "--no-recording"], capture_output=True,
                   text=True, start_new_session=True)
    record = out / "run.json"
    if not record.exists():
        return float("nan")
    return float(json.loads(record.read_text())["metrics"]["makespan_s"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("maps", nargs="+", type=Path)
    args = ap.parse_args()
    print("| map | plan s (now) | plan s (before) | driven s (contacts) | driven, 1 cm clear s "
          "(contacts) | fleet up, 1 robot s | plan now / fleet | plan before / fleet |")
    print("|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for map_path in args.maps:
            print(f"{map_path.stem} ...", file=sys.stderr, flush=True)
            occ = load_map(map_path)
            driven = []
            for radius in (0.15, 0.16):
                fl = prepare_floor(occ, RobotSpec(radius, 0.3), "center")
                plan = plan_offline(fl)
                x, y = fl.lattice.pixel_to_world(plan.path_px[:, 0], plan.path_px[:, 1])
                points = np.column_stack([x, y])
                if radius == 0.15:
                    now = float(trajectory_of(fl, plan)[-1, 0])
                    before = constant_rate_makespan(points, 0.3, 1.5)
                run = drive_plan(occ, points, 0.15)
                driven.append(f"{run.trajectory[-1, 0]:.0f} ({run.contacts})")
            fleet = fleet_makespan(map_path, Path(tmp) / map_path.stem)
            print(f"| {map_path.stem} | {now:.0f} | {before:.0f} | {driven[0]} | {driven[1]} | "
                  f"{fleet:.0f} | {now / fleet:.3f} | {before / fleet:.3f} |", flush=True)


if __name__ == "__main__":
    main()
