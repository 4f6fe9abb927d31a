"""Balanced connected partitions of the floor among robots (pure functions, no I/O)."""

from decomposition.cells import CellGraph, cell_graph, spread_cells
from decomposition.objectives import (
    area_imbalance,
    boundary_length,
    region_cells,
    regions_connected,
    start_distances,
)
from decomposition.partition import (
    METHODS,
    Decomposition,
    DecompositionError,
    Method,
    decompose,
)

__all__ = [
    "METHODS",
    "CellGraph",
    "Decomposition",
    "DecompositionError",
    "Method",
    "area_imbalance",
    "boundary_length",
    "cell_graph",
    "decompose",
    "region_cells",
    "regions_connected",
    "spread_cells",
    "start_distances",
]
