"""An offline plan's path driven by a simulated robot (a benchmark tool: what the fleet's
robot base takes on a plan, against the plan's own timing).

The plan's polyline [m] goes to one robot base (``fleet.core.robot_base``: the
point-and-go controller `fleet up` robots use) in the kinematic simulator
(``fleet.sim.simulator``: the same speed, acceleration and turn-rate limits), and the
rows of every 50 ms tick are the trajectory.  So the plan's makespan is what a robot
would take: braking before each turn, turning in place with a trapezoid rate profile,
accelerating out of it (the old timing, constant speed and turn rate, made the bundled
map's plan 2,979 s).

A robot that touches a wall (a waypoint is reached within 2 cm, the path was planned
1 cm clear) or makes no progress drives on to the next waypoints; ``DrivenPlan``
counts such incidents.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fleet.core.maps import OccupancyMap
from fleet.core.robot_base import BaseParams, EventKind, RobotBase
from fleet.sim.simulator import SimConfig, SimRobot, Simulator

MAX_TICKS = 2_000_000  # 27.8 h of sim time: a plan that does not end by then is cut


@dataclass(frozen=True)
class DrivenPlan:
    """The trajectory (K, 4) of rows (t [s], x [m], y [m], theta [rad]), the contacts
    with walls, and the incidents (bumped or stuck: the robot drove on)."""

    trajectory: np.ndarray
    contacts: int
    incidents: int


def drive_plan(occ: OccupancyMap, points_xy: np.ndarray, radius_m: float,
               robot: SimRobot | None = None, flow: np.ndarray | None = None) -> DrivenPlan:
    """Drive ``points_xy`` (N, 2) [m] from its first point, facing its first segment;
    ``flow`` (a bool per point) marks the turns to drive through."""
    pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    keep = np.r_[True, np.hypot(*np.diff(pts, axis=0).T) > 1e-9]
    pts = pts[keep]
    marks = np.zeros(len(pts), bool) if flow is None else np.asarray(flow, bool)[keep]

    def flows(first: int) -> tuple[int, ...]:
        return tuple(int(k) for k in np.nonzero(marks[first:])[0])

    if len(pts) < 2:
        return DrivenPlan(np.array([[0.0, pts[0, 0], pts[0, 1], 0.0]]), 0, 0)
    spec = robot or SimRobot(radius_m)
    sim = Simulator(occ, {"robot": spec}, SimConfig())
    d = pts[1] - pts[0]
    st = sim.reset(0, {"robot": (pts[0, 0], pts[0, 1], math.atan2(d[1], d[0]))})["robot"]
    base = RobotBase(BaseParams(radius_m=spec.radius_m))
    first = 1  # the absolute index of the current route's first waypoint
    base.follow(1, pts[first:], 0, flow=flows(first))
    rows = [(st.t, st.x, st.y, st.theta)]
    incidents, last_incident = 0, -1
    for tick in range(MAX_TICKS):
        heading_to = first + (base.follower.index if base.follower is not None else 0)
        command, kind = base.control(tick, st.x, st.y, st.theta, st.v, st.omega,
                                     st.collisions, None)
        if kind == EventKind.DONE:
            break
        if kind is not None:  # bumped or stuck: on to the waypoint it was heading for,
            incidents += 1  # or past it if it failed there before
            first = heading_to + 1 if heading_to == last_incident else heading_to
            last_incident = heading_to
            if first >= len(pts):
                break
            base.follow(1, pts[first:], tick, flow=flows(first))
            command, _ = base.control(tick, st.x, st.y, st.theta, st.v, st.omega,
                                      st.collisions, None)
        st = sim.step({"robot": command})["robot"]
        rows.append((st.t, st.x, st.y, st.theta))
    return DrivenPlan(np.array(rows), len(sim.collisions), incidents)
