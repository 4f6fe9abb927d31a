"""What the live Rerun view costs a run: `fleet up` wall time with and without `--save`.

    python benchmarks/bench_view.py [--map MAP.yaml] [--robots 3] [--repeat 1]

Runs the same fleet (same map, starts and seed, lockstep) without any recording and
with the live view recording to an .rrd, and prints both wall times, their ratio, the
sim makespan, the recording size and the last coverage each reports.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_MAP = REPO / "configs" / "maps" / "aws_small_house" / "aws_small_house.yaml"


def run_fleet(map_path: Path, robots: int, out: Path, extra: list[str]) -> tuple[float, dict]:
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "fleet.cli", "up", "--robots", str(robots),
                           "--map", str(map_path), "--out", str(out), *extra],
                          capture_output=True, text=True, start_new_session=True)
    wall = time.monotonic() - t0
    if proc.returncode != 0:
        sys.exit(f"fleet up failed ({proc.returncode}): {proc.stderr[-500:]}")
    return wall, json.loads((out / "run.json").read_text())["metrics"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", type=Path, default=DEFAULT_MAP)
    ap.add_argument("--robots", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rows = []
        for i in range(args.repeat):
            base = Path(tmp) / f"plain{i}"
            wall_plain, m_plain = run_fleet(args.map, args.robots, base, ["--no-recording"])
            rrd = Path(tmp) / f"live{i}.rrd"
            wall_view, m_view = run_fleet(args.map, args.robots, Path(tmp) / f"view{i}",
                                          ["--save", str(rrd)])
            rows.append((wall_plain, wall_view, m_plain, m_view, rrd.stat().st_size))
    print(f"fleet up --robots {args.robots} on {args.map.name}\n")
    print("| run | wall, no view [s] | wall, --save [s] | ratio | makespan [s] | "
          "recording [MB] | coverage % |")
    print("|---|---|---|---|---|---|---|")
    for i, (wp, wv, mp, mv, size) in enumerate(rows):
        print(f"| {i + 1} | {wp:.1f} | {wv:.1f} | {wv / wp:.2f} | {mv['makespan_s']:.0f} "
              f"(plain {mp['makespan_s']:.0f}) | {size / 1e6:.1f} | {mv['coverage_pct']:.2f} |")


if __name__ == "__main__":
    main()
