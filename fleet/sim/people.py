"""Scripted people (the simulator's moving obstacles): where each one walks next.

A person walks its waypoints at its speed and keeps PERSONAL_GAP_M clear of every
robot: a step that would come closer is not taken (nor one that brings it nearer a
robot that has come closer), and the person waits.  After PATIENCE_S it walks round
that robot instead, ROUND_GAP_M clear of it, to the first point of its way beyond it,
and walks on from there.  People who only ever waited, and walked up to within 0.1 mm
of a robot, stood for good beside a robot that waited for the floor they stood on (two
robots and two people on the bundled map: the run stalled), pinned a robot by a wall
for 740 s, and stood touching a robot as it turned.  People pass through walls and
each other (their ways are drawn through open floor); round a robot they keep out of
walls where one side allows it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

PERSONAL_GAP_M = 0.02  # a person keeps this much air to a robot [m]
PATIENCE_S = 3.0  # a person waits this long for a robot in its way, then walks round it [s]
ROUND_GAP_M = 0.08  # ... keeping this much air to it [m]
REJOIN_AHEAD_M = 3.0  # ... to its way on, within this far beyond its place on it [m]
REJOIN_STEP_M = 0.05  # the way on is searched at this spacing [m]


@dataclass(frozen=True)
class WalkerWay:
    """A person's way: its waypoints [m] (N, 2), their cumulative length [m], looped?"""

    points: np.ndarray
    cumulative: np.ndarray
    loop: bool

    @property
    def length_m(self) -> float:
        return float(self.cumulative[-1])

    def along(self, s: float) -> float:
        """Path length ``s`` [m] wrapped (a loop) or held (the end) onto the way."""
        if self.loop and self.length_m > 0:
            return s % self.length_m
        return min(s, self.length_m)

    def point(self, s: float) -> np.ndarray:
        pts, cum = self.points, self.cumulative
        k = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(pts) - 2))
        seg = cum[k + 1] - cum[k]
        frac = 0.0 if seg <= 0 else (s - cum[k]) / seg
        return pts[k] + min(max(frac, 0.0), 1.0) * (pts[k + 1] - pts[k])


@dataclass
class Walker:
    """Where a person is: ``s`` [m] along its way (where it last was on it), ``xy`` [m]
    (None: not there yet), how long it has waited [s], and, walking round a robot, the
    path length where it rejoins its way."""

    s: float = 0.0
    xy: np.ndarray | None = None
    waited_s: float = 0.0
    rejoin_s: float | None = None
    side: float = 0.0  # walking round a robot: +1 anticlockwise, -1 clockwise; 0: not yet


def _gaps(xy: np.ndarray, radius_m: float, robots: np.ndarray) -> np.ndarray:
    """The air [m] between a disk of ``radius_m`` at ``xy`` and each robot (x, y, r)."""
    return np.hypot(robots[:, 0] - xy[0], robots[:, 1] - xy[1]) - robots[:, 2] - radius_m


def touching(xy: np.ndarray, radius_m: float, robots: np.ndarray, gap_m: float) -> int:
    """Index of the nearest robot (rows x, y, radius [m]) within ``gap_m`` of a disk of
    ``radius_m`` at ``xy``, or -1."""
    if not len(robots):
        return -1
    gaps = _gaps(xy, radius_m, robots)
    k = int(np.argmin(gaps))
    return k if gaps[k] < gap_m else -1


def keeps_clear(xy: np.ndarray, q: np.ndarray, radius_m: float, robots: np.ndarray) -> bool:
    """A step from ``xy`` to ``q`` keeps PERSONAL_GAP_M to every robot, or, to one that
    has come closer, does not bring the person nearer it."""
    if not len(robots):
        return True
    now = np.minimum(_gaps(xy, radius_m, robots), PERSONAL_GAP_M)
    return bool((_gaps(q, radius_m, robots) >= now - 1e-9).all())


