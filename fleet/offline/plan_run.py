"""`fleet plan` and `fleet bench-plan`: offline plans turned into run records and tables."""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from fleet.core.choices import Rule
from fleet.core.fine_coverage import floor_figures
from fleet.core.floor import Floor, prepare_floor
from fleet.core.footprint import RobotSpec, coverage_radius_px
from fleet.core.maps import load_map
from fleet.core.metrics import swept_mask
from fleet.core.render import coverage_picture, save_picture
from fleet.core.run_record import write_run_json, write_trajectories
from fleet.offline.offline_plan import (
    OfflinePlan,
    plan_metrics,
    plan_offline,
    trajectory_of,
    warm_up,
)
from robot_agent.binn import BinnParams

ROBOT_ID = "robot_1"
REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_MAP = REPO_ROOT / "configs" / "maps" / "aws_small_house" / "aws_small_house.yaml"


def parse_start(text: str) -> str | tuple[float, float]:
    """``corner``, ``center`` or ``x,y`` in metres -> a start for ``prepare_floor``."""
    text = text.strip()
    if text in ("corner", "center"):
        return text
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        x, y = float(parts[0]), float(parts[1])
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError
        return x, y
    except ValueError:
        raise ValueError(
            f"start must be 'corner', 'center' or 'x,y' in metres, got {text!r}"
        ) from None


@dataclass
class PlanResult:
    floor: Floor
    plan: OfflinePlan
    trajectory: np.ndarray
    metrics: dict
    wall_s: float


def plan_map(map_path: Path, robot: RobotSpec, start: str | tuple[float, float],
             rule: Rule = Rule.ZIGZAG, params: BinnParams | None = None,
             completion: bool = True, edge: bool = True) -> PlanResult:
    """Load a map, plan one robot's coverage and measure it."""
    warm_up()
    t0 = time.perf_counter()
    fl = prepare_floor(load_map(map_path), robot, start)
    return plan_on_floor(fl, rule, params, completion, time.perf_counter() - t0, edge)


def plan_on_floor(fl: Floor, rule: Rule, params: BinnParams | None = None,
                  completion: bool = True, setup_s: float = 0.0,
                  edge: bool = True) -> PlanResult:
    """Plan one robot's coverage of a prepared floor and measure it."""
    t0 = time.perf_counter()
    plan = plan_offline(fl, rule, params, completion, edge=edge)
    trajectory = trajectory_of(fl, plan)
    metrics = plan_metrics(fl, plan, trajectory)
    return PlanResult(fl, plan, trajectory, metrics, setup_s + time.perf_counter() - t0)


def write_plan_record(out: Path, map_path: Path, result: PlanResult,
                      params: BinnParams) -> dict:
    """Write run.json, trajectories.csv and coverage.png of an offline plan; returns the
    record's metrics."""
    out.mkdir(parents=True, exist_ok=True)
    fl, plan = result.floor, result.plan
    start = result.trajectory[0]
    robot_metrics = dict(result.metrics)
    truth = floor_figures(fl.occ, fl.robot.radius_m, fl.robot.width_m, fl.robot.max_speed_mps,
                          [result.trajectory], 1, robot_metrics["makespan_s"],
                          robot_metrics["path_length_m"], robot_metrics["rotation_rad"])
    fleet_metrics = {**robot_metrics, **truth, "robots": {ROBOT_ID: robot_metrics}}
    write_run_json(
        out / "run.json",
        map_path=str(map_path),
        robot_radius_m=fl.robot.radius_m,
        coverage_width_m=fl.robot.width_m,
        robots={ROBOT_ID: {"start": [float(start[1]), float(start[2]), float(start[3])]}},
        params={
            "mode": "offline-plan",
            "rule": plan.rule,
            "binn": asdict(params),
            "cell_size_m": fl.cell_px * fl.occ.resolution_m,
            "lane_axis": plan.lane_axis,
            "lattice_shift_cells": list(plan.shift),
            "tries": plan.tries,
            "edge_pass": plan.edge_m > 0,
            "speed_mps": fl.robot.max_speed_mps,
            "turn_rate_rps": fl.robot.max_turn_rate_rps,
        },
        metrics=fleet_metrics,
        completed=bool(plan.cell_plan.covered.all()),
    )
    write_trajectories(out / "trajectories.csv", {ROBOT_ID: result.trajectory})
    rows, cols = fl.occ.world_to_pixel(result.trajectory[:, 1], result.trajectory[:, 2])
    path_px = np.column_stack([rows, cols])
    swept = swept_mask(fl.occ.shape, path_px,
                       coverage_radius_px(fl.robot.width_m, fl.occ.resolution_m))
    save_picture(coverage_picture(fl.occ, fl.floor, swept, [path_px]), out / "coverage.png")
    return fleet_metrics


def find_maps(directory: Path) -> list[Path]:
    """Every map YAML below ``directory`` (a YAML with an ``image`` key), sorted."""
    found = []
    for path in sorted(directory.rglob("*.yaml")):
        try:
            head = path.read_text(errors="replace")
        except OSError:
            continue
        if any(line.strip().startswith("image:") for line in head.splitlines()):
            found.append(path)
    return found


BENCH_COLUMNS = (
    ("map", "map"), ("start", "start"), ("rule", "rule"), ("cells", "cells"),
    ("coverage %", "coverage_pct"), ("cells %", "cell_coverage_pct"),
    ("path m", "path_length_m"), ("turns", "turns"), ("rotation rad", "rotation_rad"),
    ("overlap %", "overlap_pct"), ("redundancy", "redundancy"), ("makespan s", "makespan_s"),
    ("planning s", "planning_s"), ("wall s", "wall_s"),
)


def bench_row(map_name: str, start: str, rule: Rule, result: PlanResult) -> dict:
    return {"map": map_name, "start": start, "rule": rule, **result.metrics,
            "wall_s": result.wall_s}


def markdown_table(rows: list[dict]) -> str:
    """A markdown table of benchmark rows with BENCH_COLUMNS."""
    head = "| " + " | ".join(title for title, _ in BENCH_COLUMNS) + " |"
    rule = "|" + "|".join("---" for _ in BENCH_COLUMNS) + "|"
    lines = [head, rule]
    for row in rows:
        cells = []
        for _, key in BENCH_COLUMNS:
            value = row[key]
            if isinstance(value, float):
                cells.append(f"{value:.3f}" if key in ("redundancy", "planning_s", "wall_s")
                             else f"{value:.1f}")
            else:
                cells.append(str(value))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
