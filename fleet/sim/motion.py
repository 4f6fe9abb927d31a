"""The simulator's hot loops as numba kernels: moving the robots and their proximity
readings, one call per tick for the whole fleet.

They compute exactly what ``fleet.sim.simulator`` describes (steps 3 and 4), with the
same operations in the same order as the per-robot Python they replace, so a run is the
same to the bit.  Bodies are flat arrays: the robots in id order, then the moving
obstacles present.  ``frame`` is (origin x [m], origin y [m], cos yaw, sin yaw,
resolution [m/px], image height [px]).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from fleet.core.geometry import segment_is_clear

HIT_NONE = -1
HIT_WALL = -2


@numba.njit(cache=True)
def _clip(value, low, high):
    return min(max(value, low), high)


@numba.njit(cache=True)
def _to_px(frame, x, y):
    dx = x - frame[0]
    dy = y - frame[1]
    u = frame[2] * dx + frame[3] * dy
    v = -frame[3] * dx + frame[2] * dy
    return frame[5] - v / frame[4], u / frame[4]


@numba.njit(cache=True)
def far_from_walls(wall_distance_px, frame, x, y, reach_m):
    """True when no wall lies within ``reach_m`` [m] of (x, y) (a conservative test on
    the distance transform of the padded map; False means: check exactly).  A point lies
    within sqrt(2)/2 px of its pixel's centre and a blocked square within sqrt(2)/2 px of
    its own: farther than reach + 1.5 px, nothing can touch."""
    ar, ac = _to_px(frame, x, y)
    i = math.floor(ar) + 1
    j = math.floor(ac) + 1
    h, w = wall_distance_px.shape
    return 0 <= i < h and 0 <= j < w and wall_distance_px[i, j] > reach_m / frame[4] + 1.5


@numba.njit(cache=True)
def wall_clear(blocked_padded, wall_distance_px, frame, ax, ay, bx, by, radius_m):
    """True when a disk of ``radius_m`` [m] moved from a to b [m] overlaps no wall."""
    if far_from_walls(wall_distance_px, frame, ax, ay, radius_m + math.hypot(bx - ax, by - ay)):
        return True
    ar, ac = _to_px(frame, ax, ay)
    br, bc = _to_px(frame, bx, by)
    return segment_is_clear(blocked_padded, ar, ac, br, bc, radius_m / frame[4])


@numba.njit(cache=True)
def _wall_clearance(blocked_padded, wall_distance_px, frame, ax, ay, low_m, high_m):
    """The largest radius in [low_m, high_m] [m] at which a disk at a is clear (by
    bisection, to 1e-7 m; ``low_m`` when even that overlaps)."""
    for _ in range(40):
        if high_m - low_m < 1e-7:
            break
        mid = 0.5 * (low_m + high_m)
        if wall_clear(blocked_padded, wall_distance_px, frame, ax, ay, ax, ay, mid):
            low_m = mid
        else:
            high_m = mid
    return low_m


@numba.njit(cache=True)
def _integrate_pose(x, y, theta, v, omega, dt):
    if abs(omega) < 1e-12:
        return x + v * dt * math.cos(theta), y + v * dt * math.sin(theta), theta
    theta_new = theta + omega * dt
    radius = v / omega
    return (x + radius * (math.sin(theta_new) - math.sin(theta)),
            y - radius * (math.cos(theta_new) - math.cos(theta)),
            theta_new)


@numba.njit(cache=True)
def move_robots(state, moving, commands, radius, limits, dt, obstacles, blocked_padded,
                wall_distance_px, frame, contact_gap_m, hit, driven):
    """Move every robot one ``dt`` [s], in id order, each against the others where they
    are at that moment of the step.  ``state`` (n, 5): x [m], y [m], theta [rad],
    v [m/s], omega [rad/s] of each robot, updated in place; ``commands`` (n, 2): the
    (v [m/s], omega [rad/s]) asked for.

    ``moving[i]``: robot i takes its command (False: dead or stalled, it stands still);
    ``limits`` (n, 4): max speed [m/s], turn rate [rad/s], acceleration [m/s^2],
    angular acceleration [rad/s^2]; ``obstacles`` (m, 3): x, y, radius [m].
    The velocity moves towards the command within the limits
    (``fleet.core.kinematics``), the motion follows the exact arc, checked as its chord
    inflated by the arc's sagitta; a motion that would overlap a wall or a body is
    stopped at contact with zero velocity.  Out: ``hit[i]`` HIT_NONE, HIT_WALL or the
    index of the body touched (robots first, then obstacles); ``driven[i]`` the
    (v, omega) actually driven over the step (for odometry)."""
    x, y, theta, v, omega = state[:, 0], state[:, 1], state[:, 2], state[:, 3], state[:, 4]
    n = len(state)
    for i in range(n):
        hit[i] = HIT_NONE
        if not moving[i]:
            v[i] = 0.0
            omega[i] = 0.0
            driven[i, 0] = 0.0
            driven[i, 1] = 0.0
            continue
        dv = limits[i, 2] * dt
        dw = limits[i, 3] * dt
        vi = _clip(_clip(commands[i, 0], v[i] - dv, v[i] + dv), -limits[i, 0], limits[i, 0])
        wi = _clip(_clip(commands[i, 1], omega[i] - dw, omega[i] + dw), -limits[i, 1], limits[i, 1])
        ax, ay = x[i], y[i]
        x1, y1, th1 = _integrate_pose(ax, ay, theta[i], vi, wi, dt)
        sagitta = abs(vi * dt) * min(abs(wi * dt), math.pi) / 8
        reach = radius[i] + sagitta + contact_gap_m
        step_m = math.hypot(x1 - ax, y1 - ay)
        near_wall = not far_from_walls(wall_distance_px, frame, ax, ay, reach + step_m)
        if near_wall and not wall_clear(blocked_padded, wall_distance_px, frame, ax, ay, ax, ay,
                                        reach):
            # Already this close (stopped at contact, then the arc margin): it may leave
            # or slide, but get no closer than it is.
            reach = _wall_clearance(blocked_padded, wall_distance_px, frame, ax, ay, radius[i],
                                    reach)
        stop = 1.0
        what = HIT_NONE
        if step_m > 0:
            if near_wall and not wall_clear(blocked_padded, wall_distance_px, frame, ax, ay,
                                            x1, y1, reach):
                lo, hi = 0.0, 1.0
                for _ in range(30):
                    mid = 0.5 * (lo + hi)
                    if wall_clear(blocked_padded, wall_distance_px, frame, ax, ay,
                                  ax + mid * (x1 - ax), ay + mid * (y1 - ay), reach):
                        lo = mid
                    else:
                        hi = mid
                stop, what = lo, HIT_WALL
            d0, d1 = x1 - ax, y1 - ay
            dd = d0 * d0 + d1 * d1
            for j in range(n + len(obstacles)):
                if j == i:
                    continue
                if j < n:
                    cx, cy, r_other = x[j], y[j], radius[j]
                else:
                    cx, cy, r_other = obstacles[j - n, 0], obstacles[j - n, 1], obstacles[j - n, 2]
                touch = reach + r_other
                rel0, rel1 = ax - cx, ay - cy
                bq = rel0 * d0 + rel1 * d1
                cq = rel0 * rel0 + rel1 * rel1 - touch * touch
                if bq >= 0:  # moving away from (or past) this body
                    continue
                disc = bq * bq - dd * cq
                if disc < 0:
                    continue
                t_hit = max((-bq - math.sqrt(disc)) / dd, 0.0)
                if t_hit < stop:
                    stop, what = t_hit, j
        if what != HIT_NONE:
            th = theta[i] + stop * (th1 - theta[i])
            x[i] = ax + stop * (x1 - ax)
            y[i] = ay + stop * (y1 - ay)
            v[i] = 0.0
            omega[i] = 0.0
            driven[i, 0] = stop * vi
            driven[i, 1] = stop * wi
        else:
            th = th1
            x[i], y[i] = x1, y1
            v[i], omega[i] = vi, wi
            driven[i, 0] = vi
            driven[i, 1] = wi
        theta[i] = math.atan2(math.sin(th), math.cos(th))
        hit[i] = what


@numba.njit(cache=True)
def sense_bodies(x, y, theta, n_robots, body_x, body_y, body_r, near_range_m, ahead_cos,
                 gaps, offsets, nearest):
    """Proximity readings of the first ``n_robots`` bodies (the robots) of every other
    body: ``gaps[k, j]`` the distance [m] from robot k's centre to body j's surface
    (inf for itself and beyond ``near_range_m``), ``offsets[k, j]`` (dx, dy) [m] to that
    surface point, ``nearest[k]`` the body its single reading shows: the nearest ahead
    (within acos(ahead_cos) of the heading) or else the nearest around, -1 for none."""
    for k in range(n_robots):
        best, best_j = near_range_m, -1
        best_ahead, ahead_j = near_range_m, -1
        hx, hy = math.cos(theta[k]), math.sin(theta[k])
        for j in range(len(body_x)):
            gaps[k, j] = np.inf
            if j == k:
                continue
            dx, dy = body_x[j] - x[k], body_y[j] - y[k]
            d = math.hypot(dx, dy)
            gap = d - body_r[j]
            if gap >= near_range_m:
                continue
            scale = max(gap, 0.0) / max(d, 1e-12)
            gaps[k, j] = gap
            offsets[k, j, 0] = dx * scale
            offsets[k, j, 1] = dy * scale
            if gap < best:
                best, best_j = gap, j
            if gap < best_ahead and (dx * hx + dy * hy) > ahead_cos * max(d, 1e-12):
                best_ahead, ahead_j = gap, j
        nearest[k] = ahead_j if ahead_j >= 0 else best_j
