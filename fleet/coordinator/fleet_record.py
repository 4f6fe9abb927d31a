"""The run record of a fleet run (format ``fleet-run/1``, see ``fleet.core.run_record``)."""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np

from fleet import bus
from fleet.coordinator.coverage_book import CoverageBook
from fleet.core.fine_coverage import floor_figures
from fleet.core.fleet_scenario import FleetScenario
from fleet.core.fleet_world import PLANNING_CLEARANCE_M, FleetWorld
from fleet.core.footprint import coverage_radius_px
from fleet.core.metrics import (
    heading_rotation,
    overlap_pct,
    path_length,
    swept_mask,
    turns_and_rotation,
)
from fleet.core.render import coverage_picture, save_picture
from fleet.core.run_record import write_run_json, write_trajectories


def fleet_metrics(world: FleetWorld, trajectories: dict[str, np.ndarray],
                  book: CoverageBook, makespan_s: float) -> dict:
    """Fleet metrics over the union of the robots' sweeps, and per robot."""
    occ = world.floor.occ
    cover = coverage_radius_px(world.floor.robot.width_m, occ.resolution_m)
    width = world.floor.robot.width_m
    union = np.zeros(occ.shape, dtype=bool)
    robots = {}
    total_length = 0.0
    for r, traj in trajectories.items():
        if len(traj) == 0:
            robots[r] = {"path_length_m": 0.0}
            continue
        rows, cols = occ.world_to_pixel(traj[:, 1], traj[:, 2])
        swept = swept_mask(occ.shape, np.column_stack([rows, cols]), cover) & \
            world.measured_floor
        union |= swept
        length = path_length(traj[:, 1:3])
        total_length += length
        turns, _ = turns_and_rotation(traj[:, 1:3])
        rotation = heading_rotation(traj[:, 3])  # what it turned, backing up not counted
        cells = world.cells_of(traj[:, 1:3]).tolist()
        visits = [c for i, c in enumerate(cells) if c >= 0 and (i == 0 or c != cells[i - 1])]
        robots[r] = {
            "coverage_pct": 100.0 * float(swept.sum()) / max(int(world.measured_floor.sum()), 1),
            "path_length_m": length, "turns": turns, "rotation_rad": rotation,
            "overlap_pct": overlap_pct(visits) if visits else 0.0,
            "makespan_s": float(traj[-1, 0]),
        }
    covered_m2 = float(union.sum()) * occ.resolution_m**2
    rotation = float(sum(m.get("rotation_rad", 0.0) for m in robots.values()))
    robot = world.floor.robot  # planned with PLANNING_CLEARANCE_M; v_max as simulated
    truth = floor_figures(occ, robot.radius_m - PLANNING_CLEARANCE_M, width, robot.max_speed_mps,
                          list(trajectories.values()), len(trajectories), makespan_s,
                          total_length, rotation)
    return {
        "coverage_pct": 100.0 * float(union.sum()) / max(int(world.measured_floor.sum()), 1),
        "cell_coverage_pct": 100.0 * float(book.covered.mean()),
        "path_length_m": total_length,
        "turns": int(sum(m.get("turns", 0) for m in robots.values())),
        "rotation_rad": rotation,
        "overlap_pct": float(np.mean([m.get("overlap_pct", 0.0) for m in robots.values()])),
        "redundancy": total_length * width / covered_m2 - 1.0 if covered_m2 > 0 else 0.0,
        "makespan_s": makespan_s,
        "planning_s": 0.0,
        **truth,
        "robots": robots,
    }


def contact_record(final: bus.TrajectoryMsg | None) -> dict | None:
    """The run's contacts for its record, from the simulator's final batch: the total,
    by what was touched (wall, robot, obstacle), and the first ones one by one; None
    when no simulator said (real robots, or its last batch never came)."""
    if final is None or final.contacts is None:
        return None
    kinds = {"wall": 0, "robot": 0, "obstacle": 0}
    for c in final.contacts:
        kinds["wall" if c.with_what == "wall" else
              "obstacle" if c.with_what.startswith("obstacle") else "robot"] += 1
    return {"total": final.contacts_total, "listed": kinds,
            "first": [msgspec.to_builtins(c) for c in final.contacts]}


def write_fleet_record(out: Path, scenario: FleetScenario, world: FleetWorld,
                       trajectories: dict[str, np.ndarray], book: CoverageBook,
                       completed: bool, makespan_s: float, contacts: dict | None = None
                       ) -> dict:
    """run.json, trajectories.csv and coverage.png of a fleet run; returns the metrics.
    ``contacts``: what the simulator says the bodies touched
    (``contact_record``), None when unknown."""
    out.mkdir(parents=True, exist_ok=True)
    metrics = fleet_metrics(world, trajectories, book, makespan_s)
    metrics["contacts"] = None if contacts is None else contacts["total"]
    write_run_json(
        out / "run.json", map_path=scenario.map, robot_radius_m=scenario.robot_radius_m,
        coverage_width_m=world.floor.robot.width_m,
        robots={r: {"start": list(scenario.start(r))} for r in scenario.robot_ids},
        params={"mode": "fleet", "rule": scenario.rule, "method": scenario.method,
                "speed": scenario.speed, "seed": scenario.seed,
                "sim": msgspec.to_builtins(scenario.sim),
                "lost": sorted(set(scenario.robot_ids) - book.alive)},
        metrics=metrics, completed=completed, contacts=contacts)
    write_trajectories(out / "trajectories.csv",
                       {r: t for r, t in trajectories.items() if len(t)})
    occ = world.floor.occ
    paths = []
    union = np.zeros(occ.shape, dtype=bool)
    cover = coverage_radius_px(world.floor.robot.width_m, occ.resolution_m)
    for traj in trajectories.values():
        if len(traj):
            rows, cols = occ.world_to_pixel(traj[:, 1], traj[:, 2])
            paths.append(np.column_stack([rows, cols]))
            union |= swept_mask(occ.shape, paths[-1], cover)
    save_picture(coverage_picture(occ, world.measured_floor, union, paths), out / "coverage.png")
    return metrics
