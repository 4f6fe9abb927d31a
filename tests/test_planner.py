"""The BINN coverage planner: termination, complete coverage, rule behaviour."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.core.coverage_grid import Direction
from fleet.core.floor import coverage_grid, prepare_floor
from fleet.core.footprint import RobotSpec
from fleet.core.maps import FREE, OCCUPIED, OccupancyMap
from fleet.core.metrics import path_length, turns_and_rotation
from robot_agent.binn import BinnParams
from robot_agent.planner import (
    RULES,
    advance,
    choose_next,
    escape_path,
    lattice_inputs,
    new_state,
    plan_coverage,
    plan_polyline,
)


def generated_map(seed: int, size: int = 90) -> OccupancyMap:
    """A walled room with random rectangular obstacles (seeded)."""
    rng = np.random.default_rng(seed)
    classes = np.full((size, size), FREE, dtype=np.int8)
    classes[:2, :] = classes[-2:, :] = classes[:, :2] = classes[:, -2:] = OCCUPIED
    for _ in range(rng.integers(2, 9)):
        r, c = rng.integers(4, size - 10, 2)
        h, w = rng.integers(2, 14, 2)
        classes[r:r + h, c:c + w] = OCCUPIED
    return OccupancyMap(classes, 0.05, (0.0, 0.0, 0.0))


def empty_room(rows: int, cols: int) -> OccupancyMap:
    classes = np.full((rows, cols), FREE, dtype=np.int8)
    classes[:1, :] = classes[-1:, :] = classes[:, :1] = classes[:, -1:] = OCCUPIED
    return OccupancyMap(classes, 0.05, (0.0, 0.0, 0.0))


@settings(max_examples=25, deadline=None, derandomize=True)
@given(seed=st.integers(0, 100_000), rule=st.sampled_from(RULES),
       start=st.sampled_from(["corner", "center"]))
def test_every_reachable_cell_is_covered_and_moves_are_adjacent(seed, rule, start):
    fl = prepare_floor(generated_map(seed), RobotSpec(0.15), start)
    grid, start_cell = coverage_grid(fl)
    plan = plan_coverage(grid, start_cell, rule)
    assert plan.covered.all()
    assert plan.cells[0] == start_cell
    assert set(plan.cells) == set(range(grid.n_cells))
    for a, b in zip(plan.cells[:-1], plan.cells[1:], strict=True):
        assert b in grid.neighbours[a] or (a, b) in grid.edge_paths
    # Escapes only cross covered cells and end on a cell that was uncovered.
    seen = set(plan.cells[:1])
    order = {i: j for i, j in plan.escape_spans}
    i = 0
    while i < len(plan.cells) - 1:
        j = order.get(i, i + 1)
        assert all(c in seen for c in plan.cells[i + 1:j])
        assert plan.cells[j] not in seen or j == i + 1
        seen.update(plan.cells[i + 1:j + 1])
        i = j


def test_plan_is_deterministic():
    fl = prepare_floor(generated_map(5), RobotSpec(0.15), "center")
    grid, start_cell = coverage_grid(fl)
    assert plan_coverage(grid, start_cell).cells == plan_coverage(grid, start_cell).cells


@pytest.mark.parametrize(("axis", "lane_axis"), [(Direction.EAST, 1), (Direction.SOUTH, 0)])
def test_zigzag_sweeps_an_empty_room_in_straight_lanes(axis, lane_axis):
    occ = empty_room(62, 122)  # 3.0 m x 6.0 m inside, cells 0.294 m
    fl = prepare_floor(occ, RobotSpec(0.15), "corner")
    grid, start_cell = coverage_grid(fl)
    plan = plan_coverage(grid, start_cell, "zigzag", lane_axis=axis)
    assert plan.escapes == 0
    assert len(plan.cells) == grid.n_cells  # no cell visited twice
    steps = np.diff(grid.blocks[plan.cells], axis=0)
    assert (np.abs(steps).max(axis=1) == 1).all()  # every move goes to a neighbour
    along = np.abs(steps[:, lane_axis]) == 1
    straight = (steps[1:] == steps[:-1]).all(axis=1)
    # Lanes: most moves run along the lane axis and continue the previous move.
    assert along.mean() > 0.75
    assert straight.mean() > 0.6
    path = plan_polyline(grid, plan)
    turns, _ = turns_and_rotation(path)
    assert turns < 0.4 * grid.n_cells
    ideal = (grid.n_cells - 1) * grid.cell_px
    assert path_length(path) < 1.15 * ideal


def test_zigzag_beats_the_literature_rules_on_repeated_ground():
    lengths = {}
    for rule in RULES:
        total = 0.0
        for seed in range(6):
            fl = prepare_floor(generated_map(seed, 120), RobotSpec(0.15), "center")
            grid, start_cell = coverage_grid(fl)
            plan = plan_coverage(grid, start_cell, rule)
            total += len(plan.cells) / grid.n_cells
        lengths[rule] = total / 6
    assert lengths["zigzag"] < lengths["yang-luo"]
    assert lengths["zigzag"] < 1.15


def test_yang_luo_rule_prefers_straight_moves():
    fl = prepare_floor(empty_room(62, 62), RobotSpec(0.15), "corner")
    grid, start_cell = coverage_grid(fl)
    params = BinnParams()
    state = new_state(grid, start_cell, params)
    inputs = lattice_inputs(grid, state.covered, (), params)
    first = choose_next(grid, state, "yang-luo", params)
    advance(grid, state, first, params, inputs)
    heading = state.heading
    second = choose_next(grid, state, "yang-luo", params)
    advance(grid, state, second, params, inputs)
    assert state.heading == heading


def test_heuristic_rule_follows_lin_order():
    fl = prepare_floor(empty_room(62, 62), RobotSpec(0.15), "center")
    grid, start_cell = coverage_grid(fl)
    state = new_state(grid, start_cell, BinnParams())
    nxt = choose_next(grid, state, "heuristic", BinnParams())
    d = grid.blocks[nxt] - grid.blocks[start_cell]
    assert tuple(d) == (0, -1)  # left first


def test_peers_are_inhibitory_and_never_entered():
    fl = prepare_floor(empty_room(42, 42), RobotSpec(0.15), "center")
    grid, start_cell = coverage_grid(fl)
    peers = [int(c) for c in grid.neighbours[start_cell] if c >= 0]
    params = BinnParams()
    inputs = lattice_inputs(grid, np.zeros(grid.n_cells, bool), peers, params)
    for p in peers:
        assert inputs[tuple(grid.blocks[p])] == -params.E
    plan = plan_coverage(grid, start_cell, "zigzag", peer_cells=peers)
    assert plan.cells == [start_cell]  # boxed in by peers: wait, do not push through
    state = new_state(grid, start_cell, params)
    assert escape_path(grid, grid.graph_csr(), state, peers) == []
    fewer = peers[:3]
    plan = plan_coverage(grid, start_cell, "zigzag", peer_cells=fewer)
    assert not set(fewer) & set(plan.cells)
    assert plan.covered.sum() == grid.n_cells - len(fewer)


def test_unknown_rule_is_an_error():
    fl = prepare_floor(empty_room(42, 42), RobotSpec(0.15), "center")
    grid, start_cell = coverage_grid(fl)
    with pytest.raises(ValueError, match="unknown rule"):
        plan_coverage(grid, start_cell, "spiral")
