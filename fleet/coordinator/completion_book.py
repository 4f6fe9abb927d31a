"""The coordinator's floor-completion points: which robot visits which, and which are done.

Once every cell is covered, the floor the robots' paths missed is handed out as visit
points: first the pieces of the edge pass (``fleet.core.edge_pass``: the boundary rings
of the free space, where they sweep missed floor) as runs of points a robot drives one
after the other, then lone points for what the pieces leave (``fleet.core.completion``).
A static split cannot know what each tour will cost (dense points near one robot,
scattered ones far from another), so the book is re-shared like the cells: when a robot
has run out of points while others still hold some, the points nobody has reached yet
are split again among the robots where they stand.  A point is reached when a robot
centre passed within ``REACH_M`` of it (the controller stops within 2 cm of a waypoint).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from decomposition import DecompositionError, decompose
from fleet.coordinator.coverage_book import distinct_cells
from fleet.core.completion import (
    NO_WAY_IN,
    REACH_M,
    choose_visit_points,
    completion_candidates,
)
from fleet.core.edge_pass import needed_pieces, ways_in
from fleet.core.fine_coverage import missed_pixels
from fleet.core.fleet_world import BODY_GUARD_M, FleetWorld
from fleet.core.footprint import coverage_radius_px
from fleet.core.metrics import sweep_into

# Floor completion after the sweep costs a stop and two turns per point: hand out only
# points that sweep at least this share of a cell.
FLEET_MIN_GAIN_CELLS = 0.1
MIN_RESHARE_POINTS = 3  # fewer points left with the busy robots: not worth a re-share
# Robots that may give a point up before it counts as done: one that waited for a peer
# parked by it, or found no route from where it stood, hands it to another (the peer
# itself, often), and a second give-up ends it, so that no point goes round for good.
GIVE_UPS = 2
# Edge-pass pieces closer than this along a ring are driven as one [m]: a transit off
# the wall and back, with its stops and turns, costs more than driving on along the
# ring (2 m against 1 m: makespans -7.8..+2.3 %, faster on 10 of 13 shared maps).
EDGE_JOIN_M = 2.0
COLUMNS = 6  # x [m], y [m], origin row, origin col [lattice px], edge run (-1: none), place
# An edge-pass leg longer than this is swept only when it is driven, not when its two
# ends are passed on other ways: points this far apart along it must be passed too [m].
LEG_CHECK_M = 0.2


@dataclass
class CompletionBook:
    """Visit points (x [m], y [m], origin row, origin col [lattice px], edge run, place
    along it; rows of 4 are lone points) and their owners."""

    robots: list[str]
    points: np.ndarray
    owner: np.ndarray  # index into robots per point
    done: np.ndarray = field(init=False)
    given_up: np.ndarray = field(init=False)  # (points, robots): who gave each point up
    revision: int = 0

    def __post_init__(self) -> None:
        self.points = as_visit_rows(self.points)
        self.owner = np.asarray(self.owner, dtype=np.int64).reshape(-1)
        self.done = np.zeros(len(self.points), dtype=bool)  # reached, or given up
        self.given_up = np.zeros((len(self.points), len(self.robots)), dtype=bool)
        self.reached = np.zeros(len(self.points), dtype=bool)
        self.checks, self.check_leg = leg_checks(self.points)
        self.check_passed = np.zeros(len(self.checks), dtype=bool)
        self._lead_in()

    def _lead_in(self) -> None:
        """Where a split gives an edge-pass run's consecutive places to two robots, the
        one whose block comes later along the run is led in from the other's last point
        (a copy of it joins its points).  A robot drives the legs between its own points
        only, so the leg across the split was left undriven (turtlebot3_world: a 2 m
        leg along a wall, between the points of two robots, 0.09 m^2 missed).  Points
        reached or given up lead nothing in: a robot that gave a point up would be
        handed it again."""
        todo = np.nonzero(~self.done & (self.points[:, 4] >= 0))[0]
        if not todo.size:
            return
        at = {(int(self.points[i, 4]), int(self.points[i, 5])): i
              for i in range(len(self.points))}
        # Points without a way in go with the point before them along the run (a robot
        # reaches them only by driving on from there).
        for i in sorted(todo, key=lambda i: (self.points[i, 4], self.points[i, 5])):
            if self.points[i, 2] == NO_WAY_IN:
                j = at.get((int(self.points[i, 4]), int(self.points[i, 5]) - 1))
                if j is not None and not self.done[j]:
                    self.owner[i] = self.owner[j]
        held: set[tuple[int, int, int]] = set()
        for i in todo:
            key = (int(self.points[i, 4]), int(self.points[i, 5]), int(self.owner[i]))
            if key in held:  # a copy and its original re-shared to one robot
                self.done[i] = True
            held.add(key)
        todo = todo[~self.done[todo]]
        copies, owners = [], []
        for i in todo:
            run, place, owner = int(self.points[i, 4]), int(self.points[i, 5]), int(self.owner[i])
            j = at.get((run, place - 1))
            if j is None or self.done[j] or (run, place - 1, owner) in held:
                continue
            held.add((run, place - 1, owner))
            copies.append(j)
            owners.append(owner)
        if copies:
            self.points = np.concatenate([self.points, self.points[copies]])
            self.owner = np.concatenate([self.owner, np.array(owners, dtype=np.int64)])
            self.done = np.concatenate([self.done, np.zeros(len(copies), dtype=bool)])
            self.given_up = np.concatenate([self.given_up, self.given_up[copies]])
            self.reached = np.concatenate([self.reached, np.zeros(len(copies), dtype=bool)])

    def points_of(self, robot: str) -> np.ndarray:
        """The points ``robot`` has still to visit, (n, COLUMNS)."""
        return self.points[(self.owner == self.robots.index(robot)) & ~self.done]

    def pending(self, robot: str) -> int:
        return int(((self.owner == self.robots.index(robot)) & ~self.done).sum())

    def passed(self, xy: np.ndarray) -> None:
        """Robot centres [m] (n, 2) seen by the simulator: the points they reach are done,
        an edge-pass point once the long legs into and out of it have been driven too
        (their checks passed: ``leg_checks``).  A point was counted done when any robot
        passed it, so a 2 m leg along a wall whose two ends robots crossed in transit
        was dropped from every list and never driven (the bundled map, a robot killed
        in the completion: 0.32 m^2; turtlebot3_house: 0.29 m^2 along one wall)."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        todo = np.nonzero(~self.done)[0]
        if not todo.size or not xy.size:
            return
        self.reached[todo[_near(self.points[todo, :2], xy)]] = True
        open_checks = np.nonzero(~self.check_passed)[0]
        if open_checks.size:
            self.check_passed[open_checks[_near(self.checks[open_checks], xy)]] = True
        self._reached_done()

    def _reached_done(self) -> None:
        """Reached points whose long legs have been driven (or lead to nothing left to
        drive: an end given up, or under a body) are done."""
        todo = ~self.done & self.reached
        if not todo.any():
            return
        key = _leg_key(self.points)
        # A place is abandoned when no copy of it is pending or reached: a copy dropped
        # as a duplicate of one a robot still holds abandons nothing (it once waived a
        # 4.5 m leg along a wall, the bundled map: 0.54 m^2 missed).
        abandoned = np.setdiff1d(key[self.done & ~self.reached], key[~self.done | self.reached])
        legs = np.unique(key[self.check_leg[~self.check_passed]])
        legs = legs[~np.isin(legs, abandoned) & ~np.isin(legs - 1, abandoned)]
        waiting = (self.points[:, 4] >= 0) & (np.isin(key, legs) | np.isin(key + 1, legs))
        self.done[todo & ~waiting] = True

    def robot_lost(self, robot: str, world: FleetWorld, here: dict[str, np.ndarray],
                   body_xy: tuple[float, float] | None = None) -> bool:
        """A lost robot's points go to the robots at ``here`` [m]; True if it had any.
        Points under its body (``body_xy`` [m]; see ``FleetWorld.under_body``) are given
        up, whoever held them: no robot can stand there."""
        if body_xy is not None:
            under = world.under_body(self.points[:, :2], body_xy) & ~self.done
            if under.any():
                self.done[under] = True
                self.revision += 1
            if len(self.checks):  # a leg under the body is driven no more than its ends
                self.check_passed |= world.under_body(self.checks, body_xy)
                self._reached_done()
        mine = np.nonzero((self.owner == self.robots.index(robot)) & ~self.done)[0]
        here = {r: xy for r, xy in here.items() if r != robot}
        if not mine.size or not here:
            return False
        owners = share_points(world, self.points[mine], here)
        self.owner[mine] = [self.robots.index(o) for o in owners]
        self._lead_in()
        self.revision += 1
        return True

    def reshare_if_idle(self, world: FleetWorld, here: dict[str, np.ndarray],
                        idle: list[str]) -> bool:
        """Hand out again what idle robots (``idle``: no points left on their lists) did
        not reach, and split the points nobody has reached among the robots at ``here``
        [m] when robots have run out while others still hold some; True if any point
        changed hands.  An idle robot's own unreached points were given up (no
        collision-free route from where it stood, or a peer parked by them): each goes
        to the nearest robot that has not given it up, up to ``GIVE_UPS`` give-ups
        (the coordinator killed in a paced run on the bundled map: 13 points given up
        one by one beside an idle peer, 0.72 m^2 missed).  Each busy robot keeps the
        point nearest to it, the one it most likely drives to."""
        idle = [r for r in idle if r in here]
        changed = self._hand_on_given_up(here, idle)
        idle = [r for r in idle if self.pending(r) == 0]
        busy = [r for r in here if r not in idle and self.pending(r) > 0]
        if not idle or not busy or sum(self.pending(r) for r in busy) < MIN_RESHARE_POINTS:
            return self._changed(changed)
        todo = ~self.done & ~self.given_up.any(axis=1)  # handed on: they stay where they went
        keep = np.zeros(len(self.points), dtype=bool)
        for r in busy:
            mine = np.nonzero((self.owner == self.robots.index(r)) & ~self.done)[0]
            gaps = np.hypot(*(self.points[mine, :2] - here[r]).T)
            keep[mine[int(np.argmin(gaps))]] = True
        share = np.nonzero(todo & ~keep)[0]
        if not share.size:
            return self._changed(changed)
        owners = share_points(world, self.points[share], here)
        if not set(owners) & set(idle):
            return self._changed(changed)  # the split leaves the idle robots out
        self.owner[share] = [self.robots.index(o) for o in owners]
        return self._changed(True)

    def _hand_on_given_up(self, here: dict[str, np.ndarray], idle: list[str]) -> bool:
        """The idle robots' unreached points go to the nearest robot at ``here`` that has
        not given them up; a point given up ``GIVE_UPS`` times, or by every robot
        there, is done.  True if any point went to another robot."""
        moved = False
        left = [(i, self.robots.index(r)) for r in idle
                for i in np.nonzero((self.owner == self.robots.index(r)) & ~self.done)[0]]
        for i, j in left:
            self.given_up[i, j] = True
        for i, _ in left:
            others = [o for o in here if not self.given_up[i, self.robots.index(o)]]
            if self.given_up[i].sum() >= GIVE_UPS or not others:
                self.done[i] = True
                continue
            gaps = [float(np.hypot(*(here[o] - self.points[i, :2]))) for o in others]
            self.owner[i] = self.robots.index(others[int(np.argmin(gaps))])
            moved = True
        return moved

    def _changed(self, changed: bool) -> bool:
        """After points changed hands: runs split between robots led in, a new revision."""
        if changed:
            self._lead_in()
            self.revision += 1
        return changed


