"""A robot lost at many moments, in one process (the same loop and policy as `fleet up`).

    python benchmarks/bench_loss.py [MAP.yaml] [--robots 3] [--at 10,30,60,100,150,220,300]
                                    [--agent [--lag 5]] [--only robot_2]

For each robot and each moment (sim seconds) the robot's body dies there (a simulator
fault) and the others finish the floor; with ``--agent`` its agent is killed instead
(it stops answering, its base drives out the route it had, and the loss is noticed
``--lag`` sim seconds later, as a SIGKILL and a lapsed liveliness token are on the
bus).  Prints one markdown row per run: how it ended, makespan [sim s], coverage of
the footprint-reachable floor recomputed by the tests' independent checker (pixel
centres), the 1 cm grid's coverage of the floor the lost body does not occupy or wall
off (``fleet.core.fine_coverage``, the body where its trajectory ends), collisions.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the checker
from test_fleet_loop import recomputed_coverage, run_with_agent_killed

from fleet.core.fine_coverage import fine_coverage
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
    ap.add_argument("--at", default="10,30,60,100,150,220,300",
                    help="moments [sim s]: a list, or start:stop:step")
    ap.add_argument("--agent", action="store_true", help="kill the agent, not the body")
    ap.add_argument("--lag", type=float, default=5.0, help="sim s until an agent is missed")
    ap.add_argument("--only", help="this robot only")
    args = ap.parse_args()
    if ":" in args.at:
        a, b, step = (float(v) for v in args.at.split(":"))
        moments = [float(v) for v in np.arange(a, b, step)]
    else:
        moments = [float(a) for a in args.at.split(",")]
    occ = load_map(args.map)
    world = build_world(occ, RobotSpec(0.15), "center")
    starts = {f"robot_{i + 1}": p for i, p in enumerate(spread_start_poses(world, args.robots))}
    print("| map | lost | what | at s | end | makespan s | recomputed coverage % | "
          "1 cm coverage % of the floor the body leaves | collisions |")
    print("|---|---|---|---|---|---|---|---|---|")
    for victim in [args.only] if args.only else starts:
        for at in moments:
            if args.agent:
                end, result = run_with_agent_killed(occ, world, at, args.lag, victim,
                                                    args.robots)
            else:
                sim = Simulator(occ, {r: SimRobot() for r in starts},
                                SimConfig(faults=(Fault(victim, at, "die"),)))
                result = run_fleet(world, sim, starts, max_sim_s=5000)
                end = "complete" if result.completed else "not complete"
            trajs = list(result.trajectories.values())
            body = result.trajectories[victim][-1:, 1:3]
            fine = fine_coverage(occ, 0.15, 0.3, trajs, body)
            print(f"| {args.map.stem} | {victim} | {'agent' if args.agent else 'body'} | "
                  f"{at:g} | {end} | {result.makespan_s:.0f} | "
                  f"{recomputed_coverage(occ, result):.2f} | {fine.coverage_pct:.2f} | "
                  f"{result.collisions} |", flush=True)


if __name__ == "__main__":
    main()
