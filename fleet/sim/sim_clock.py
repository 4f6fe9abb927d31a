"""The simulator's clock: real time, a fixed speed-up, or as fast as possible."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass
class SimClock:
    """Paces sim time against wall time.

    ``speed`` is sim seconds per wall second (1.0 real time, 10.0 ten times faster);
    None runs as fast as possible.  ``now`` and ``sleep`` are injectable for tests.
    """

    speed: float | None = 1.0
    now: Callable[[], float] = time.monotonic
    sleep: Callable[[float], None] = time.sleep
    _start: float = field(default=0.0, init=False)

    def __post_init__(self) -> None:
        if self.speed is not None and not self.speed > 0:
            raise ValueError(f"sim speed must be > 0 or 'max', got {self.speed}")
        self._start = self.now()

    def restart(self) -> None:
        self._start = self.now()

    def wait_until(self, sim_t: float) -> float:
        """Sleep until wall time has caught up with ``sim_t``; returns the sleep [s]."""
        if self.speed is None:
            return 0.0
        delay = self._start + sim_t / self.speed - self.now()
        if delay > 0:
            self.sleep(delay)
            return delay
        return 0.0

