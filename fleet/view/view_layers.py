"""What the live view shows, computed from the map, the world and trajectory rows.

Pure functions and one incremental tracker over numpy arrays; ``fleet.view.rerun_view``
turns them into Rerun entities.  The view's 2D space is the map image: x = column,
y = row in map pixels (continuous, a pixel centre at +0.5), cropped to the floor's
bounding box so that big maps stay cheap to log.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fleet.core.fleet_world import FleetWorld
from fleet.core.footprint import coverage_radius_px
from fleet.core.maps import FREE, OCCUPIED
from fleet.core.metrics import TURN_THRESHOLD_RAD, sweep_into
from fleet.core.render import ROBOT_COLOURS

CROP_MARGIN_PX = 4


def robot_colour(index: int) -> tuple[int, int, int]:
    """The colour of the ``index``-th robot (by sorted id), shared with coverage.png."""
    return ROBOT_COLOURS[index % len(ROBOT_COLOURS)]


@dataclass(frozen=True)
class Crop:
    """The floor's bounding box on the map [map px]: rows r0..r1-1, cols c0..c1-1."""

    r0: int
    r1: int
    c0: int
    c1: int

    @property
    def shape(self) -> tuple[int, int]:
        return self.r1 - self.r0, self.c1 - self.c0

    def of(self, image: np.ndarray) -> np.ndarray:
        return image[self.r0:self.r1, self.c0:self.c1]


def floor_crop(floor: np.ndarray, margin_px: int = CROP_MARGIN_PX) -> Crop:
    """The bounding box of the floor mask plus ``margin_px``, clipped to the map."""
    rows = np.nonzero(floor.any(axis=1))[0]
    cols = np.nonzero(floor.any(axis=0))[0]
    if not len(rows):
        return Crop(0, floor.shape[0], 0, floor.shape[1])
    h, w = floor.shape
    return Crop(max(int(rows[0]) - margin_px, 0), min(int(rows[-1]) + 1 + margin_px, h),
                max(int(cols[0]) - margin_px, 0), min(int(cols[-1]) + 1 + margin_px, w))


def map_grey(classes: np.ndarray) -> np.ndarray:
    """Map classes as grey levels: free 245, occupied 30, unknown 160 (uint8)."""
    grey = np.full(classes.shape, 160, dtype=np.uint8)
    grey[classes == FREE] = 245
    grey[classes == OCCUPIED] = 30
    return grey


def pixel_cells(world: FleetWorld, crop: Crop) -> np.ndarray:
    """The coverage cell id of every map pixel in ``crop`` (int64, -1 outside every cell)."""
    rows, cols = np.mgrid[crop.r0:crop.r1, crop.c0:crop.c1]
    fl = world.floor
    x, y = fl.occ.pixel_to_world(rows.ravel() + 0.5, cols.ravel() + 0.5)
    return world.cells_of(np.column_stack([x, y])).reshape(crop.shape)


def region_labels(cells_px: np.ndarray, owner: np.ndarray, floor_px: np.ndarray) -> np.ndarray:
    """Class image of the regions: 1 + robot index on the floor pixels of its cells, else 0.

    ``cells_px`` comes from ``pixel_cells``, ``owner`` is the robot index per cell (-1
    none), ``floor_px`` the cropped floor mask.
    """
    labels = np.zeros(cells_px.shape, dtype=np.uint8)
    inside = (cells_px >= 0) & floor_px
    labels[inside] = (owner[cells_px[inside]] + 1).clip(0, 255).astype(np.uint8)
    return labels


def view_xy(occ, xy: np.ndarray) -> np.ndarray:
    """Map-frame points (N, 2) [m] -> view points (col, row) [map px]."""
    rows, cols = occ.world_to_pixel(xy[:, 0], xy[:, 1])
    return np.column_stack([cols, rows])


