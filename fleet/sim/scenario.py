"""Scenario settings for the simulator, read from plain dicts (YAML), validated.

    sim:
      dt_s: 0.05
      lidar: {beams: 180, fov_deg: 360, range_m: 8.0, noise_std_m: 0.01}
      odometry_noise: {speed_rel: 0.01, turn_rate_rps: 0.005}
      obstacles:
        - {radius_m: 0.2, waypoints: [[1.0, 2.0], [4.0, 2.0]], speed_mps: 0.3,
           appear_s: 10, loop: true}
      faults:
        - {robot: robot_2, at_s: 30, kind: die}     # or kind: stall
"""

from __future__ import annotations

import math
from typing import Any

from fleet.sim.lidar import LidarSpec
from fleet.sim.simulator import Fault, MovingObstacle, SimConfig


class ScenarioError(ValueError):
    """A scenario value that cannot be used; the message names the key."""


def _number(section: dict, key: str, where: str, default: float | None = None,
            positive: bool = False) -> float:
    if key not in section:
        if default is None:
            raise ScenarioError(f"{where}: missing '{key}'")
        return default
    value = section[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ScenarioError(f"{where}.{key} must be a number, got {value!r}")
    if positive and not value > 0:
        raise ScenarioError(f"{where}.{key} must be > 0, got {value!r}")
    if value < 0:
        raise ScenarioError(f"{where}.{key} must be >= 0, got {value!r}")
    return float(value)


def _mapping(value: Any, where: str) -> dict:
    if not isinstance(value, dict):
        raise ScenarioError(f"{where} must be a mapping, got {type(value).__name__}")
    return value


def sim_config_from_dict(sim: dict | None) -> SimConfig:
    """Build a SimConfig from the ``sim`` section of a scenario (None: defaults)."""
    if sim is None:
        return SimConfig()
    sim = _mapping(sim, "sim")
    lidar = None
    if sim.get("lidar") is not None:
        section = _mapping(sim["lidar"], "sim.lidar")
        beams = section.get("beams", 180)
        if isinstance(beams, bool) or not isinstance(beams, int) or beams < 1:
            raise ScenarioError(f"sim.lidar.beams must be a whole number >= 1, got {beams!r}")
        fov = _number(section, "fov_deg", "sim.lidar", 360.0, positive=True)
        if fov > 360:
            raise ScenarioError(f"sim.lidar.fov_deg must be at most 360, got {fov}")
        lidar = LidarSpec(beams, math.radians(fov),
                          _number(section, "range_m", "sim.lidar", 8.0, positive=True),
                          _number(section, "noise_std_m", "sim.lidar", 0.0))
    odom = _mapping(sim.get("odometry_noise", {}) or {}, "sim.odometry_noise")
    obstacles = []
    for i, item in enumerate(sim.get("obstacles", []) or []):
        where = f"sim.obstacles[{i}]"
        item = _mapping(item, where)
        points = item.get("waypoints")
        if (not isinstance(points, list) or not points
                or not all(isinstance(p, list | tuple) and len(p) == 2 for p in points)):
            raise ScenarioError(f"{where}.waypoints must be a list of [x, y] pairs")
        try:
            pts = tuple((float(p[0]), float(p[1])) for p in points)
        except (TypeError, ValueError):
            raise ScenarioError(f"{where}.waypoints must hold numbers") from None
        obstacles.append(MovingObstacle(
            _number(item, "radius_m", where, positive=True), pts,
            _number(item, "speed_mps", where, 0.0), _number(item, "appear_s", where, 0.0),
            bool(item.get("loop", False))))
    faults = []
    for i, item in enumerate(sim.get("faults", []) or []):
        where = f"sim.faults[{i}]"
        item = _mapping(item, where)
        if not isinstance(item.get("robot"), str):
            raise ScenarioError(f"{where}.robot must name a robot id")
        kind = item.get("kind", "die")
        if kind not in ("stall", "die"):
            raise ScenarioError(f"{where}.kind must be 'stall' or 'die', got {kind!r}")
        faults.append(Fault(item["robot"], _number(item, "at_s", where), kind))
    return SimConfig(
        dt_s=_number(sim, "dt_s", "sim", 0.05, positive=True),
        lidar=lidar,
        odometry_noise=(_number(odom, "speed_rel", "sim.odometry_noise", 0.0),
                        _number(odom, "turn_rate_rps", "sim.odometry_noise", 0.0)),
        obstacles=tuple(obstacles),
        faults=tuple(faults),
    )
