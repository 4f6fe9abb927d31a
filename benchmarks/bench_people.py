"""People walking across the floor while the fleet sweeps it, in one process.

    python benchmarks/bench_people.py [--robots N]   (default: the file's 3)

Two people (0.2 m radius) walk loops across the bundled map, at 0.4 and 0.3 m/s, one
from t = 5 s and one from t = 20 s, on straight lines through its open rooms
(``configs/people_crossing.yaml``, which `fleet up --config` runs through the bus and
the test suite checks); the same loop and policy as `fleet up` run the fleet.  Prints
one markdown row: completed, makespan [sim s], coverage of the footprint-reachable floor
recomputed by the tests' checker (pixel centres), on the 1 cm grid, and the contacts
with the people, the walls and between robots (the simulator stops a robot at contact;
people keep clear of robots, wait for one in their way and then walk round it).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the checker
from test_fleet_loop import recomputed_coverage

from fleet.core.fine_coverage import fine_coverage
from fleet.core.fleet_scenario import layered_config, read_config_file
from fleet.core.fleet_world import build_world, spread_start_poses
from fleet.core.footprint import RobotSpec
from fleet.core.maps import load_map
from fleet.run.fleet_loop import run_fleet
from fleet.sim.scenario import sim_config
from fleet.sim.simulator import SimRobot, Simulator

REPO = Path(__file__).resolve().parents[1]
PEOPLE = REPO / "configs" / "people_crossing.yaml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=None)
    args = ap.parse_args()
    data = read_config_file(PEOPLE)
    data["map"] = str(PEOPLE.parent / data["map"])
    cfg = layered_config(data, str(PEOPLE), {"robots": args.robots})
    occ = load_map(cfg.map)
    world = build_world(occ, RobotSpec(0.15), "center")
    starts = {f"robot_{i + 1}": p for i, p in enumerate(spread_start_poses(world, cfg.robots))}
    sim = Simulator(occ, {r: SimRobot() for r in starts}, sim_config(cfg.sim))
    result = run_fleet(world, sim, starts, max_sim_s=8000)
    fine = fine_coverage(occ, 0.15, 0.3, list(result.trajectories.values()))
    people = sum(1 for c in sim.collisions if c.with_what.startswith("obstacle"))
    robots = sum(1 for c in sim.collisions if c.with_what in starts)
    walls = sum(1 for c in sim.collisions if c.with_what == "wall")
    print("| robots | completed | makespan s | recomputed coverage % | 1 cm coverage % | "
          "contacts with people | contacts between robots | contacts with walls |")
    print("|---|---|---|---|---|---|---|---|")
    print(f"| {cfg.robots} | {result.completed} | {result.makespan_s:.0f} | "
          f"{recomputed_coverage(occ, result):.2f} | {fine.coverage_pct:.2f} | {people} | "
          f"{robots} | {walls} |")


if __name__ == "__main__":
    main()
