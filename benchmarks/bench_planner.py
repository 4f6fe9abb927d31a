"""Planner speed benchmark: prints markdown tables for BENCHMARKS.md.

    python benchmarks/bench_planner.py [--maps ../shared/maps]

1. One exact shunting step of the whole lattice (1000 x 1000) and of the local window.
2. Planning time of the default rule on the bundled map (aws_small_house).
3. Planning time against the number of cells: one map at three cell sizes (robot
   radius 0.30, 0.21 and 0.15 m with cells of the coverage width 2r, so that each plan
   is a complete one), split into the cell plan (BINN steps and escapes) and the whole
   recipe (four tries, paths, floor completion).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from fleet.core.floor import coverage_grid, prepare_floor
from fleet.core.footprint import RobotSpec
from fleet.core.maps import load_map
from fleet.offline.offline_plan import plan_offline, warm_up
from fleet.offline.plan_run import DEFAULT_MAP
from robot_agent.binn import BinnParams, activity_step, local_activity_step
from robot_agent.planner import plan_coverage


def timed(fn, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def bench_activity(rng: np.random.Generator) -> list[str]:
    params = BinnParams()
    inputs = np.choose(rng.integers(0, 3, (1000, 1000)), [params.E, 0.0, -params.E])
    x = rng.uniform(-0.5, 0.9, (1000, 1000))
    activity_step(x, inputs, params)  # compile
    full = timed(lambda: activity_step(x, inputs, params), 30)
    local = timed(lambda: local_activity_step(x, inputs, params, (500, 500)), 2000)
    return [
        "| kernel | median | min |",
        "|---|---|---|",
        f"| full-grid step, 1000 x 1000 | {statistics.median(full) * 1e3:.2f} ms "
        f"| {min(full) * 1e3:.2f} ms |",
        f"| local step, 7 x 7 window | {statistics.median(local) * 1e6:.1f} us "
        f"| {min(local) * 1e6:.1f} us |",
    ]


def bench_plan(map_path: Path, radii: list[float], repeats: int) -> list[str]:
    occ = load_map(map_path)
    rows = ["| map | robot radius m | cells | cell plan s | cell plan us / cell "
            "| whole plan s | whole plan us / cell |",
            "|---|---|---|---|---|---|---|"]
    for radius in radii:
        fl = prepare_floor(occ, RobotSpec(radius), "center")
        grid, start_cell = coverage_grid(fl)
        cell_times = [plan_coverage(grid, start_cell).planning_s for _ in range(repeats)]
        whole = [plan_offline(fl).planning_s for _ in range(repeats)]
        n = grid.n_cells
        tc, tw = statistics.median(cell_times), statistics.median(whole)
        rows.append(f"| {map_path.stem} | {radius:.2f} | {n} | {tc:.3f} | {tc / n * 1e6:.0f} "
                    f"| {tw:.3f} | {tw / n * 1e6:.0f} |")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maps", type=Path, default=Path("../shared/maps"))
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    warm_up()
    rng = np.random.default_rng(0)
    print("### Activity update\n")
    print("\n".join(bench_activity(rng)))
    print("\n### Planning time, bundled map (default rule, 4 tries, completion)\n")
    print("\n".join(bench_plan(DEFAULT_MAP, [0.15], args.repeats)))
    scaling = args.maps / "ipa_office_g_furnished" / "ipa_office_g_furnished.yaml"
    if scaling.exists():
        print("\n### Planning time against cells (one map, three cell sizes)\n")
        print("\n".join(bench_plan(scaling, [0.30, 0.21, 0.15], args.repeats)))


if __name__ == "__main__":
    main()
