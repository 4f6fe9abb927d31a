"""The resolved scenario every fleet process reads: one JSON file, written by `fleet up`.

    {"fleet": "f1234", "map": "/abs/map.yaml", "robot_radius_m": 0.15,
     "coverage_width_m": 0.3, "robots": {"robot_1": {"start": [x, y, theta]}, ...},
     "speed": null, "seed": 0, "method": "geodesic", "rule": "zigzag",
     "max_sim_s": 36000, "sim": {...fleet.sim.scenario...}, "out": "/abs/run/dir"}

``speed`` null runs the simulator in lockstep as fast as possible, a number paces it
at that factor of real time.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

from fleet.core.footprint import RobotSpec


@dataclass
class FleetScenario:
    fleet: str
    map: str
    robots: dict[str, dict]
    robot_radius_m: float = 0.15
    coverage_width_m: float | None = None
    speed: float | None = None
    seed: int = 0
    method: str = "geodesic"
    rule: str = "zigzag"
    max_sim_s: float = 36_000.0
    sim: dict = field(default_factory=dict)
    out: str = "runs/fleet"

    @property
    def robot(self) -> RobotSpec:
        return RobotSpec(self.robot_radius_m, self.coverage_width_m)

    @property
    def robot_ids(self) -> list[str]:
        return sorted(self.robots)

    def start(self, robot: str) -> tuple[float, float, float]:
        x, y, theta = self.robots[robot]["start"]
        return float(x), float(y), float(theta)

    def save(self, path: Path) -> None:
        path.write_text(json.dumps(asdict(self), indent=2) + "\n")


def load_fleet_scenario(path: str | Path) -> FleetScenario:
    """Read a scenario JSON file; ValueError with a one-line reason on bad input."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: scenario file does not exist") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: scenario cannot be read ({exc})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: a scenario is a JSON object")
    try:
        scenario = FleetScenario(**data)
    except TypeError as exc:
        raise ValueError(f"{path}: {exc}") from None
    if not scenario.robots:
        raise ValueError(f"{path}: the scenario names no robots")
    for rid, spec in scenario.robots.items():
        start = spec.get("start") if isinstance(spec, dict) else None
        if not (isinstance(start, list) and len(start) == 3):
            raise ValueError(f"{path}: robot {rid} needs a start [x, y, theta]")
    return scenario
