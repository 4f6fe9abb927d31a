"""The fleet's Rerun recording: entities, colours and the blueprint.

One recording per run, on the ``sim`` timeline (sim seconds):

    world/map                     the occupancy map (static)
    world/regions                 the region of each floor pixel, one colour per robot
    world/coverage                the swept floor, in its region's colour
    world/robots/<id>/body        footprint disk (radius in map px)
    world/robots/<id>/heading     heading arrow
    world/robots/<id>/trail/<k>   the path, in chunks of TRAIL_CHUNK_S
    world/robots/<id>/next        the cells the robot announced it heads for
    metrics/coverage_pct          footprint-reachable floor swept [%]
    metrics/<name>/<id>           path_length_m, turns, overlap_pct per robot

The 2D space is the floor's crop of the map image (x = column, y = row, map px).
``FleetView`` only logs; what to log comes from ``fleet.view.view_layers``.  The grid
layers are the expensive ones: callers send them at a bounded rate (``GridPacer``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from fleet.core.fleet_world import FleetWorld
from fleet.view.view_layers import (
    Crop,
    SweepTracker,
    floor_crop,
    heading_vectors,
    map_grey,
    pixel_cells,
    polyline_vertices,
    region_labels,
    robot_colour,
    view_xy,
)

APP_ID = "binn-fleet"
TIMELINE = "sim"
TRAIL_CHUNK_S = 60.0  # a trail entity holds this much sim time, so re-logging stays cheap
METRICS = ("path_length_m", "turns", "overlap_pct")


@dataclass
class GridPacer:
    """Lets a grid layer through at most every ``wall_s`` wall seconds and ``sim_s`` sim
    seconds, so the view never costs the run more than a bounded share of its time."""

    wall_s: float = 1.0
    sim_s: float = 5.0
    last_wall: float = -np.inf
    last_sim: float = -np.inf

    def due(self, t_sim: float) -> bool:
        now = time.monotonic()
        if now - self.last_wall < self.wall_s or t_sim - self.last_sim < self.sim_s:
            return False
        self.last_wall, self.last_sim = now, t_sim
        return True


def tint(rgb: np.ndarray, white: float) -> tuple[int, int, int]:
    """``rgb`` mixed with ``white`` parts of white (0: the colour, 1: white)."""
    return tuple(round(v) for v in ((1.0 - white) * rgb + white * 255.0).tolist())


def blueprint(robots: list[str]) -> rrb.Blueprint:
    """Floor view on the left, the metric time series stacked on the right."""
    # the whole run up to the time cursor, not the viewer's default trailing window
    until_now = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                                     end=rrb.TimeRangeBoundary.cursor_relative(seconds=0.0))
    whole_run = rrb.TimeAxis(view_range=rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(),
                                                       end=rrb.TimeRangeBoundary.infinite()))
    series = [rrb.TimeSeriesView(origin="metrics/coverage_pct", name="coverage %",
                                 time_ranges=until_now, axis_x=whole_run)]
    series += [rrb.TimeSeriesView(origin=f"metrics/{m}", name=m, time_ranges=until_now,
                                  axis_x=whole_run) for m in METRICS]
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Spatial2DView(origin="world", name="floor"),
                       rrb.Vertical(*series), column_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"))


@dataclass
class Trail:
    chunk: int = 0
    start_t: float = 0.0
    points: list[np.ndarray] = field(default_factory=list)


class FleetView:
    """Logs a fleet run into a Rerun recording stream (no global Rerun state)."""

    def __init__(self, rec: rr.RecordingStream, world: FleetWorld, robots: list[str]) -> None:
        self.rec = rec
        self.world = world
        self.robots = robots
        occ = world.floor.occ
        self.occ = occ
        self.crop: Crop = floor_crop(world.measured_floor)
        self.floor_px = self.crop.of(world.measured_floor)
        self.cells_px = pixel_cells(world, self.crop)
        self.radius_px = world.floor.robot.radius_m / occ.resolution_m
        self.owner = np.full(world.n_cells, -1, dtype=np.int64)
        self.labels = np.zeros(self.crop.shape, dtype=np.uint8)
        self.trails = {r: Trail() for r in robots}
        self.colours = {r: robot_colour(i) for i, r in enumerate(robots)}

    # -- static ----------------------------------------------------------------------
    def log_static(self) -> None:
        """Blueprint, map, class colours and series styles (static: valid at every time)."""
        rec = self.rec
        rec.send_blueprint(blueprint(self.robots))
        rec.log("world/map", rr.Image(self.crop.of(map_grey(self.occ.classes)), draw_order=0.0),
                static=True)
        # opaque tints of each robot's colour: pale for its region, deeper where swept
        pale = [(0, "none", (0, 0, 0, 0))]
        strong = [(0, "uncovered", (0, 0, 0, 0))]
        for i, r in enumerate(self.robots):
            c = np.array(robot_colour(i), dtype=float)
            pale.append((i + 1, r, (*tint(c, 0.8), 255)))
            strong.append((i + 1, r, (*tint(c, 0.35), 255)))
        rec.log("world/regions", rr.AnnotationContext(pale), static=True)
        rec.log("world/coverage", rr.AnnotationContext(strong), static=True)
        for r in self.robots:
            for m in METRICS:
                rec.log(f"metrics/{m}/{r}", rr.SeriesLines(colors=[self.colours[r]], names=[r]),
                        static=True)
        rec.log("metrics/coverage_pct", rr.SeriesLines(colors=[(40, 40, 40)], names=["fleet"]),
                static=True)

    # -- per time --------------------------------------------------------------------
    def set_time(self, t_sim: float) -> None:
        self.rec.set_time(TIMELINE, duration=float(t_sim))

    def log_assignment(self, robot: str, cells: list[int]) -> None:
        """A robot's (new) region; cells nobody is given again keep their last owner."""
        if robot not in self.robots:
            return
        if cells:
            self.owner[np.asarray(cells, dtype=np.int64)] = self.robots.index(robot)
        self.labels = region_labels(self.cells_px, self.owner, self.floor_px)

    def log_regions(self) -> None:
        self.rec.log("world/regions",
                     rr.SegmentationImage(self.labels, opacity=1.0, draw_order=1.0))

    def log_coverage(self, tracker: SweepTracker) -> None:
        covered = self.crop.of(tracker.covered)
        self.rec.log("world/coverage",
                     rr.SegmentationImage(np.where(covered, self.labels, 0).astype(np.uint8),
                                          opacity=1.0, draw_order=2.0))

    def log_robots(self, poses: dict[str, np.ndarray], t_sim: float) -> None:
        """Footprints, headings and trails; ``poses`` maps a robot to rows (t, x, y, theta)
        since the last call (the last row is where it is now)."""
        for r, rows in poses.items():
            if r not in self.trails or len(rows) == 0:
                continue
            xy = self.to_view(rows[:, 1:3])
            base = f"world/robots/{r}"
            colour = self.colours[r]
            self.rec.log(f"{base}/body", rr.Points2D(xy[-1:], radii=self.radius_px,
                                                     colors=[(*colour, 150)], draw_order=4.0))
            self.rec.log(f"{base}/heading", rr.Arrows2D(
                origins=xy[-1:], vectors=heading_vectors(rows[-1:, 3], 1.5 * self.radius_px),
                colors=[(20, 20, 20)], draw_order=5.0))
            trail = self.trails[r]
            if trail.points and t_sim - trail.start_t >= TRAIL_CHUNK_S:
                last = trail.points[-1][-1:]
                trail.chunk, trail.start_t, trail.points = trail.chunk + 1, t_sim, [last]
            trail.points.append(polyline_vertices(xy))
            self.rec.log(f"{base}/trail/{trail.chunk}", rr.LineStrips2D(
                [np.concatenate(trail.points)], colors=[colour], radii=0.6, draw_order=3.0))

    def log_intent(self, robot: str, cells: list[int]) -> None:
        """The cells ``robot`` heads for, as dots at their anchors."""
        if robot not in self.trails:
            return
        cells = [c for c in cells if 0 <= c < self.world.n_cells]
        xy = self.world.to_xy(self.world.grid.anchors[cells]) if cells else np.zeros((0, 2))
        self.rec.log(f"world/robots/{robot}/next", rr.Points2D(
            self.to_view(xy), radii=0.25 * self.radius_px, colors=[self.colours[robot]],
            draw_order=4.5))

    def log_metrics(self, tracker: SweepTracker) -> None:
        self.rec.log("metrics/coverage_pct", rr.Scalars(tracker.coverage_pct))
        for r, tally in tracker.tallies.items():
            self.rec.log(f"metrics/path_length_m/{r}", rr.Scalars(tally.path_length_m))
            self.rec.log(f"metrics/turns/{r}", rr.Scalars(float(tally.turns)))
            self.rec.log(f"metrics/overlap_pct/{r}", rr.Scalars(tally.overlap_pct))

    def to_view(self, xy: np.ndarray) -> np.ndarray:
        return view_xy(self.occ, xy) - np.array([self.crop.c0, self.crop.r0], dtype=float)


def open_recording(recording_id: str, save: str | None = None,
                   grpc_url: str | None = None) -> rr.RecordingStream:
    """A recording stream writing to an .rrd file and/or a viewer's gRPC proxy."""
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id, send_properties=False)
    sinks = []
    if save:
        sinks.append(rr.FileSink(save))
    if grpc_url:
        sinks.append(rr.GrpcSink(grpc_url))
    if sinks:
        rec.set_sinks(*sinks)
    return rec
