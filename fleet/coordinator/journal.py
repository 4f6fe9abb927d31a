"""The coordinator's journal: what the policy took, appended as it goes, so that a
restarted coordinator rebuilds exactly the state the dead one had.

The policy (``fleet.coordinator.coordinator_policy``) is deterministic: its state after
a run of batches is a function of the batches and the intents taken with each.  The
journal holds those inputs, one JSON line per batch (``JournalEntry``), in the run
directory.  A line is flushed before the batch's ack is published, so every coverage
delta an ack acknowledged is on disk: ``replay`` feeds the lines to a fresh policy and
returns the last ack (to hand out again if the simulator never heard it).

A process killed while writing leaves a partial last line: it is dropped (its ack was
never sent).  Any other unreadable line is a ``JournalError``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import msgspec

from fleet.bus import AckMsg, IntentMsg, TrajectoryMsg
from fleet.coordinator.coordinator_policy import CoordinatorPolicy


class JournalError(ValueError):
    """A journal that cannot be read; the text says where and why."""


class JournalEntry(msgspec.Struct, forbid_unknown_fields=True):
    """One batch and the intents the policy took with it, in the order it took them."""

    batch: TrajectoryMsg
    intents: list[IntentMsg]


class Journal:
    """An append-only journal file; ``fresh`` empties it first (a new run)."""

    def __init__(self, path: Path, fresh: bool) -> None:
        self.path = path
        self.file = path.open("wb" if fresh else "ab")
        self.encoder = msgspec.json.Encoder()

    def append(self, batch: TrajectoryMsg, intents: list[IntentMsg]) -> None:
        """Write one entry and flush it to the operating system (a killed process
        loses nothing written)."""
        self.file.write(self.encoder.encode(JournalEntry(batch, intents)) + b"\n")
        self.file.flush()

    def close(self) -> None:
        self.file.close()


def read_journal(path: Path) -> list[JournalEntry]:
    """The journal's entries; a partial last line (the writer was killed) is dropped."""
    try:
        data = path.read_bytes()
    except OSError as e:
        raise JournalError(f"cannot read the journal {path}: {e.strerror}") from None
    lines = data.split(b"\n")
    complete, tail = lines[:-1], lines[-1]  # a finished line ends with a newline
    decoder = msgspec.json.Decoder(JournalEntry)
    entries = []
    for number, line in enumerate(complete, start=1):
        try:
            entries.append(decoder.decode(line))
        except msgspec.DecodeError as e:
            raise JournalError(f"{path}, line {number}: {e}; the journal is damaged "
                               "(resume from a copy, or start a new run)") from None
    del tail  # partial: its batch was never acknowledged
    return entries


@dataclass
class Replayed:
    """What a replay leaves: the last batch (None: empty journal), its ack, and every
    intent taken, in order."""

    last_batch: TrajectoryMsg | None
    last_ack: AckMsg | None
    intents: list[IntentMsg]


def replay(policy: CoordinatorPolicy, entries: list[JournalEntry]) -> Replayed:
    """Feed the entries to a fresh policy, as the coordinator fed them."""
    out = Replayed(None, None, [])
    for entry in entries:
        for msg in entry.intents:
            policy.on_intent(msg)
        out.intents += entry.intents
        out.last_ack = policy.on_batch(entry.batch)
        out.last_batch = entry.batch
    return out
