"""Exact footprint geometry against shapely on random maps (seeded, property-based)."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Point, box
from shapely.ops import unary_union

from fleet.core.footprint import blocked_with_border, clearance_margin_px, feasible_centres
from fleet.core.geometry import pixel_path, segment_is_clear, shortcut_polyline
from fleet.core.maps import FREE, OCCUPIED, OccupancyMap


def random_map(seed: int, size: int = 24, density: float = 0.08) -> OccupancyMap:
    rng = np.random.default_rng(seed)
    classes = np.where(rng.random((size, size)) < density, OCCUPIED, FREE).astype(np.int8)
    return OccupancyMap(classes, 0.05, (0.0, 0.0, 0.0))


def blocked_union(occ: OccupancyMap):
    """Blocked pixel squares, plus the outside of the image, as shapely geometry (x=col, y=row)."""
    h, w = occ.shape
    squares = [box(j, i, j + 1, i + 1) for i, j in zip(*np.nonzero(~occ.free), strict=True)]
    outside = box(-5, -5, w + 5, h + 5).difference(box(0, 0, w, h))
    return unary_union([*squares, outside])


@settings(max_examples=15, deadline=None, derandomize=True)
@given(seed=st.integers(0, 10_000), radius_px=st.floats(1.2, 4.0))
def test_feasible_centres_match_shapely(seed, radius_px):
    occ = random_map(seed)
    feasible = feasible_centres(occ, radius_px * occ.resolution_m)
    blocked = blocked_union(occ)
    limit = radius_px + clearance_margin_px(radius_px)
    for i in range(occ.shape[0]):
        for j in range(occ.shape[1]):
            clearance = blocked.distance(Point(j + 0.5, i + 0.5))
            if abs(clearance - limit) < 1e-6:
                continue  # on the boundary: either answer is exact
            assert feasible[i, j] == (clearance >= limit), (i, j, clearance)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(seed=st.integers(0, 10_000), radius_px=st.floats(0.8, 4.0),
       pts=st.lists(st.floats(0.0, 24.0), min_size=4, max_size=4))
def test_segment_clearance_matches_shapely(seed, radius_px, pts):
    occ = random_map(seed, density=0.04)
    blocked = blocked_union(occ)
    ar, ac, br, bc = pts
    exact = blocked.distance(LineString([(ac, ar), (bc, br)]) if (ar, ac) != (br, bc)
                             else Point(ac, ar))
    if abs(exact - radius_px) < 1e-6:
        return
    got = segment_is_clear(blocked_with_border(occ.free), ar, ac, br, bc, radius_px)
    assert got == (exact >= radius_px)


def test_moves_between_adjacent_feasible_centres_are_clear():
    for seed in range(20):
        occ = random_map(seed, size=30, density=0.05)
        radius_px = 2.5
        feasible = feasible_centres(occ, radius_px * occ.resolution_m)
        padded = blocked_with_border(occ.free)
        rows, cols = np.nonzero(feasible)
        for r, c in zip(rows, cols, strict=True):
            for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
                if 0 <= r + dr < 30 and 0 <= c + dc < 30 and feasible[r + dr, c + dc]:
                    assert segment_is_clear(padded, r + 0.5, c + 0.5, r + dr + 0.5,
                                            c + dc + 0.5, radius_px)


def test_pixel_path_is_shortest_and_shortcut_stays_clear():
    free = np.ones((20, 20), dtype=bool)
    free[5:15, 10] = False
    goals = np.zeros_like(free)
    goals[10, 15] = True
    path = pixel_path(free, (10, 5), goals)
    assert path[0] == (10, 5) and path[-1] == (10, 15)
    steps = np.diff(np.array(path), axis=0)
    length = np.hypot(*steps.T).sum()
    # Around the wall end at row 4: 4 diagonal-ish steps up and back down plus the width.
    assert length < 18.5
    assert all(free[p] for p in path)
    pts = np.array(path, dtype=float) + 0.5
    padded = blocked_with_border(free)
    short = shortcut_polyline(padded, pts, 0.45)
    assert len(short) < len(pts)
    for a, b in itertools.pairwise(short):
        assert segment_is_clear(padded, a[0], a[1], b[0], b[1], 0.45)


def test_pixel_path_reports_no_route():
    free = np.ones((10, 10), dtype=bool)
    free[:, 5] = False
    goals = np.zeros_like(free)
    goals[5, 8] = True
    assert pixel_path(free, (5, 1), goals) is None
