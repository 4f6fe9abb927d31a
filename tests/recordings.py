"""Reading Rerun recordings back in tests (``rr.chunk.RrdReader``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr


def recording_contents(path: Path) -> dict[str, list[tuple[int | None, object]]]:
    """Per entity path: (sim time [ns] or None when static, first data column) rows."""
    reader = rr.chunk.RrdReader(path)
    out: dict[str, list[tuple[int | None, object]]] = {}
    for chunk in reader.stream().to_chunks():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        data = [n for n in names if batch.schema.field(n).metadata
                and batch.schema.field(n).metadata.get(b"rerun:kind") == b"data"]
        times = batch.column("sim").cast("int64").to_pylist() if "sim" in names else \
            [None] * batch.num_rows
        values = batch.column(data[0]).to_pylist() if data else [None] * batch.num_rows
        out.setdefault(chunk.entity_path, []).extend(zip(times, values, strict=True))
    return out


def last_scalar(rows: list[tuple[int | None, object]]) -> tuple[float, float]:
    """(sim time [s], value) of the latest scalar row."""
    timed = [(t, v) for t, v in rows if t is not None and v is not None]
    t, v = max(timed, key=lambda tv: tv[0])
    return t / 1e9, float(np.ravel(v)[0])