def polyline_vertices(xy: np.ndarray, tol_rad: float = TURN_THRESHOLD_RAD) -> np.ndarray:
    """The points of a polyline where its direction changes, plus both ends (a trail
    drawn through them is the same line with far fewer points)."""
    if len(xy) <= 2:
        return xy
    steps = np.diff(xy, axis=0)
    moving = np.hypot(*steps.T) > 1e-9
    idx = np.nonzero(moving)[0]
    if len(idx) < 2:
        return xy[[0, -1]]
    heading = np.arctan2(steps[idx, 1], steps[idx, 0])
    turn = np.abs(np.angle(np.exp(1j * np.diff(heading)))) > tol_rad
    keep = np.concatenate([[0], idx[1:][turn], [len(xy) - 1]])
    return xy[keep]


def heading_vectors(theta: np.ndarray, length_px: float) -> np.ndarray:
    """Heading arrows in the view (rows grow downwards, so y flips)."""
    return np.column_stack([np.cos(theta), -np.sin(theta)]) * length_px


@dataclass
class RobotTally:
    """Running metrics of one robot, equal to ``fleet.coordinator.fleet_record.fleet_metrics``'s."""

    path_length_m: float = 0.0
    turns: int = 0
    visits: int = 0
    distinct: set[int] = field(default_factory=set)
    last_xy: np.ndarray | None = None
    last_heading: float | None = None
    last_cell: int = -2

    @property
    def overlap_pct(self) -> float:
        n = len(self.distinct)
        return 100.0 * (self.visits - n) / n if n else 0.0


class SweepTracker:
    """The swept floor and per-robot metrics, grown batch by batch of trajectory rows.

    Feeding every row of a run in any batching gives the same coverage, path length,
    turns and overlap as the run record computes from the whole trajectory at once:
    each batch is joined to the previous one by its last point.
    """

    def __init__(self, world: FleetWorld, robots: list[str]) -> None:
        occ = world.floor.occ
        self.world = world
        self.radius_px = coverage_radius_px(world.floor.robot.width_m, occ.resolution_m)
        self.swept = np.zeros(occ.shape, dtype=bool)
        self.floor_px = int(world.measured_floor.sum())
        self.tallies = {r: RobotTally() for r in robots}
        self.t = 0.0

    def add(self, robot: str, rows: np.ndarray) -> None:
        """Append (t, x, y, theta) rows [s, m, m, rad] of ``robot`` (sorted by time)."""
        if robot not in self.tallies or len(rows) == 0:
            return
        tally = self.tallies[robot]
        xy = rows[:, 1:3]
        joined = xy if tally.last_xy is None else np.vstack([tally.last_xy, xy])
        occ = self.world.floor.occ
        pr, pc = occ.world_to_pixel(joined[:, 0], joined[:, 1])
        sweep_into(self.swept, np.column_stack([pr, pc]), self.radius_px)
        steps = np.diff(joined, axis=0)
        tally.path_length_m += float(np.hypot(*steps.T).sum()) if len(steps) else 0.0
        steps = steps[np.hypot(*steps.T) > 1e-9]
        if len(steps):
            heading = np.arctan2(steps[:, 1], steps[:, 0])
            if tally.last_heading is not None:
                heading = np.concatenate([[tally.last_heading], heading])
            change = np.abs(np.angle(np.exp(1j * np.diff(heading))))
            tally.turns += int((change > TURN_THRESHOLD_RAD).sum())
            tally.last_heading = float(np.arctan2(steps[-1, 1], steps[-1, 0]))
        for cell in self.world.cells_of(xy).tolist():
            if cell >= 0 and cell != tally.last_cell:
                tally.visits += 1
                tally.distinct.add(cell)
            tally.last_cell = cell
        tally.last_xy = xy[-1].copy()
        self.t = max(self.t, float(rows[-1, 0]))

    @property
    def covered(self) -> np.ndarray:
        """The swept footprint-reachable floor (bool, map shape)."""
        return self.swept & self.world.measured_floor

    @property
    def coverage_pct(self) -> float:
        return 100.0 * float(self.covered.sum()) / max(self.floor_px, 1)
