"""Decomposition speed and quality benchmark: prints a markdown table for BENCHMARKS.md.

    python benchmarks/bench_decomposition.py [--maps ../shared/maps]

Partitions the reachable coverage cells (0.294 m) of each shared map among k robots
spread over the floor, with each method, and reports runtime, imbalance and border.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import numpy as np

from decomposition import METHODS, boundary_length, decompose, spread_cells
from fleet.core.floor import coverage_grid, prepare_floor
from fleet.core.footprint import RobotSpec
from fleet.core.maps import load_map
from fleet.offline.plan_run import find_maps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maps", type=Path, default=Path("../shared/maps"))
    parser.add_argument("--ks", default="2,3,4,8")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    ks = [int(v) for v in args.ks.split(",")]
    warm = np.ones((6, 6), dtype=bool)
    for method in METHODS:  # compile once
        decompose(warm, [(0, 0), (5, 5)], method=method)
    print("| map | cells | k | method | runtime s (median) | imbalance | 1:2 speeds share "
          "| border m |")
    print("|---|---|---|---|---|---|---|---|")
    for map_path in find_maps(args.maps):
        fl = prepare_floor(load_map(map_path), RobotSpec(0.15), "center")
        grid, start_cell = coverage_grid(fl)
        mask = grid.index >= 0
        cell_m = grid.cell_px * fl.lattice.resolution_m
        for k in ks:
            starts = spread_cells(mask, k, tuple(grid.blocks[start_cell]))
            for method in METHODS:
                runs = [decompose(mask, starts, method=method) for _ in range(args.repeats)]
                d = runs[-1]
                t = statistics.median(r.runtime_s for r in runs)
                n = decompose(mask, starts, speeds=[1.0, 2.0] + [1.0] * (k - 2),
                              method=method).cells_per_region
                print(f"| {map_path.stem} | {grid.n_cells} | {k} | {method} | {t:.3f} "
                      f"| {d.imbalance:.3f} | {n[1] / n[0]:.2f} "
                      f"| {boundary_length(d.graph, d.labels, cell_m):.0f} |", flush=True)


if __name__ == "__main__":
    main()
