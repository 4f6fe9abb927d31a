"""The run records' coverage against the continuous truth, on every map of a folder.

    python benchmarks/bench_truth.py ../shared/maps [--start center]

For each map: the offline plan (`fleet plan`'s default rule), then its coverage three
ways: on map pixel centres (the record's `coverage_pct`), on the 1 cm grid of
`fleet/core/fine_coverage.py` (the record's `fine_coverage_pct`) and in exact plane
geometry by the tests' shapely checker (`tests/checkers.continuous_coverage`), with the
reachable floor of the last two and the wall time of each.  Prints one markdown row per
map; progress goes to stderr.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the checker
from checkers import continuous_coverage

from fleet.core.fine_coverage import fine_coverage
from fleet.core.footprint import RobotSpec
from fleet.offline.plan_run import find_maps, plan_map


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--start", default="center")
    args = ap.parse_args()
    print("| map | pixel centres % | 1 cm grid % | exact % | grid - exact pp | floor m² "
          "(grid / exact) | grid s | exact s |")
    print("|---|---|---|---|---|---|---|---|")
    for path in find_maps(args.folder):
        print(f"{path.stem} ...", file=sys.stderr, flush=True)
        result = plan_map(path, RobotSpec(0.15), args.start)
        occ = result.floor.occ
        t0 = time.perf_counter()
        fine = fine_coverage(occ, 0.15, 0.3, [result.trajectory])
        t1 = time.perf_counter()
        area, exact = continuous_coverage(occ, [result.trajectory], 0.15, 0.3)
        t2 = time.perf_counter()
        print(f"| {path.stem} | {result.metrics['coverage_pct']:.2f} | "
              f"{fine.coverage_pct:.2f} | {exact:.2f} | {fine.coverage_pct - exact:+.2f} | "
              f"{fine.floor_m2:.1f} / {area:.1f} | {t1 - t0:.1f} | {t2 - t1:.1f} |", flush=True)


if __name__ == "__main__":
    main()
