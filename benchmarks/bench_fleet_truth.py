"""The fleet's figures against the continuous truth, in one process, on many maps.

    python benchmarks/bench_fleet_truth.py MAP.yaml [MAP.yaml ...] [--robots 3] [--no-edge-pass]

The same loop and policy as `fleet up` (lockstep: the same makespan to the tick, tested),
without the bus.  Per map: completed, makespan [sim s], the 1 cm grid coverage of the
footprint-reachable floor (`fleet/core/fine_coverage.py`), makespan / T*, redundancy
(path x w / swept area - 1), the simulator's wall contacts, the closest robot centres
[m], the rotation per m^2 swept (what the robots turned, ``heading_rotation``
[rad/m^2]), the completion points handed out (on the edge pass, where the code has one) and
the wall time.  ``--no-edge-pass`` runs the completion with lone points only.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from fleet.core.fine_coverage import fine_coverage
from fleet.core.fleet_world import build_world, spread_start_poses
from fleet.core.footprint import RobotSpec
from fleet.core.maps import load_map
from fleet.core.metrics import heading_rotation
from fleet.run.fleet_loop import run_fleet
from fleet.sim.simulator import SimConfig, SimRobot, Simulator


def closest_centres(trajectories: dict[str, np.ndarray]) -> float:
    trajs = list(trajectories.values())
    n = min(len(t) for t in trajs)
    gaps = [np.hypot(*(a[:n, 1:3] - b[:n, 1:3]).T).min()
            for i, a in enumerate(trajs) for b in trajs[i + 1:]]
    return float(min(gaps)) if gaps else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("maps", nargs="+", type=Path)
    ap.add_argument("--robots", type=int, default=3)
    ap.add_argument("--no-edge-pass", action="store_true")
    args = ap.parse_args()
    print("| map | robots | completed | makespan s | 1 cm coverage % | makespan / T* | "
          "redundancy | rotation rad/m² | wall contacts | closest centres m | "
          "completion points | wall s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for map_path in args.maps:
        occ = load_map(map_path)
        world = build_world(occ, RobotSpec(0.15), "center")
        k = args.robots
        starts = {f"robot_{i + 1}": p for i, p in enumerate(spread_start_poses(world, k))}
        sim = Simulator(occ, {r: SimRobot() for r in starts}, SimConfig())
        options = {"edge_pass": False} if args.no_edge_pass else {}
        t0 = time.perf_counter()
        result = run_fleet(world, sim, starts, **options)
        wall = time.perf_counter() - t0
        trajs = list(result.trajectories.values())
        fine = fine_coverage(occ, 0.15, 0.3, trajs)
        t_star = fine.floor_m2 / (k * 0.3 * 0.3)
        path = sum(float(np.hypot(*np.diff(t[:, 1:3], axis=0).T).sum()) for t in trajs)
        rotation = sum(heading_rotation(t[:, 3]) for t in trajs)
        points = next((e.split("; ")[1] for e in result.events if "cells covered" in e), "-")
        print(f"| {map_path.stem} | {k} | {result.completed} | {result.makespan_s:.0f} | "
              f"{fine.coverage_pct:.2f} | {result.makespan_s / t_star:.2f} | "
              f"{path * 0.3 / fine.covered_m2 - 1:.2f} | {rotation / fine.covered_m2:.2f} | "
              f"{len(sim.collisions)} | "
              f"{closest_centres(result.trajectories):.4f} | {points} | {wall:.0f} |",
              flush=True)


if __name__ == "__main__":
    main()
