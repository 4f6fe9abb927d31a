"""The coordinator's lockstep barrier (pure): a trajectory batch is acted on only once
every intent it counts has been heard, and the policy sees those intents and nothing
newer.

Each batch carries ``seen`` (how many answers the simulator had from each robot when it
sent the batch); an intent carries its ``seq``.  The barrier holds intents and batches
in arrival order and releases the oldest batch with exactly the intents whose ``seq``
it counts; one that waited longer than a timeout is released with what has come (a
lost message must not stop the run).  A robot the batch does not count (absent from
``seen``: a ROS 2 robot, whose answers the simulator never sees) has every intent heard
so far released with it.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from fleet.bus import IntentMsg, TrajectoryMsg


@dataclass
class BatchBarrier:
    """Intents and batches in, (batch, the intents it counts) out."""

    robots: list[str]
    timeout_s: float
    heard: dict[str, int] = field(init=False)  # the highest intent seq heard per robot
    held: list[IntentMsg] = field(default_factory=list)  # newer than the batches released
    batches: deque[tuple[float, TrajectoryMsg]] = field(default_factory=deque)
    # Every intent heard (encoded): agents send their recent intents again when a
    # restarted coordinator comes back, and each is taken once.  By content, not by
    # (robot, seq): a forged intent must not shut out the real one.
    taken: set[bytes] = field(default_factory=set)
    # Robots whose agents' tokens are gone: what they did not send will not come (an
    # agent killed between its route and its intent), so a batch does not wait for it.
    gone: set[str] = field(default_factory=set)

    def __post_init__(self) -> None:
        self.heard = dict.fromkeys(self.robots, 0)

    def taken_before(self, intents: list[IntentMsg]) -> None:
        """Intents a previous coordinator took (its journal): not taken again."""
        for msg in intents:
            self.taken.add(msg.encode())
            if msg.robot in self.heard:
                self.heard[msg.robot] = max(self.heard[msg.robot], msg.seq)

    def add_intent(self, msg: IntentMsg) -> None:
        encoded = msg.encode()
        if msg.robot in self.heard and encoded not in self.taken:
            self.taken.add(encoded)
            self.heard[msg.robot] = max(self.heard[msg.robot], msg.seq)
            self.held.append(msg)

    def add_batch(self, msg: TrajectoryMsg, arrived_s: float) -> None:
        self.batches.append((arrived_s, msg))

    def counted(self, batch: TrajectoryMsg) -> bool:
        """Every intent the batch counts has been heard."""
        return all(self.heard[r] >= n for r, n in batch.seen.items()
                   if r in self.heard and r not in batch.lost and r not in self.gone)

    def late(self, now_s: float) -> bool:
        """The oldest batch has waited longer than the timeout."""
        return bool(self.batches) and now_s - self.batches[0][0] > self.timeout_s

    def release(self, now_s: float) -> tuple[TrajectoryMsg, list[IntentMsg]] | None:
        """The oldest batch and the intents it counts, once they are all in (or it is
        late); None while it waits or when there is no batch."""
        if not self.batches:
            return None
        batch = self.batches[0][1]
        if not (self.counted(batch) or self.late(now_s)):
            return None
        self.batches.popleft()
        def counted(m: IntentMsg) -> bool:
            return m.robot not in batch.seen or m.seq <= batch.seen[m.robot]

        due = [m for m in self.held if counted(m)]
        self.held = [m for m in self.held if not counted(m)]
        return batch, due
