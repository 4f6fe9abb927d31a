"""Differential-drive (unicycle) kinematics with speed and acceleration limits.

State: pose (x [m], y [m], theta [rad]) in the map frame and the current velocity
(v [m/s], omega [rad/s]).  A command (v*, omega*) is held for one step dt; the velocity
moves towards it by at most the acceleration limits and stays inside the speed limits,
then stays constant over the step, so the motion is integrated exactly:

    omega != 0:  x' = x + v/omega (sin(theta + omega dt) - sin theta)
                 y' = y - v/omega (cos(theta + omega dt) - cos theta)
    omega == 0:  x' = x + v dt cos theta,  y' = y + v dt sin theta
                 theta' = theta + omega dt
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class DriveLimits:
    """Limits of a differential-drive robot.

    Attributes:
        max_speed_mps: |v| limit [m/s].
        max_turn_rate_rps: |omega| limit [rad/s].
        max_accel_mps2: |dv/dt| limit [m/s^2].
        max_angular_accel_rps2: |domega/dt| limit [rad/s^2].
    """

    max_speed_mps: float = 0.3
    max_turn_rate_rps: float = 1.5
    max_accel_mps2: float = 0.5
    max_angular_accel_rps2: float = 3.0

    def __post_init__(self) -> None:
        for name in ("max_speed_mps", "max_turn_rate_rps", "max_accel_mps2",
                     "max_angular_accel_rps2"):
            if not getattr(self, name) > 0:
                raise ValueError(f"drive limit {name} must be > 0, got {getattr(self, name)}")


def _clip(value: float, low: float, high: float) -> float:
    return min(max(value, low), high)


def limited_velocity(v: float, omega: float, v_cmd: float, omega_cmd: float,
                     limits: DriveLimits, dt: float) -> tuple[float, float]:
    """The velocity held over the next step: towards the command within all limits."""
    dv = limits.max_accel_mps2 * dt
    dw = limits.max_angular_accel_rps2 * dt
    v_new = _clip(_clip(v_cmd, v - dv, v + dv), -limits.max_speed_mps, limits.max_speed_mps)
    w_new = _clip(_clip(omega_cmd, omega - dw, omega + dw), -limits.max_turn_rate_rps,
                  limits.max_turn_rate_rps)
    return v_new, w_new


def integrate_pose(x: float, y: float, theta: float, v: float, omega: float,
                   dt: float) -> tuple[float, float, float]:
    """Exact pose after moving with constant (v, omega) for dt (see module docstring)."""
    if abs(omega) < 1e-12:
        return x + v * dt * math.cos(theta), y + v * dt * math.sin(theta), theta
    theta_new = theta + omega * dt
    radius = v / omega
    return (x + radius * (math.sin(theta_new) - math.sin(theta)),
            y - radius * (math.cos(theta_new) - math.cos(theta)),
            theta_new)


def wrap_angle(angle: float) -> float:
    """Angle in [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi
