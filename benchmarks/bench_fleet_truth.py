"""The fleet's figures against the continuous truth, in one process, on many maps.

    python benchmarks/bench_fleet_truth.py MAP.yaml [MAP.yaml ...] [--robots 3] [--no-edge-pass]
        [--starts N] [--first-set K]

The same loop and policy as `fleet up` (lockstep: the same makespan to the tick, tested),
without the bus.  Per map: completed, makespan [sim s], the 1 cm grid coverage of the
footprint-reachable floor (`fleet/core/fine_coverage.py`), makespan / T*, redundancy
(path x w / swept area - 1), the simulator's wall contacts, the closest robot centres
[m], the rotation per m^2 swept (what the robots turned, ``heading_rotation``
[rad/m^2]), the completion points handed out (on the edge pass, where the code has one) and
the wall time.  ``--no-edge-pass`` runs the completion with lone points only.

``--starts N`` runs each map from N sets of starts: the first spread from the floor's
centre (the table the earlier sessions recorded), the others spread from a cell drawn
by a generator seeded with the set's number.  One run's makespan swings by several per
cent with a small change of the policy (which robot reaches a point first, who is
re-shared what), so compare changes on the means over several sets: a last table gives
each map's mean and the geometric mean of makespan / T* over the maps.  ``--first-set K``
runs the sets K .. K + N - 1 (new starts, to look for faults the first sets do not meet).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from fleet.core.fine_coverage import fine_coverage
from fleet.core.fleet_world import FleetWorld, build_world, spread_start_poses
from fleet.core.footprint import RobotSpec
from fleet.core.maps import OccupancyMap, load_map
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
    ap.add_argument("--starts", type=int, default=1,
                    help="sets of start poses per map (see the module)")
    ap.add_argument("--first-set", type=int, default=0,
                    help="number of the first start set (see the module)")
    args = ap.parse_args()
    if args.starts < 1:
        ap.error(f"--starts must be at least 1, got {args.starts}")
    if args.first_set < 0:
        ap.error(f"--first-set must be at least 0, got {args.first_set}")
    print("| map | start set | robots | completed | makespan s | 1 cm coverage % | makespan / T* | "
          "redundancy | rotation rad/m² | wall contacts | closest centres m | "
          "completion points | wall s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    means: list[tuple[str, dict[str, float]]] = []
    for map_path in args.maps:
        occ = load_map(map_path)
        world = build_world(occ, RobotSpec(0.15), "center")
        runs = [fleet_run(world, occ, args.robots, start_set, args.no_edge_pass, map_path.stem)
                for start_set in range(args.first_set, args.first_set + args.starts)]
        means.append((map_path.stem, {key: float(np.mean([r[key] for r in runs]))
                                      for key in runs[0]}))
    if args.starts > 1 or len(means) > 1:
        print_means(means, args.starts)


def start_poses(world: FleetWorld, k: int, start_set: int) -> dict[str, tuple[float, float, float]]:
    """Set 0: spread from the floor's start; set s > 0: from a cell drawn with seed s."""
    first = None if start_set == 0 else \
        int(np.random.default_rng(start_set).integers(world.n_cells))
    return {f"robot_{i + 1}": p for i, p in enumerate(spread_start_poses(world, k, first))}


def fleet_run(world: FleetWorld, occ: OccupancyMap, k: int, start_set: int,
              no_edge_pass: bool, name: str) -> dict[str, float]:
    """One run from start set ``start_set``; prints its row, returns its figures."""
    starts = start_poses(world, k, start_set)
    sim = Simulator(occ, {r: SimRobot() for r in starts}, SimConfig())
    options = {"edge_pass": False} if no_edge_pass else {}
    t0 = time.perf_counter()
    result = run_fleet(world, sim, starts, **options)
    wall = time.perf_counter() - t0
    trajs = list(result.trajectories.values())
    fine = fine_coverage(occ, 0.15, 0.3, trajs)
    t_star = fine.floor_m2 / (k * 0.3 * 0.3)
    path = sum(float(np.hypot(*np.diff(t[:, 1:3], axis=0).T).sum()) for t in trajs)
    rotation = sum(heading_rotation(t[:, 3]) for t in trajs)
    points = next((e.split("; ")[1] for e in result.events if "cells covered" in e), "-")
    figures = {"completed": float(result.completed), "makespan_s": result.makespan_s,
               "coverage_pct": fine.coverage_pct, "t_star_ratio": result.makespan_s / t_star,
               "redundancy": path * 0.3 / fine.covered_m2 - 1,
               "rotation": rotation / fine.covered_m2, "contacts": float(len(sim.collisions))}
    print(f"| {name} | {start_set} | {k} | {result.completed} | {result.makespan_s:.0f} | "
          f"{fine.coverage_pct:.2f} | {figures['t_star_ratio']:.2f} | "
          f"{figures['redundancy']:.2f} | {figures['rotation']:.2f} | "
          f"{len(sim.collisions)} | "
          f"{closest_centres(result.trajectories):.4f} | {points} | {wall:.0f} |",
          flush=True)
    return figures


def print_means(means: list[tuple[str, dict[str, float]]], starts: int) -> None:
    """Each map's means over its start sets, and the geometric mean of makespan / T*."""
    print(f"\nMeans over {starts} start set(s):\n")
    print("| map | completed share | makespan s | 1 cm coverage % | makespan / T* | "
          "redundancy | rotation rad/m² | wall contacts |")
    print("|---|---|---|---|---|---|---|---|")
    for name, m in means:
        print(f"| {name} | {m['completed']:.2f} | {m['makespan_s']:.0f} | "
              f"{m['coverage_pct']:.2f} | {m['t_star_ratio']:.2f} | {m['redundancy']:.2f} | "
              f"{m['rotation']:.2f} | {m['contacts']:.1f} |")
    ratios = np.array([m["t_star_ratio"] for _, m in means])
    print(f"\nGeometric mean of makespan / T* over {len(means)} map(s): "
          f"{float(np.exp(np.log(ratios).mean())):.3f}")


if __name__ == "__main__":
    main()
