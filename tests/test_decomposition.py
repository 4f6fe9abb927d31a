"""Balanced connected partitions: invariants on generated and shared maps, bad input."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from checkers import check_partition
from conftest import shared_map, shared_map_names
from hypothesis import given, settings
from hypothesis import strategies as st

from decomposition import (
    METHODS,
    DecompositionError,
    area_imbalance,
    boundary_length,
    cell_graph,
    decompose,
    spread_cells,
    start_distances,
)
from fleet.core.floor import coverage_grid, prepare_floor
from fleet.core.footprint import RobotSpec
from fleet.core.maps import load_map


def generated_cells(seed: int, size: int = 40) -> np.ndarray:
    """A lattice of cells with random rectangular holes, its largest 8-connected piece."""
    from scipy import ndimage

    rng = np.random.default_rng(seed)
    mask = np.ones((size, size), dtype=bool)
    for _ in range(rng.integers(3, 12)):
        r, c = rng.integers(0, size - 4, 2)
        h, w = rng.integers(1, 9, 2)
        mask[r:r + h, c:c + w] = False
    labels, _ = ndimage.label(mask, structure=np.ones((3, 3)))
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    return labels == np.argmax(sizes)


def random_starts(mask: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    cells = np.argwhere(mask)
    return cells[rng.choice(len(cells), size=k, replace=False)]


@settings(max_examples=40, deadline=None, derandomize=True)
@given(seed=st.integers(0, 100_000), k=st.integers(1, 8), method=st.sampled_from(METHODS))
def test_partition_invariants_on_generated_maps(seed, k, method):
    mask = generated_cells(seed)
    starts = random_starts(mask, k, np.random.default_rng(seed))
    d = decompose(mask, starts, method=method)
    check_partition(mask, d.lattice, k, starts)
    assert d.imbalance <= 1.05


@settings(max_examples=15, deadline=None, derandomize=True)
@given(seed=st.integers(0, 100_000), method=st.sampled_from(METHODS))
def test_speeds_set_the_shares(seed, method):
    mask = generated_cells(seed)
    starts = random_starts(mask, 3, np.random.default_rng(seed))
    d = decompose(mask, starts, speeds=[1.0, 2.0, 1.0], method=method)
    check_partition(mask, d.lattice, 3, starts)
    n = d.cells_per_region
    assert n[1] / n[0] == pytest.approx(2.0, rel=0.1)
    assert n[1] / n[2] == pytest.approx(2.0, rel=0.1)


def test_partitioning_what_remains_from_where_robots_are():
    mask = generated_cells(3)
    remaining = mask.copy()
    remaining[:, :20] = False  # the left half is covered already
    robots = np.array([np.argwhere(mask[:, :20])[0], np.argwhere(mask[:, :20])[-1]])
    d = decompose(remaining, robots, passable=mask)
    labels = d.lattice
    assert (labels[~remaining] == -1).all()
    assert ((labels[remaining] >= 0) & (labels[remaining] < 2)).all()
    assert d.imbalance <= 1.05
    assert np.all(d.starts == -1)  # robots stand on covered cells
    dist = start_distances(d.distances, d.labels)
    assert np.all(dist > 0) and np.all(np.isfinite(dist))  # each robot can reach its region


@pytest.mark.parametrize("name", ["aws_small_warehouse", "intel_lab"])
def test_sparse_cells_among_robots_side_by_side_are_split_evenly(name):
    """Late in a run what remains (or the floor-completion points) is a sparse set of
    cells, and the robots often stand together: the split must still be even."""
    fl = prepare_floor(load_map(shared_map(name)), RobotSpec(0.15), "center")
    grid, _ = coverage_grid(fl)
    rng = np.random.default_rng(0)
    for _ in range(3):
        cells = rng.choice(grid.n_cells, 362, replace=False)
        mask = np.zeros(grid.shape, dtype=bool)
        mask[grid.blocks[cells, 0], grid.blocks[cells, 1]] = True
        first = int(rng.integers(grid.n_cells))
        beside = [int(c) for c in grid.neighbours[first] if c >= 0]
        starts = grid.blocks[[first, beside[0], beside[-1]]]
        d = decompose(mask, starts, passable=grid.index >= 0)
        assert d.imbalance <= 1.10, (name, d.imbalance)
        assert (d.lattice[mask] >= 0).all()


def test_bad_input_is_a_clear_error():
    mask = generated_cells(1)
    cells = np.argwhere(mask)
    with pytest.raises(DecompositionError, match="at least one robot"):
        decompose(mask, np.zeros((0, 2), dtype=int))
    with pytest.raises(DecompositionError, match="only 1 cells"):
        tiny = np.zeros_like(mask)
        tiny[tuple(cells[0])] = True
        decompose(tiny, cells[:2])
    with pytest.raises(DecompositionError, match="same cell"):
        decompose(mask, [cells[0], cells[0]])
    outside = np.argwhere(~mask)[0]
    with pytest.raises(DecompositionError, match="outside the reachable floor"):
        decompose(mask, [cells[0], outside])
    two = np.zeros((5, 9), dtype=bool)
    two[:, :3] = two[:, 6:] = True
    with pytest.raises(DecompositionError, match="cannot be reached"):
        decompose(two, [(0, 0), (4, 1)])
    with pytest.raises(DecompositionError, match="unknown method"):
        decompose(mask, cells[:1], method="voronoi")
    with pytest.raises(DecompositionError, match="speeds"):
        decompose(mask, cells[:2], speeds=[1.0, -1.0])


def test_objectives_on_a_hand_made_partition():
    mask = np.ones((2, 4), dtype=bool)
    graph = cell_graph(mask)
    labels = np.array([0, 0, 1, 1, 0, 0, 1, 1])  # left half / right half
    assert area_imbalance(labels, 2) == 1.0
    assert area_imbalance(np.array([0, 0, 0, 1, 0, 0, 1, 1]), 2) == pytest.approx(5 / 4)
    assert area_imbalance(labels, 2, speeds=[1.0, 3.0]) == pytest.approx(4 / (8 / 4))
    assert boundary_length(graph, labels, 0.5) == 1.0  # two edges of 0.5 m
    distances = graph.distances(np.array([0, 1]))  # robots on cells 0 and 1 (region 0)
    assert start_distances(distances, labels, 1.0).tolist() == [0.0, 1.0]


@pytest.mark.parametrize("name", shared_map_names())
def test_shared_map_partitions(name):
    fl = prepare_floor(load_map(shared_map(name)), RobotSpec(0.15), "center")
    grid, start_cell = coverage_grid(fl)
    mask = grid.index >= 0
    for k in (2, 3, 4, 8):
        starts = spread_cells(mask, k, tuple(grid.blocks[start_cell]))
        d = decompose(mask, starts)
        check_partition(mask, d.lattice, k, starts)
        assert d.imbalance <= 1.05, (name, k, d.imbalance)
    d = decompose(mask, starts[:2], speeds=[1.0, 2.0])
    n = d.cells_per_region
    assert n[1] / n[0] == pytest.approx(2.0, rel=0.1)
    check_partition(mask, decompose(mask, starts, method="darp").lattice, 8, starts)


def test_fleet_decompose_end_to_end(tmp_path):
    out = tmp_path / "intel4"
    proc = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "decompose", "--map",
         str(shared_map("intel_lab")), "--robots", "4", "--out", str(out)],
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "imbalance" in proc.stdout
    record = json.loads((out / "regions.json").read_text())
    labels = np.load(out / "labels.npy")
    assert record["k"] == 4 and record["method"] == "geodesic"
    assert labels.dtype == np.int32 and list(labels.shape) == record["grid_shape"]
    check_partition(labels >= 0, labels, 4)
    cells = [r["cells"] for r in record["regions"]]
    assert sum(cells) == int((labels >= 0).sum())
    assert record["imbalance"] <= 1.05
    assert max(cells) / (sum(cells) / 4) == pytest.approx(record["imbalance"])
    area = sum(r["area_m2"] for r in record["regions"])
    assert area == pytest.approx(sum(cells) * record["cell_size_m"] ** 2)
    assert (out / "regions.png").stat().st_size > 1000


def test_fleet_decompose_rejects_bad_starts(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "decompose", "--robots", "2", "--starts",
         "0.225,-0.675;0.225,-0.675"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "same cell" in proc.stderr
    assert "Traceback" not in proc.stderr
