"""The run record every run leaves behind (format ``fleet-run/1``).

A run directory holds:

* ``run.json``: ``{"format": "fleet-run/1", "map": <yaml path>, "robot_radius_m": r,
  "coverage_width_m": w, "robots": {<id>: {"start": [x, y, theta]}}, "params": {...},
  "metrics": {..., "robots": {<id>: {...}}}, "completed": bool}``
* ``trajectories.csv``: header ``t,robot,x,y,theta``; map-frame metres and radians, sim
  seconds, sorted by time.
* ``coverage.png``: the swept floor and the paths over the map.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

RUN_FORMAT = "fleet-run/1"
TRAJECTORY_HEADER = "t,robot,x,y,theta"


def write_trajectories(path: Path, trajectories: dict[str, np.ndarray]) -> None:
    """Write (t, x, y, theta) arrays per robot id as one CSV sorted by time."""
    rows = []
    for robot_id, traj in trajectories.items():
        rows.append((traj, robot_id))
    with path.open("w") as fh:
        fh.write(TRAJECTORY_HEADER + "\n")
        if not rows:
            return
        t = np.concatenate([traj[:, 0] for traj, _ in rows])
        ids = np.concatenate([np.full(len(traj), k) for k, (traj, _) in enumerate(rows)])
        order = np.lexsort((ids, t))
        data = np.concatenate([traj for traj, _ in rows])[order]
        names = np.array([robot_id for _, robot_id in rows])[ids[order]]
        lines = [f"{r[0]:.3f},{n},{r[1]:.5f},{r[2]:.5f},{r[3]:.5f}"
                 for r, n in zip(data.tolist(), names.tolist(), strict=True)]
        fh.write("\n".join(lines))
        fh.write("\n")


def read_trajectories(path: Path) -> dict[str, np.ndarray]:
    """Read a trajectories.csv back into (t, x, y, theta) arrays per robot id."""
    with path.open() as fh:
        header = fh.readline().strip()
        if header != TRAJECTORY_HEADER:
            raise ValueError(f"{path}: expected header {TRAJECTORY_HEADER!r}, got {header!r}")
        per_robot: dict[str, list[list[float]]] = {}
        for line_no, line in enumerate(fh, start=2):
            parts = line.strip().split(",")
            if len(parts) != 5:
                raise ValueError(f"{path}:{line_no}: expected 5 fields, got {len(parts)}")
            t, robot, x, y, theta = parts
            per_robot.setdefault(robot, []).append([float(t), float(x), float(y), float(theta)])
    return {k: np.array(v) for k, v in per_robot.items()}


def write_run_json(path: Path, *, map_path: str, robot_radius_m: float, coverage_width_m: float,
                   robots: dict, params: dict, metrics: dict, completed: bool,
                   **extra) -> None:
    """run.json: the run's settings and figures (``extra``: more top-level entries)."""
    record = {
        "format": RUN_FORMAT,
        "map": map_path,
        "robot_radius_m": robot_radius_m,
        "coverage_width_m": coverage_width_m,
        "robots": robots,
        "params": params,
        "metrics": metrics,
        "completed": completed,
        **extra,
    }
    path.write_text(json.dumps(record, indent=2) + "\n")


JOURNAL_NAME = "journal.jsonl"  # the coordinator's journal (fleet.coordinator.journal)
# And <part>.log.  The journal is a run's file too: left out, a second `make demo`
# refused the first one's folder as holding other files.
RUN_FILES = ("run.json", "trajectories.csv", "coverage.png", "scenario.json",
             "recording.rrd", JOURNAL_NAME)


def prepare_run_dir(out: Path, force: bool = False) -> None:
    """Check that a run record can go to ``out`` before anything runs; ValueError if not.

    A directory that already holds a run is refused (its stale files would mix with the
    new ones) unless ``force``, which removes that run's files first; a directory that
    holds anything else is never touched."""
    import os

    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a directory")
    if out.is_dir():
        entries = list(out.iterdir())
        ours = [p for p in entries if p.name in RUN_FILES or p.suffix == ".log"]
        if len(ours) != len(entries) or (entries and not force):
            what = "a run record" if len(ours) == len(entries) else "other files"
            hint = "; pass --force to replace it" if what == "a run record" else ""
            raise ValueError(f"--out {out}: already holds {what}; choose a new --out{hint}")
        for p in ours:
            p.unlink()
        return
    parent = out.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"--out {out}: cannot create it in {parent} (not a writable folder)")
