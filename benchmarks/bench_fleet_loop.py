"""The fleet's compute alone: the same loop and policy as `fleet up`, in one process.

    python benchmarks/bench_fleet_loop.py MAP.yaml [MAP.yaml ...] [--robots 3,8]

No bus and no processes: what is left is the simulator, the robot bases, the agents'
decisions and the coordinator's policy, so this is the ceiling of the speed through the
bus.  Prints one markdown row per run: makespan [sim s], wall [s], sim/wall, the agent
decisions asked, and a hash of the trajectories (equal hashes: the same run to the bit,
for comparing two versions that should not change behaviour).
"""

from __future__ import annotations

import argparse
import hashlib
import time
from pathlib import Path

import numpy as np

from fleet.core.fleet_world import build_world, spread_start_poses
from fleet.core.footprint import RobotSpec
from fleet.core.maps import load_map
from fleet.run.fleet_loop import run_fleet
from fleet.sim.simulator import SimConfig, SimRobot, Simulator


def trajectory_hash(trajectories: dict[str, np.ndarray]) -> str:
    digest = hashlib.sha256()
    for r in sorted(trajectories):
        digest.update(np.ascontiguousarray(trajectories[r]).tobytes())
    return digest.hexdigest()[:16]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("maps", nargs="+", type=Path)
    ap.add_argument("--robots", default="3")
    args = ap.parse_args()
    print("| map | robots | completed | makespan s | wall s | sim / wall | decisions | "
          "trajectory hash |")
    print("|---|---|---|---|---|---|---|---|")
    for map_path in args.maps:
        occ = load_map(map_path)
        world = build_world(occ, RobotSpec(0.15), "center")
        for k in (int(v) for v in args.robots.split(",")):
            starts = {f"robot_{i + 1}": p for i, p in enumerate(spread_start_poses(world, k))}
            sim = Simulator(occ, {r: SimRobot() for r in starts}, SimConfig())
            t0 = time.perf_counter()
            result = run_fleet(world, sim, starts)
            wall = time.perf_counter() - t0
            print(f"| {map_path.stem} | {k} | {result.completed} | {result.makespan_s:.0f} | "
                  f"{wall:.1f} | {result.makespan_s / wall:.1f}x | {result.asked} | "
                  f"{trajectory_hash(result.trajectories)} |", flush=True)


if __name__ == "__main__":
    main()
