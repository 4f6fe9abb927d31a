"""A robot lost at many moments, in one process (the same loop and policy as `fleet up`).

    python benchmarks/bench_loss.py [MAP.yaml] [--robots 3] [--at 10,30,60,100,150,220,300]

For each robot and each moment (sim seconds) the robot's body dies there (a simulator
fault) and the others finish the floor.  Prints one markdown row per run: completed,
makespan [sim s], coverage of the footprint-reachable floor recomputed by the tests'
independent checker (pixel centres), collisions.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the checker
from test_fleet_loop import recomputed_coverage

from fleet.core.fleet_world import build_world, spread_start_poses
from fleet.core.footprint import RobotSpec
from fleet.core.maps import load_map
from fleet.run.fleet_loop import run_fleet
from fleet.sim.simulator import Fault, SimConfig, SimRobot, Simulator

REPO = Path(__file__).resolve().parents[1]
SMALL_MAP = REPO / "configs" / "maps" / "turtlebot3_world" / "turtlebot3_world.yaml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("map", nargs="?", type=Path, default=SMALL_MAP)
    ap.add_argument("--robots", type=int, default=3)
    ap.add_argument("--at", default="10,30,60,100,150,220,300")
    args = ap.parse_args()
    occ = load_map(args.map)
    world = build_world(occ, RobotSpec(0.15), "center")
    starts = {f"robot_{i + 1}": p for i, p in enumerate(spread_start_poses(world, args.robots))}
    print("| map | lost | at s | completed | makespan s | recomputed coverage % | collisions |")
    print("|---|---|---|---|---|---|---|")
    for victim in starts:
        for at in (float(a) for a in args.at.split(",")):
            sim = Simulator(occ, {r: SimRobot() for r in starts},
                            SimConfig(faults=(Fault(victim, at, "die"),)))
            result = run_fleet(world, sim, starts, max_sim_s=5000)
            print(f"| {args.map.stem} | {victim} | {at:.0f} | {result.completed} | "
                  f"{result.makespan_s:.0f} | {recomputed_coverage(occ, result):.2f} | "
                  f"{result.collisions} |", flush=True)


if __name__ == "__main__":
    main()
