"""Fleet speed-up through the real runtime: `fleet up` with 1, 3 and 8 robots per map.

    python benchmarks/bench_fleet.py MAP.yaml [MAP.yaml ...] [--robots 1,3,8] [--speed max]

Each run is a real `fleet up` (coordinator, simulator and one agent process per robot
on loopback, lockstep), headless and without a recording.  Robots start spread over
the floor from its centre (the 1-robot run starts at the centre), so every run of a map
shares the start area.  Prints one markdown row per run: completed, the run record's
floor coverage, makespan [sim s], makespan over the 1-robot makespan, wall time and
sim/wall, the speed while the fleet ran (the simulator's own figure, from its first tick
to the end, without start-up and record writing), and what benchmarks/check_run.py
recomputes from the record and the map alone: floor coverage, trajectory points
overlapping walls, closest robot centres [m]; then the record's coverage on the 1 cm
grid and makespan / T* (fleet/core/fine_coverage.py; '-' for records without them).
Progress goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from check_run import check_run


def run_fleet(map_path: Path, robots: int, out: Path) -> tuple[int, float, dict]:
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "fleet.cli", "up", "--robots", str(robots),
                           "--map", str(map_path), "--out", str(out), "--no-recording"],
                          capture_output=True, text=True, start_new_session=True)
    wall = time.monotonic() - t0
    record = out / "run.json"
    data = json.loads(record.read_text()) if record.exists() else {}
    return proc.returncode, wall, data


def run_speed(out: Path) -> float:
    """The simulator's last 'Nx real time' figure in its log (NaN if none)."""
    log = out / "sim.log"
    found = re.findall(r"([0-9.]+)x real time", log.read_text()) if log.exists() else []
    return float(found[-1]) if found else float("nan")


def _figure(metrics: dict, key: str) -> str:
    """A figure of the record against the continuous truth ('-' in older records)."""
    return f"{metrics[key]:.2f}" if key in metrics else "-"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("maps", nargs="+", type=Path)
    ap.add_argument("--robots", default="1,3,8")
    args = ap.parse_args()
    counts = [int(k) for k in args.robots.split(",")]
    print("| map | robots | exit | completed | floor coverage % | makespan s | vs 1 robot "
          "| wall s | sim / wall | while running | recomputed coverage % | wall overlaps "
          "| closest centres m | 1 cm coverage % | makespan / T* |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for map_path in args.maps:
            base = None
            for k in counts:
                print(f"{map_path.stem}: {k} robots ...", file=sys.stderr, flush=True)
                code, wall, data = run_fleet(map_path, k, Path(tmp) / f"{map_path.stem}-{k}")
                m = data.get("metrics", {})
                makespan = float(m.get("makespan_s", float("nan")))
                if k == 1:
                    base = makespan
                ratio = f"{makespan / base:.3f}" if base else "-"
                run = Path(tmp) / f"{map_path.stem}-{k}"
                check = check_run(run) if (run / "trajectories.csv").exists() else {}
                gap = check.get("min_centre_gap_m", float("nan"))
                print(f"| {map_path.stem} | {k} | {code} | {data.get('completed')} | "
                      f"{m.get('coverage_pct', float('nan')):.1f} | {makespan:.0f} | {ratio} | "
                      f"{wall:.0f} | {makespan / wall:.1f} | {run_speed(run):.1f} | "
                      f"{check.get('coverage_pct', float('nan')):.1f} | "
                      f"{check.get('wall_overlaps', '-')} | "
                      f"{'-' if k == 1 else f'{gap:.4f}'} | "
                      f"{_figure(m, 'fine_coverage_pct')} | "
                      f"{_figure(m, 'makespan_over_lower_bound')} |", flush=True)
                print(f"  done in {wall:.0f} s", file=sys.stderr, flush=True)


if __name__ == "__main__":
    main()