def walk(walker: Walker, way: WalkerWay, radius_m: float, speed_mps: float,
         robots: np.ndarray, dt_s: float, free: Callable[[float, float, float], bool]
         ) -> None:
    """One step of ``dt_s`` for a person that is there (``walker.xy`` set), robots at
    rows (x, y, radius) [m]; ``free(x, y, r)``: a disk there overlaps no wall."""
    step = speed_mps * dt_s
    if walker.xy is None or step <= 0:
        return
    if walker.rejoin_s is None:
        s_new = way.along(walker.s + step)
        q = way.point(s_new)
        if keeps_clear(walker.xy, q, radius_m, robots):
            walker.s, walker.xy, walker.waited_s = s_new, q, 0.0
            return
        walker.waited_s += dt_s
        if walker.waited_s < PATIENCE_S:
            return
        walker.rejoin_s = _rejoin(walker.s, way, radius_m, robots)
        if walker.rejoin_s is None:
            return  # its way is blocked as far as it looks: wait on
    goal = way.point(walker.rejoin_s)
    if touching(goal, radius_m, robots, ROUND_GAP_M) >= 0:  # a robot moved onto it
        walker.rejoin_s = _rejoin(walker.s, way, radius_m, robots)
        if walker.rejoin_s is None:
            return
        goal = way.point(walker.rejoin_s)
    to_goal = goal - walker.xy
    gap = float(np.hypot(*to_goal))
    arrives = gap <= step
    q = goal if arrives else walker.xy + to_goal / gap * step
    k = touching(q, radius_m, robots, ROUND_GAP_M)
    if k >= 0:
        arrives = False
        q, walker.side = _round(walker.xy, goal, robots[k], radius_m, step, walker.side,
                                free)
    if not keeps_clear(walker.xy, q, radius_m, robots):
        walker.waited_s += dt_s  # boxed in: wait
        return
    walker.xy = q
    if arrives:
        walker.s, walker.rejoin_s, walker.waited_s = walker.rejoin_s, None, 0.0
        walker.side = 0.0


def _rejoin(s: float, way: WalkerWay, radius_m: float, robots: np.ndarray) -> float | None:
    """The first path length beyond ``s`` (within REJOIN_AHEAD_M) where the way is clear
    of every robot by ROUND_GAP_M, or None."""
    ahead = np.arange(REJOIN_STEP_M, REJOIN_AHEAD_M + 1e-9, REJOIN_STEP_M)
    for d in ahead:
        s_on = way.along(s + float(d))
        if touching(way.point(s_on), radius_m, robots, ROUND_GAP_M) < 0:
            return s_on
        if not way.loop and s_on >= way.length_m:
            return None
    return None


def _round(xy: np.ndarray, goal: np.ndarray, robot: np.ndarray, radius_m: float,
           step: float, side: float, free: Callable[[float, float, float], bool]
           ) -> tuple[np.ndarray, float]:
    """A step of about ``step`` [m] round ``robot`` (x, y, radius) from ``xy``, easing out
    to ROUND_GAP_M from it, and its side (+1 anticlockwise, -1 clockwise): ``side`` if
    set (a person that changed sides midway would step back and forth), else the side
    that keeps the person out of walls, the one nearer ``goal`` if both or neither do."""
    centre = robot[:2]
    out = xy - centre
    d = max(float(np.hypot(*out)), 1e-9)
    reach = min(max(robot[2] + radius_m + ROUND_GAP_M, d), d + step / 2)
    steps = []
    for sign in ((side,) if side else (1.0, -1.0)):
        a = math.atan2(out[1], out[0]) + sign * step / d
        q = centre + reach * np.array([math.cos(a), math.sin(a)])
        steps.append((not free(float(q[0]), float(q[1]), radius_m),
                      float(np.hypot(*(goal - q))), sign, q))
    _, _, sign, q = min(steps, key=lambda st: (st[0], st[1]))
    return q, sign
