"""Simulator speed benchmark: prints a markdown table for BENCHMARKS.md.

    python benchmarks/bench_simulator.py [--maps ../shared/maps]

1. One step of 8 robots, each with a 180-beam lidar (8 m), on the largest shared map.
2. Sim time over wall time for 3 robots without lidar (as fast as possible).
Robots drive random (seeded) commands, so they also turn, stop at walls and collide.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from fleet.core.floor import prepare_floor
from fleet.core.footprint import RobotSpec
from fleet.core.maps import load_map
from fleet.offline.plan_run import find_maps
from fleet.sim.lidar import LidarSpec
from fleet.sim.simulator import SimConfig, SimRobot, Simulator


def spread_starts(map_path: Path, k: int) -> dict[str, tuple[float, float, float]]:
    """k collision-free, well separated start poses on the map's largest free area."""
    fl = prepare_floor(load_map(map_path), RobotSpec(0.15), "center")
    rows, cols = np.nonzero(fl.reachable)
    order = np.random.default_rng(0).permutation(len(rows))
    chosen: list[tuple[float, float]] = []
    for i in order:
        x, y = fl.lattice.pixel_to_world(np.array(rows[i] + 0.5), np.array(cols[i] + 0.5))
        if all(np.hypot(x - cx, y - cy) > 1.0 for cx, cy in chosen):
            chosen.append((float(x), float(y)))
        if len(chosen) == k:
            break
    return {f"robot_{i + 1}": (x, y, 0.0) for i, (x, y) in enumerate(chosen)}


def run(map_path: Path, k: int, lidar: LidarSpec | None, steps: int) -> list[float]:
    occ = load_map(map_path)
    starts = spread_starts(map_path, k)
    sim = Simulator(occ, {rid: SimRobot() for rid in starts}, SimConfig(lidar=lidar))
    sim.reset(0, starts)
    rng = np.random.default_rng(1)
    times = []
    for _ in range(steps):
        commands = {rid: (rng.uniform(0.0, 0.3), rng.uniform(-1.5, 1.5)) for rid in starts}
        t0 = time.perf_counter()
        sim.step(commands)
        times.append(time.perf_counter() - t0)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maps", type=Path, default=Path("../shared/maps"))
    parser.add_argument("--steps", type=int, default=2000)
    args = parser.parse_args()
    maps = find_maps(args.maps)
    largest = max(maps, key=lambda p: load_map(p).classes.size)
    run(largest, 2, LidarSpec(), 5)  # compile
    lidar_times = run(largest, 8, LidarSpec(beams=180, range_m=8.0), args.steps)
    plain = run(largest, 3, None, args.steps)
    dt = SimConfig().dt_s
    print("| case | map | step median | step p95 | sim time / wall time |")
    print("|---|---|---|---|---|")
    for name, times in (("8 robots, 180-beam lidar each", lidar_times),
                        ("3 robots, no lidar", plain)):
        print(f"| {name} | {largest.stem} | {statistics.median(times) * 1e3:.3f} ms "
              f"| {np.percentile(times, 95) * 1e3:.3f} ms | {dt / np.mean(times):.0f}x |")


if __name__ == "__main__":
    main()
