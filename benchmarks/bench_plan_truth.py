"""`fleet plan` on every map of a folder, measured against the continuous truth.

    python benchmarks/bench_plan_truth.py ../shared/maps [--start center]

Per map (robot radius 0.15 m, the default rule): the 1 cm grid coverage of the
footprint-reachable floor (`fleet/core/fine_coverage.py`), the plan's makespan as
`fleet plan` times it, T* = A / (w v_max) and makespan / T*, the redundancy (path x w /
swept area - 1), rotation per swept m², the length of the edge pass (where the code has
one) and the planning time.  One markdown row per map; progress goes to stderr.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from fleet.core.fine_coverage import floor_figures
from fleet.core.footprint import RobotSpec
from fleet.offline.plan_run import find_maps, plan_map


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--start", default="center")
    args = ap.parse_args()
    print("| map | 1 cm coverage % | makespan s | T* s | makespan / T* | redundancy | "
          "rotation rad/m² | edge pass m | planning s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for path in find_maps(args.folder):
        print(f"{path.stem} ...", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        result = plan_map(path, RobotSpec(0.15), args.start)
        planning = time.perf_counter() - t0
        m = result.metrics
        f = floor_figures(result.floor.occ, 0.15, 0.3, 0.3, [result.trajectory], 1,
                          m["makespan_s"], m["path_length_m"], m["rotation_rad"])
        print(f"| {path.stem} | {f['fine_coverage_pct']:.2f} | {m['makespan_s']:.0f} | "
              f"{f['lower_bound_s']:.0f} | {f['makespan_over_lower_bound']:.2f} | "
              f"{f['fine_redundancy']:.2f} | {f['rotation_rad_per_m2']:.1f} | "
              f"{m.get('edge_pass_m', 0.0):.0f} | {planning:.1f} |", flush=True)


if __name__ == "__main__":
    main()
