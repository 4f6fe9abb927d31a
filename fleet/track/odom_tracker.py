"""Trajectory rows from real robots' odometry (pure: poses in, batches out).

The coordinator hears a fleet's trajectories in batches of rows taken at the control
period, every robot at the same instants (``fleet.bus.TrajectoryMsg``).  Real robots'
readings come when they come; this tracker keeps each robot's newest map pose and, on
the fleet's clock (the readings' stamps, from the first one heard), writes a row for
every robot at each control period the newest stamp has passed.  A robot not heard yet
stands on its start.  The batches count no agents' answers (``seen`` is empty: nothing
here waits for them).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from fleet.bus import TrajectoryMsg
from fleet.sim.lockstep import TRAJECTORY_BATCH_TICKS


@dataclass
class OdomTracker:
    """Each robot's newest pose; rows and batches on the fleet's clock."""

    starts: dict[str, tuple[float, float, float]]
    dt_s: float = 0.05
    batch_ticks: int = TRAJECTORY_BATCH_TICKS
    t0: float | None = None  # stamp of the first reading heard [s]
    newest_s: float = 0.0  # fleet time of the newest reading [s]
    tick: int = 0  # rows written so far
    latest: dict[str, tuple[float, float, float]] = field(init=False)
    rows: dict[str, list[tuple[float, float, float, float]]] = field(init=False)

    def __post_init__(self) -> None:
        self.latest = dict(self.starts)
        self.rows = {r: [] for r in sorted(self.starts)}

    def on_pose(self, robot: str, stamp_s: float, pose: tuple[float, float, float]) -> None:
        """A robot's map pose at a reading stamped ``stamp_s`` [s]."""
        if robot not in self.latest:
            return
        if self.t0 is None:
            self.t0 = stamp_s
        self.latest[robot] = pose
        self.newest_s = max(self.newest_s, stamp_s - self.t0)

    def advance(self, lost: list[str]) -> list[TrajectoryMsg]:
        """Rows up to the newest reading; the batches that filled (``lost``: robots the
        fleet has lost, for the coordinator)."""
        out = []
        while self.t0 is not None and self.tick * self.dt_s <= self.newest_s + 1e-9:
            t = self.tick * self.dt_s
            for r in self.rows:
                x, y, theta = self.latest[r]
                self.rows[r].append((t, x, y, theta))
            self.tick += 1
            if self.tick % self.batch_ticks == 0:
                out.append(self.take_batch(lost))
        return out

    def take_batch(self, lost: list[str], final: bool = False) -> TrajectoryMsg:
        msg = TrajectoryMsg(tick=self.tick, rows=self.rows, final=final, seen={},
                            lost=sorted(lost))
        self.rows = {r: [] for r in self.rows}
        return msg
