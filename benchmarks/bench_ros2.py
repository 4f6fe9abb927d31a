"""The same fleet run with and without ROS 2 in the loop: `fleet up` as is, and
`fleet up --ros2` (every robot driven through nav_msgs/Odometry, sensor_msgs/LaserScan
and geometry_msgs/Twist over zenoh, its base in its agent), with rmw_zenoh keys and
with zenoh-bridge-ros2dds keys; then the real-robot path (`fleet up --real-robots`,
`fleet track` following the odometry of `fleet sim --robots-only` robots paced at
``--real-speed``).

    python benchmarks/bench_ros2.py [MAP.yaml ...] [--robots 3] [--keys rmw_zenoh,ros2dds]
        [--real-speed 10]

Prints one markdown row per run: mode, exit, completed, the record's floor coverage and
its 1 cm figure, makespan [sim s] and makespan / T*, wall time, the simulator's speed
while running, its contact count, and what benchmarks/check_run.py recomputes from the
record and the map alone (floor coverage, trajectory points overlapping walls, closest
robot centres [m]).  Default map: the bundled one.  Progress goes to stderr.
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

BUNDLED = Path(__file__).resolve().parents[1] / "configs/maps/aws_small_house/aws_small_house.yaml"


def run(map_path: Path, robots: int, out: Path, keys: str | None,
        real_speed: float | None = None) -> tuple[int, float, dict]:
    cmd = [sys.executable, "-m", "fleet.cli", "up", "--robots", str(robots), "--map",
           str(map_path), "--out", str(out), "--no-recording"]
    if keys is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        config = out.parent / f"{out.name}.yaml"
        config.write_text(f"ros2: {{keys: {keys}}}\n")
        cmd += ["--ros2", "--config", str(config)]
    endpoint = None
    if real_speed is not None:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
        from fleet.bus import free_port
        from fleet.core.fleet_world import build_world, spread_start_poses
        from fleet.core.footprint import RobotSpec
        from fleet.core.maps import load_map

        endpoint = f"tcp/127.0.0.1:{free_port()}"
        world = build_world(load_map(map_path), RobotSpec(0.15), "center")
        starts = ";".join(f"{x},{y}" for x, y, _ in spread_start_poses(world, robots))
        cmd += ["--real-robots", "--listen", endpoint, "--speed", str(real_speed),
                "--starts", starts]
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    robots_proc = None
    if endpoint is not None:  # the robots, once the run's scenario is written
        while not (out / "scenario.json").exists() and proc.poll() is None:
            time.sleep(0.1)
        with (out.parent / f"{out.name}-robots.log").open("w") as log:
            robots_proc = subprocess.Popen(
                [sys.executable, "-m", "fleet.cli", "sim", "--robots-only", "--scenario",
                 str(out / "scenario.json"), "--connect", endpoint], stdout=log,
                stderr=subprocess.STDOUT, start_new_session=True)
    proc.communicate()
    wall = time.monotonic() - t0
    if robots_proc is not None:
        robots_proc.terminate()
        robots_proc.wait()
    record = out / "run.json"
    return proc.returncode, wall, json.loads(record.read_text()) if record.exists() else {}


def sim_figures(out: Path) -> tuple[float, str]:
    """The simulator's last 'Nx real time' figure and its contact count (for real-robot
    runs: the robots' contacts, no speed)."""
    log = out / "sim.log"
    if not log.exists():
        log = out.parent / f"{out.name}-robots.log"
    text = log.read_text() if log.exists() else ""
    speeds = re.findall(r"([0-9.]+)x real time", text)
    contacts = re.findall(r"(\d+) contacts", text)
    return (float(speeds[-1]) if speeds else float("nan")), (contacts[-1] if contacts else "-")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("maps", nargs="*", type=Path, default=[BUNDLED])
    ap.add_argument("--robots", type=int, default=3)
    ap.add_argument("--keys", default="rmw_zenoh,ros2dds")
    ap.add_argument("--real-speed", type=float, default=10.0)
    args = ap.parse_args()
    modes = [(None, None), *((k, None) for k in args.keys.split(",")),
             ("rmw_zenoh", args.real_speed)]
    print("| map | mode | exit | completed | coverage % | 1 cm coverage % | makespan s "
          "| makespan / T* | wall s | while running | contacts | recomputed coverage % "
          "| wall overlaps | closest centres m |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for map_path in args.maps:
            for keys, real in modes:
                mode = "robot interface" if keys is None else f"ROS 2, {keys}"
                if real is not None:
                    mode = f"real robots ({keys}, played at {real:g}x)"
                print(f"{map_path.stem}: {mode} ...", file=sys.stderr, flush=True)
                out = Path(tmp) / f"{map_path.stem}-{keys or 'plain'}{'-real' if real else ''}"
                code, wall, data = run(map_path, args.robots, out, keys, real)
                m = data.get("metrics", {})
                check = check_run(out) if (out / "trajectories.csv").exists() else {}
                speed, contacts = sim_figures(out)
                nan = float("nan")
                print(f"| {map_path.stem} | {mode} | {code} | {data.get('completed')} | "
                      f"{m.get('coverage_pct', nan):.2f} | {m.get('fine_coverage_pct', nan):.2f} "
                      f"| {m.get('makespan_s', nan):.0f} | "
                      f"{m.get('makespan_over_lower_bound', nan):.2f} | {wall:.0f} | "
                      f"{speed:.1f} | {contacts} | {check.get('coverage_pct', nan):.2f} | "
                      f"{check.get('wall_overlaps', '-')} | "
                      f"{check.get('min_centre_gap_m', nan):.4f} |", flush=True)


if __name__ == "__main__":
    main()
