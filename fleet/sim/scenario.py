"""The simulator's configuration from the scenario's checked ``sim`` settings
(``fleet.core.fleet_scenario.SimSettings``: types and ranges are checked there)."""

from __future__ import annotations

import math

from fleet.core.fleet_scenario import SimSettings
from fleet.sim.lidar import LidarSpec
from fleet.sim.simulator import Fault, MovingObstacle, SimConfig


def sim_config(sim: SimSettings) -> SimConfig:
    """The SimConfig that ``sim`` describes."""
    lidar = None
    if sim.lidar is not None:
        lidar = LidarSpec(sim.lidar.beams, math.radians(sim.lidar.fov_deg), sim.lidar.range_m,
                          sim.lidar.noise_std_m)
    return SimConfig(
        dt_s=sim.dt_s,
        lidar=lidar,
        odometry_noise=(sim.odometry_noise.speed_rel, sim.odometry_noise.turn_rate_rps),
        obstacles=tuple(MovingObstacle(o.radius_m, tuple(o.waypoints), o.speed_mps,
                                       o.appear_s, o.loop) for o in sim.obstacles),
        faults=tuple(Fault(f.robot, f.at_s, f.kind) for f in sim.faults),
    )
