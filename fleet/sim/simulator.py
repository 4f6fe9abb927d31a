"""The 2D kinematic simulator core: deterministic ``reset(seed)`` / ``step(commands)``.

Each step (fixed dt, default 50 ms) does, in this order:

1. faults that are due: a stalled robot ignores its commands and stands still, a dead
   one stops for good (its body stays where it died, an obstacle for the others);
2. scripted moving obstacles (people) advance along their waypoints, 2 cm clear of
   every robot; one with a robot in its way waits, and after 3 s walks round it
   (``fleet.sim.people``);
3. robots, in id order, turn their command into a velocity within their limits
   (``fleet.core.kinematics``) and move along the exact arc, checked as a chord inflated by
   the arc's sagitta.  A motion that would overlap a wall (pixel squares, outside the
   image included) or another body at its current place is stopped at contact: the
   robot stops there with zero velocity and a collision event is logged.  Bodies
   therefore never overlap and nothing passes through anything;
4. odometry (optionally noisy), proximity readings (the offset from the robot's centre
   to the nearest point of every other body within NEAR_RANGE_M, ``bodies``, as a
   range sensor sees them; ``nearest``: the nearest of them ahead, within +-60 degrees
   of the heading, or else the nearest around) and lidar scans (``fleet.sim.lidar``)
   are taken.  Ahead first: a body
   beside the robot must not hide one it is driving into (two people crossing the
   bundled map walked into a robot 26 times when the reading was the nearest alone).

All randomness comes from the generator made in ``reset(seed)``: the same seed, starts
and commands give the same states at every step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from fleet.core.choices import FaultKind
from fleet.core.footprint import blocked_with_border
from fleet.core.kinematics import DriveLimits, integrate_pose
from fleet.core.maps import OccupancyMap
from fleet.core.robot_base import AHEAD_RAD
from fleet.sim.lidar import LidarSpec, scan
from fleet.sim.motion import HIT_NONE, HIT_WALL, move_robots, sense_bodies, wall_clear
from fleet.sim.people import PERSONAL_GAP_M, Walker, WalkerWay, touching, walk

CONTACT_GAP_M = 1e-4  # a stopped robot keeps this much air to what it touched
NEAR_RANGE_M = 1.0  # robots sense the nearest other body within this range (proximity)


@dataclass(frozen=True)
class SimRobot:
    """A simulated robot: disk of ``radius_m`` [m] with drive limits."""

    radius_m: float = 0.15
    limits: DriveLimits = field(default_factory=DriveLimits)


@dataclass(frozen=True)
class MovingObstacle:
    """A disc (a person) that appears at ``appear_s`` [s] and walks along ``waypoints``
    [m] at ``speed_mps`` [m/s], back to the start when ``loop``, round robots in its way
    (``fleet.sim.people``); one waypoint: it just appears."""

    radius_m: float
    waypoints: tuple[tuple[float, float], ...]
    speed_mps: float = 0.0
    appear_s: float = 0.0
    loop: bool = False


@dataclass(frozen=True)
class Fault:
    """At ``at_s`` [s] robot ``robot`` stalls (stands still) or dies (stops for good)."""

    robot: str
    at_s: float
    kind: FaultKind = FaultKind.DIE

    def __post_init__(self) -> None:
        if self.kind not in tuple(FaultKind):
            kinds = ", ".join(FaultKind)
            raise ValueError(f"fault kind must be one of {kinds}, got {self.kind!r}")


@dataclass(frozen=True)
class SimConfig:
    """Simulator settings.

    Attributes:
        dt_s: fixed step [s].
        lidar: lidar of every robot, or None for no scans.
        odometry_noise: (relative speed noise, turn-rate noise [rad/s]) std devs.
        obstacles: scripted moving obstacles.
        faults: scripted robot faults.
    """

    dt_s: float = 0.05
    lidar: LidarSpec | None = None
    odometry_noise: tuple[float, float] = (0.0, 0.0)
    obstacles: tuple[MovingObstacle, ...] = ()
    faults: tuple[Fault, ...] = ()


@dataclass
class RobotState:
    """What the simulator knows of one robot after a step (map frame, SI units)."""

    robot: str
    t: float
    x: float
    y: float
    theta: float
    v: float = 0.0
    omega: float = 0.0
    alive: bool = True
    stalled: bool = False
    collisions: int = 0
    odom: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scan: np.ndarray | None = None
    nearest: tuple[float, float] | None = None  # (dx, dy) [m] to the nearest body surface
    bodies: tuple[tuple[float, float], ...] = ()  # (dx, dy) [m] to every body in range
    backing: bool = False  # its last command that moved it was backwards


@dataclass(frozen=True)
class Collision:
    t: float
    robot: str
    with_what: str  # "wall", a robot id or "obstacle <n>"


class Simulator:
    """Deterministic kinematic world of circular robots on an occupancy map."""

    def __init__(self, occ: OccupancyMap, robots: dict[str, SimRobot],
                 config: SimConfig | None = None) -> None:
        self.occ = occ
        self.robots = dict(sorted(robots.items()))
        self.config = config if config is not None else SimConfig()
        self.blocked_padded = blocked_with_border(occ.free)
        # Distance [px] from each (padded) pixel centre to the nearest blocked one: a
        # motion far from every wall needs no exact check (see fleet.sim.motion.far_from_walls).
        self._wall_distance_px = ndimage.distance_transform_edt(~self.blocked_padded)
        ox, oy, yaw = occ.origin
        self._frame = np.array([ox, oy, math.cos(yaw), math.sin(yaw), occ.resolution_m,
                                occ.shape[0]], dtype=float)
        for fault in self.config.faults:
            if fault.robot not in self.robots:
                raise ValueError(f"fault names unknown robot {fault.robot!r}")
        self.states: dict[str, RobotState] = {}
        self.collisions: list[Collision] = []
        self.t = 0.0
        self._rng = np.random.default_rng(0)
        self._walkers = [Walker() for _ in self.config.obstacles]
        self._obstacles_now: list[tuple[str, float, float, float]] = []  # this step's
        self._radius = {rid: spec.radius_m for rid, spec in self.robots.items()}
        self._radii = np.array([spec.radius_m for spec in self.robots.values()])
        self._limits = np.array([(s.limits.max_speed_mps, s.limits.max_turn_rate_rps,
                                  s.limits.max_accel_mps2, s.limits.max_angular_accel_rps2)
                                 for s in self.robots.values()], dtype=float).reshape(-1, 4)
        self._ways = []
        for ob in self.config.obstacles:
            pts = np.asarray(ob.waypoints, dtype=float).reshape(-1, 2)
            if ob.loop and len(pts) > 1:
                pts = np.vstack([pts, pts[:1]])
            if len(pts) == 1:
                pts = np.vstack([pts, pts])
            cum = np.r_[0.0, np.cumsum(np.hypot(*np.diff(pts, axis=0).T))]
            self._ways.append(WalkerWay(pts, cum, ob.loop))

    # -- geometry ---------------------------------------------------------------------
    def pose_is_free(self, x: float, y: float, radius_m: float) -> bool:
        """True when a disk at (x, y) overlaps no wall."""
        return bool(wall_clear(self.blocked_padded, self._wall_distance_px, self._frame,
                               x, y, x, y, radius_m))

    def obstacle_positions(self) -> list[tuple[int, np.ndarray, float]]:
        """(index, centre [m], radius [m]) of the moving obstacles present now."""
        return [(i, walker.xy.copy(), ob.radius_m)
                for i, (walker, ob) in enumerate(zip(self._walkers, self.config.obstacles,
                                                     strict=True))
                if walker.xy is not None]

    def _bodies_except(self, robot_id: str) -> list[tuple[str, float, float, float]]:
        """(name, x [m], y [m], radius [m]) of every other body present now: the robots
        where they are at this moment of the step, then the obstacles."""
        bodies = [(rid, st.x, st.y, self._radius[rid])
                  for rid, st in self.states.items() if rid != robot_id]
        return bodies + self._obstacles_now

    # -- API --------------------------------------------------------------------------
    def reset(self, seed: int, starts: dict[str, tuple[float, float, float]]
              ) -> dict[str, RobotState]:
        """Place every robot at its start pose (x, y, theta) and restart the clock."""
        if set(starts) != set(self.robots):
            raise ValueError(f"starts must name exactly the robots {sorted(self.robots)}")
        self._rng = np.random.default_rng(seed)
        self.t = 0.0
        self.collisions = []
        self._walkers = [Walker() for _ in self.config.obstacles]
        self.states = {}
        for rid in self.robots:
            x, y, theta = (float(v) for v in starts[rid])
            radius = self.robots[rid].radius_m
            if not self.pose_is_free(x, y, radius):
                raise ValueError(f"start of {rid} at ({x:.3f}, {y:.3f}) m overlaps a wall")
            for other, st in self.states.items():
                gap = math.hypot(st.x - x, st.y - y) - radius - self.robots[other].radius_m
                if gap < 0:
                    raise ValueError(f"starts of {rid} and {other} overlap")
            self.states[rid] = RobotState(rid, 0.0, x, y, theta, odom=(x, y, theta))
        self._update_obstacles(0.0)
        self._sense()
        return self.snapshot()

    def snapshot(self) -> dict[str, RobotState]:
        """A copy of the current states."""
        return {rid: RobotState(**vars(st)) for rid, st in self.states.items()}

    def step(self, commands: dict[str, tuple[float, float]]) -> dict[str, RobotState]:
        """Advance one dt with (v [m/s], omega [rad/s]) per robot (missing: stop); a copy
        of the new states."""
        self.advance(commands)
        return self.snapshot()

    def advance(self, commands: dict[str, tuple[float, float]]) -> None:
        """``step`` without the copy: read the new states from ``states`` (they change
        with the next step)."""
        dt = self.config.dt_s
        t_next = self.t + dt
        for fault in self.config.faults:
            st = self.states[fault.robot]
            if fault.at_s <= t_next and st.alive:
                if fault.kind == FaultKind.DIE:
                    st.alive = False
                else:
                    st.stalled = True
        self._update_obstacles(dt)
        for rid, (v, _) in commands.items():
            if v != 0 and rid in self.states:
                self.states[rid].backing = v < 0
        self._move_all(commands, dt, t_next)
        self.t = t_next
        for st in self.states.values():
            st.t = t_next
        self._sense()

    # -- internals --------------------------------------------------------------------
    def _move_all(self, commands: dict[str, tuple[float, float]], dt: float,
                  t_next: float) -> None:
        """(3) Every robot in id order, by the kernel ``fleet.sim.motion.move_robots``."""
        states = list(self.states.values())
        n = len(states)
        state = np.array([(st.x, st.y, st.theta, st.v, st.omega) for st in states],
                         dtype=float).reshape(n, 5)
        moving = np.array([st.alive and not st.stalled for st in states], dtype=bool)
        asked = [commands.get(st.robot, (0.0, 0.0)) for st in states]
        asked = [(vc, wc) if math.isfinite(vc) and math.isfinite(wc) else (0.0, 0.0)
                 for vc, wc in asked]
        obstacles = np.array([(cx, cy, r) for _, cx, cy, r in self._obstacles_now],
                             dtype=float).reshape(-1, 3)
        hit = np.empty(n, dtype=np.int64)
        driven = np.empty((n, 2))
        move_robots(state, moving, np.array(asked, dtype=float).reshape(n, 2), self._radii,
                    self._limits, dt, obstacles, self.blocked_padded, self._wall_distance_px,
                    self._frame, CONTACT_GAP_M, hit, driven)
        sv, sw = self.config.odometry_noise
        for st, row, go, what, (vd, wd) in zip(states, state.tolist(), moving.tolist(),
                                             hit.tolist(), driven.tolist(), strict=True):
            st.x, st.y, st.theta, st.v, st.omega = row
            if not go:
                continue
            if what != HIT_NONE:
                st.collisions += 1
                self.collisions.append(Collision(t_next, st.robot, (
                    "wall" if what == HIT_WALL else states[what].robot if what < n
                    else self._obstacles_now[what - n][0])))
            vo = vd * (1.0 + sv * self._rng.standard_normal()) if sv > 0 else vd
            wo = wd + sw * self._rng.standard_normal() if sw > 0 else wd
            st.odom = integrate_pose(*st.odom, vo, wo, dt)

    def _update_obstacles(self, dt: float) -> None:
        robots = np.array([(st.x, st.y, self._radius[rid]) for rid, st in self.states.items()],
                          dtype=float).reshape(-1, 3)
        for walker, way, ob in zip(self._walkers, self._ways, self.config.obstacles,
                                   strict=True):
            if walker.xy is None:
                start = way.point(0.0)
                if self.t + dt >= ob.appear_s and \
                        touching(start, ob.radius_m, robots, PERSONAL_GAP_M) < 0:
                    walker.xy = start  # not onto a robot: it appears once that has left
                continue
            walk(walker, way, ob.radius_m, ob.speed_mps, robots, dt, self.pose_is_free)
        self._obstacles_now = [(f"obstacle {i}", float(c[0]), float(c[1]), r)
                               for i, c, r in self.obstacle_positions()]

    def _sense(self) -> None:
        """(4) Proximity readings by the kernel ``fleet.sim.motion.sense_bodies``."""
        states = list(self.states.values())
        n = len(states)
        # A robot backing up reads what is behind it first: the way it moves, also
        # while it stands held on the way.
        bodies = [(st.x, st.y, self._radius[st.robot], st.theta + (math.pi if st.backing else 0.0))
                  for st in states]
        bodies += [(cx, cy, r, 0.0) for _, cx, cy, r in self._obstacles_now]
        xyr = np.array(bodies, dtype=float).reshape(-1, 4)
        gaps = np.empty((n, len(xyr)))
        offsets = np.zeros((n, len(xyr), 2))
        nearest = np.empty(n, dtype=np.int64)
        sense_bodies(xyr[:, 0], xyr[:, 1], xyr[:, 3], n, xyr[:, 0], xyr[:, 1], xyr[:, 2],
                     NEAR_RANGE_M, math.cos(AHEAD_RAD), gaps, offsets, nearest)
        inf = math.inf
        for st, g, o, j in zip(states, gaps.tolist(), offsets.tolist(), nearest.tolist(),
                                  strict=True):
            found = sorted((gap, tuple(o[k])) for k, gap in enumerate(g) if gap < inf)
            st.bodies = tuple(b for _, b in found)
            st.nearest = tuple(o[j]) if j >= 0 else None
        spec = self.config.lidar
        if spec is None:
            return
        for rid, st in self.states.items():
            if not st.alive:
                st.scan = None
                continue
            bodies = self._bodies_except(rid)
            centres = np.array([(cx, cy) for _, cx, cy, _ in bodies]).reshape(-1, 2)
            radii = np.array([r for _, _, _, r in bodies])
            st.scan = scan(self.occ, self.blocked_padded, (st.x, st.y, st.theta), spec,
                           centres, radii, self._rng)
