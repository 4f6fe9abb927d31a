"""A robot lost at any moment, through the bus (issue 13, item 1): a robot's agent is
killed (SIGKILL) in each phase of a run, lockstep and paced, at a moment drawn from a
seeded generator; the others cover the floor without it: the run completes with exit 0,
99 % or more of the floor the body leaves swept (1 cm grid), no collision, no process
left.  The bundled map with the edge pass on, as ``fleet up`` runs it.

The moment is counted in trajectory batches the coordinator has journaled (one per
second of sim time), so the draw fixes the phase and roughly the sim time; in lockstep
the exact tick still depends on when the test sees the journal grow.  The in-process
twin that kills at exact ticks is ``benchmarks/bench_loss.py``.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from enum import StrEnum

import msgspec
import numpy as np
import pytest
from conftest import BUNDLED_MAP
from test_fleet_runtime import (
    check_record,
    journal_lines,
    no_process_left,
    scenario_for,
    wait_for_line,
)

from fleet.run.up import launch, stop_all

# The bundled map with 3 robots and the edge pass takes about 2,070 s of sim time:
# about 15 s of wall time in lockstep, 55 s paced at 40x.
BATCHES = 2070  # of a run without a fault (one per second of sim time)


class Phase(StrEnum):
    START = "start"  # just after every agent joined
    EARLY = "early"
    MID = "mid"
    COMPLETION = "completion"  # the cells are covered, the wall band is being swept


def kill_moment(phase: Phase, rng: np.random.Generator, makespan_batches: int) -> int:
    """The journal line (batch) after which the agent is killed; for COMPLETION, the
    batches after the coordinator says the cells are covered."""
    low, high = {Phase.START: (1, 3), Phase.EARLY: (0.05, 0.15), Phase.MID: (0.4, 0.6),
                 Phase.COMPLETION: (0, 5)}[phase]
    if phase in (Phase.START, Phase.COMPLETION):
        return int(rng.integers(low, high + 1))
    return int(rng.uniform(low, high) * makespan_batches)


def wait_journal(path, lines: int, deadline_s: float) -> None:
    t0 = time.monotonic()
    while journal_lines(path) < lines:
        assert time.monotonic() - t0 < deadline_s, f"the run never reached batch {lines}"
        time.sleep(0.005)


# Start-up and mid-sweep in lockstep, the completion tour paced; every phase in both
# modes is benchmarks/bench_faults.py's (the early phase is also the in-process kill
# test's, test_fleet_loop.py).
CASES = [(Phase.START, None), (Phase.MID, None), (Phase.COMPLETION, 40.0)]


@pytest.mark.parametrize(("phase", "speed"), CASES,
                         ids=[f"{p}-{'lockstep' if s is None else 'paced40x'}" for p, s in CASES])
def test_a_robot_lost_in_any_phase_leaves_the_floor_to_the_others(tmp_path, phase, speed):
    rng = np.random.default_rng([list(Phase).index(phase), 0 if speed is None else 1])
    victim = f"robot_{int(rng.integers(1, 4))}"
    at = kill_moment(phase, rng, BATCHES)
    out = tmp_path / "run"
    scenario = msgspec.structs.replace(
        scenario_for(out, map_path=BUNDLED_MAP, edge_pass=True), speed=speed)
    procs, _ = launch(scenario, out)
    try:
        journal = out / "journal.jsonl"
        if phase == Phase.COMPLETION:
            covered = wait_for_line(out / "coordinator.log", "cells covered", 180.0)
            assert covered is not None, "the cells were never covered"
            at += journal_lines(journal)
        wait_journal(journal, at, 180.0)
        with contextlib.suppress(ProcessLookupError):  # a run that just ended
            os.killpg(procs[victim].pid, signal.SIGKILL)
        killed_at = journal_lines(journal)
        procs["coordinator"].wait(timeout=300)
        assert procs["coordinator"].returncode == 0
        for name, p in procs.items():
            if name != victim:
                assert p.wait(timeout=30) == 0, f"{name} exited with {p.returncode}"
    finally:
        stop_all(procs)
    result = check_record(out)  # no wall overlap, centres never closer than two radii
    record = result["record"]
    # Killed before the run was over: lost; killed as it ended, the run may have
    # finished first.
    if killed_at < record["metrics"]["makespan_s"] - 2:
        assert record["params"]["lost"] == [victim]
        assert f"{victim} lost" in (out / "coordinator.log").read_text()
    assert record["completed"] is True
    assert result["fine_coverage"] >= 99.0, result["fine_coverage"]
    assert no_process_left(str(out / "scenario.json"))