def _near(points: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Which of ``points`` (n, 2) [m] lie within REACH_M of any of ``xy`` (m, 2) [m]."""
    out = np.zeros(len(points), dtype=bool)
    low, high = xy.min(axis=0) - REACH_M, xy.max(axis=0) + REACH_M
    box = np.nonzero(((points >= low) & (points <= high)).all(axis=1))[0]  # one batch's
    if box.size:
        gap = np.hypot(*(points[box, None, :] - xy[None, :, :]).transpose(2, 0, 1))
        out[box] = (gap <= REACH_M).any(axis=1)
    return out


def _leg_key(points: np.ndarray) -> np.ndarray:
    """One integer per (edge run, place): places of a run are consecutive keys."""
    return points[:, 4].astype(np.int64) * (1 << 32) + points[:, 5].astype(np.int64)


def leg_checks(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Check points [m] (n, 2) along the edge-pass legs longer than LEG_CHECK_M (each
    run's consecutive places), at most LEG_CHECK_M apart, and for each the index of
    the point its leg leads to."""
    at = {(int(p[4]), int(p[5])): i for i, p in enumerate(points) if p[4] >= 0}
    checks, legs = [], []
    for (run, place), i in at.items():
        j = at.get((run, place - 1))
        if j is None:
            continue
        a, b = points[j, :2], points[i, :2]
        n = math.ceil(float(np.hypot(*(b - a))) / LEG_CHECK_M)
        for k in range(1, n):
            checks.append(a + (b - a) * k / n)
            legs.append(i)
    return np.array(checks, dtype=float).reshape(-1, 2), np.array(legs, dtype=np.int64)


def as_visit_rows(points) -> np.ndarray:
    """Visit points as (n, COLUMNS) rows; rows of 4 (x, y, origin) are lone points."""
    points = np.asarray(points, dtype=float)
    if points.size == 0:
        return np.zeros((0, COLUMNS))
    points = points.reshape(len(points), -1)
    if points.shape[1] == 4:
        points = np.column_stack([points, np.full(len(points), -1.0), np.zeros(len(points))])
    return points.reshape(-1, COLUMNS)


def edge_points(world: FleetWorld, missed: np.ndarray,
                bodies: tuple[tuple[float, float], ...] = (),
                lattice: tuple[np.ndarray, np.ndarray] | None = None
                ) -> tuple[np.ndarray, list[np.ndarray]]:
    """The edge pass's pieces that sweep ``missed`` floor (map mask) as visit rows (one
    run id per piece, places in driving order), and the pieces [lattice px].  A vertex
    whose origin (the nearest reachable lattice pixel) is not joined to it by a clear
    straight move has NO_WAY_IN as its origin: it is reached along the piece only.  A
    piece is cut where it passes under a lost body (``bodies`` [m], see
    ``FleetWorld.under_body``); ``lattice``: (blocked_padded, reachable) with them, if
    already made (``lattice_round``)."""
    fl = world.floor
    cover_px = coverage_radius_px(fl.robot.width_m, fl.occ.resolution_m)
    pieces = needed_pieces(world.edge_runs, missed, fl.scale, cover_px,
                           EDGE_JOIN_M / fl.lattice.resolution_m)
    pieces = [part for piece in pieces for part in _clear_of_bodies(world, piece, bodies)]
    if not pieces:
        return np.zeros((0, COLUMNS)), []
    # Origins and the moves from them as the robots plan them: round the lost bodies.
    blocked, reachable = lattice or lattice_round(world, bodies)
    rows, kept = [], []
    for piece, (origin, ok) in zip(pieces, ways_in(pieces, blocked, reachable,
                                                   world.edge_radius_px), strict=True):
        # Vertices without a way in are driven through from a neighbour that has one
        # (their origin is NO_WAY_IN): a ring that runs into a recess of the wall
        # narrower than the planning lattice reaches, and out again, sweeps floor no
        # lane reaches (hbrs_c069_lab: 0.4 m^2 in three recesses).  At a piece's ends
        # they are cut off.
        inside = np.flatnonzero(ok)
        if len(inside) < 2:
            continue
        run = np.arange(inside[0], inside[-1] + 1)
        origin[~ok] = NO_WAY_IN
        x, y = world.to_xy(piece[run]).T
        run_id = len(kept)
        kept.append(piece[run])
        rows += [[float(a), float(b), float(o[0]), float(o[1]), float(run_id), float(k)]
                 for k, (a, b, o) in enumerate(zip(x, y, origin[run], strict=True))]
    return np.array(rows, dtype=float).reshape(-1, COLUMNS), kept


def lattice_round(world: FleetWorld, bodies: tuple[tuple[float, float], ...]
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(blocked_padded, reachable) of the planning lattice round the lost ``bodies`` [m]
    (``FleetWorld.lattice_with_bodies``), the map's own without any."""
    fl = world.floor
    return world.lattice_with_bodies(list(bodies)) if bodies else \
        (fl.blocked_padded, fl.reachable)


def _clear_of_bodies(world: FleetWorld, piece: np.ndarray,
                     bodies: tuple[tuple[float, float], ...]) -> list[np.ndarray]:
    """The parts of a piece [lattice px] that keep out of every body's reach (see
    ``FleetWorld.under_body``), cut where its legs enter and leave it: an edge run's
    legs are straight walls between corners, and one along a wall a body stands by
    passed under it between two vertices clear of it (turtlebot3_world: the 1.9 m
    leg was handed out, never driven, and the floor it was to sweep never given to
    lone points)."""
    if not bodies or len(piece) < 2:
        return [piece]
    fl = world.floor
    # A tenth of a pixel beyond the reach: a cut's vertex is not under the body.
    reach_px = (2 * fl.robot.radius_m + BODY_GUARD_M) / fl.lattice.resolution_m + 0.1
    centres = [np.array(fl.lattice.world_to_pixel(np.array(x), np.array(y)), dtype=float)
               for x, y in bodies]
    parts: list[np.ndarray] = []
    current = [] if any(np.hypot(*(piece[0] - c)) < reach_px for c in centres) else [piece[0]]

    def close() -> None:
        kept = [q for k, q in enumerate(current)
                if k == 0 or np.hypot(*(q - current[k - 1])) > 1e-6]
        if len(kept) >= 2:
            parts.append(np.array(kept))

    for a, b in itertools.pairwise(piece):
        d = b - a
        dd = float(d @ d)
        inside = []  # parameter intervals of the leg within a body's reach
        for c in centres if dd >= 1e-12 else ():
            f = a - c
            # |a + t d - c| < reach for t between the roots of dd t^2 + 2 (f.d) t + f.f - r^2
            half, q = float(f @ d) / dd, (float(f @ f) - reach_px * reach_px) / dd
            if half * half - q > 0:
                lo, hi = -half - math.sqrt(half * half - q), -half + math.sqrt(half * half - q)
                if hi > 0 and lo < 1:
                    inside.append((max(lo, 0.0), min(hi, 1.0)))
        if not inside:
            current.append(b)
            continue
        t = 0.0
        for lo, hi in sorted(inside):  # the clear stretches between them
            if lo > t:
                if t > 0:
                    current = [a + t * d]
                elif not current:
                    current = [a]
                current.append(a + lo * d)
            close()
            current = []
            t = max(t, hi)
        if t < 1.0:
            current = [a + t * d, b]
    close()
    return parts


def completion_book(world: FleetWorld, rows: dict[str, list], alive: list[str],
                    bodies: tuple[tuple[float, float], ...] = (),
                    edge_pass: bool = True) -> CompletionBook:
    """The floor the robots' paths (``rows``: (t, x, y, theta) per robot) missed, as edge
    pass pieces (unless not ``edge_pass``) and lone visit points (see the module),
    shared among the ``alive`` robots where they stand (see ``share_points``); none
    under a lost robot's body (``bodies``: where they stand [m]).  The floor round a
    body is left to the points that can be driven: a piece is cut at the body and
    no candidate under it is chosen, so the floor it would have swept goes to others
    (turtlebot3_world, a robot lost at 10 s beside a wall: 0.37 m^2 round it missed
    when the points chosen there were dropped afterwards)."""
    fl = world.floor
    cover_px = coverage_radius_px(fl.robot.width_m, fl.occ.resolution_m)
    paths = [np.array(traj)[:, 1:3] for traj in rows.values() if len(traj) >= 2]
    if world.fine is not None:
        missed = missed_pixels(world.fine, fl.occ, paths, fl.robot.width_m / 2)
    else:
        missed = np.zeros(fl.occ.shape, dtype=bool)
    swept = ~missed
    blocked, reachable = lattice_round(world, bodies)
    edge, pieces = edge_points(world, missed, bodies, (blocked, reachable)) if edge_pass \
        else (np.zeros((0, COLUMNS)), [])
    for piece in pieces:
        sweep_into(swept, piece / fl.scale, cover_px)
    missed = world.fine_floor & ~swept
    candidates, origins = completion_candidates(reachable, blocked, fl.clear_radius_px)
    for xy in bodies:
        clear = ~world.under_body(world.to_xy(candidates), xy)
        candidates, origins = candidates[clear], origins[clear]
    chosen = choose_visit_points(missed, candidates / fl.scale, cover_px,
                                 FLEET_MIN_GAIN_CELLS * (fl.cell_px / fl.scale) ** 2)
    robots = sorted(rows)
    alive = [r for r in robots if r in alive and rows[r]]
    points = []
    for row, col, _, index in chosen:
        x, y = fl.lattice.pixel_to_world(np.array(row * fl.scale), np.array(col * fl.scale))
        origin = origins[int(index)]
        points.append([float(x), float(y), origin[0], origin[1], -1.0, 0.0])
    points = np.concatenate([edge, np.array(points, dtype=float).reshape(-1, COLUMNS)])
    if not alive:
        return CompletionBook(robots, points[:0], np.zeros(0))
    here = {r: np.array(rows[r][-1][1:3]) for r in alive}
    owners = share_points(world, points, here)
    return CompletionBook(robots, points, [robots.index(o) for o in owners])


def share_points(world: FleetWorld, points: np.ndarray, here: dict[str, np.ndarray]
                 ) -> list[str]:
    """The robot that visits each point (x [m], y [m], ...): a balanced geodesic split of
    the cells that hold points among the robots where they stand (``decompose`` over the
    point cells, crossing any cell), so the robots finish their tours together; a point
    without a cell, or every point when the split fails, goes to the nearest robot."""
    robots = sorted(here)
    nearest = [min(robots, key=lambda r: float(np.hypot(*(here[r] - p[:2])))) for p in points]
    if len(robots) < 2 or len(points) == 0:
        return nearest
    grid = world.grid
    cells = world.cells_of(points[:, :2])
    with_points = np.unique(cells[cells >= 0])
    robot_cells = distinct_cells([world.cell_of(*here[r]) for r in robots], world)
    if len(with_points) < len(robots) or (robot_cells < 0).any():
        return nearest
    mask = np.zeros(grid.shape, dtype=bool)
    mask[grid.blocks[with_points, 0], grid.blocks[with_points, 1]] = True
    try:
        result = decompose(mask, grid.blocks[robot_cells], passable=grid.index >= 0)
    except DecompositionError:
        return nearest
    labels = result.lattice[grid.blocks[:, 0], grid.blocks[:, 1]]
    return [robots[int(labels[c])] if c >= 0 and labels[c] >= 0 else n
            for c, n in zip(cells.tolist(), nearest, strict=True)]
