"""Each fault of issue 13 through the bus, with real processes, and its figures.

    python benchmarks/bench_faults.py [MAP.yaml] [--faults kill-start,freeze,...]
                                      [--victim robot_2] [--seed 0] [--out DIR]

Every run is `fleet up` as a user starts it (`fleet.run.up.supervise`: the coordinator,
the simulator and one agent process per robot on loopback, the edge pass on, 3 robots),
and the fault is done to it from outside: an agent SIGKILLed just after joining, early
(5-15 % of the run), mid-sweep (40-60 %) or in the completion (the first few batches
after the cells are covered), in lockstep and paced; an agent frozen (SIGSTOP for 10 s of
wall time, then SIGCONT, paced 20x); the coordinator SIGKILLed (the supervisor restarts
it from its journal); an agent killed before it joins (a 5 s join deadline); a body
that dies (the simulator's fault).  Moments are drawn from ``--seed``.  One markdown
row per run: the coordinator's exit code, how the run ended, the robots lost at the end,
makespan [sim s], the 1 cm coverage of the floor the lost bodies do not occupy or wall
off (``fleet.core.fine_coverage``, each body where its trajectory ends), the
simulator's contacts, the closest two robot centres ever were at one tick [m] (at
least two radii: 0.30), the processes left behind, and the wall time.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import signal
import subprocess
import tempfile
import threading
import time
from enum import StrEnum
from pathlib import Path

import numpy as np

from fleet.core.fine_coverage import fine_coverage
from fleet.core.fleet_scenario import (
    FaultSettings,
    FleetScenario,
    RobotStart,
    SimSettings,
)
from fleet.core.fleet_world import build_world, spread_start_poses
from fleet.core.footprint import RobotSpec
from fleet.core.maps import load_map
from fleet.core.run_record import read_trajectories
from fleet.run.up import supervise

REPO = Path(__file__).resolve().parents[1]
BUNDLED = REPO / "configs" / "maps" / "aws_small_house" / "aws_small_house.yaml"
PACED = 40.0  # the paced runs' speed-up over real time
DEADLINE_S = 1800.0  # wall seconds a run may take


class Fault(StrEnum):
    KILL_START = "kill-start"
    KILL_EARLY = "kill-early"
    KILL_MID = "kill-mid"
    KILL_COMPLETION = "kill-completion"
    FREEZE = "freeze"
    COORDINATOR = "coordinator"
    NEVER_JOINS = "never-joins"
    BODY_DIES = "body-dies"


# (fault, speed): kills in lockstep and paced, the freeze paced (its lease lapses in
# wall time), the rest in lockstep.
RUNS = [(f, s) for f in (Fault.KILL_START, Fault.KILL_EARLY, Fault.KILL_MID,
                         Fault.KILL_COMPLETION) for s in (None, PACED)] + [
    (Fault.FREEZE, 20.0), (Fault.COORDINATOR, None), (Fault.COORDINATOR, PACED),
    (Fault.NEVER_JOINS, None), (Fault.BODY_DIES, None)]


def journal_lines(path: Path) -> int:
    return path.read_bytes().count(b"\n") if path.exists() else 0


def wait_until(ready, deadline_s: float, what: str) -> None:
    t0 = time.monotonic()
    while not ready():
        if time.monotonic() - t0 > deadline_s:
            raise TimeoutError(what)
        time.sleep(0.01)


def pids(pattern: str) -> list[int]:
    out = subprocess.run(["pgrep", "-f", pattern], capture_output=True, text=True).stdout
    return [int(p) for p in out.split()]


def signal_part(pattern: str, sig: int) -> None:
    """Send ``sig`` to the process group of the part whose command line matches."""
    for pid in pids(pattern):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(os.getpgid(pid), sig)


def scenario_for(map_path: Path, out: Path, speed: float | None,
                 sim: SimSettings) -> FleetScenario:
    occ = load_map(map_path)
    world = build_world(occ, RobotSpec(0.15), "center")
    poses = spread_start_poses(world, 3)
    return FleetScenario(fleet=f"faults{os.getpid()}x{time.monotonic_ns() % 10**6}",
                         map=str(map_path), out=str(out), speed=speed, sim=sim,
                         robots={f"robot_{i + 1}": RobotStart(start=p)
                                 for i, p in enumerate(poses)})


def inject(fault: Fault, out: Path, victim: str, batches: int,
           rng: np.random.Generator) -> str:
    """Do ``fault`` to the running fleet in ``out``; returns when (a batch, or a note)."""
    scenario = out / "scenario.json"
    journal = out / "journal.jsonl"
    agent = f"robot_agent.cli run --scenario {scenario} --id {victim}"
    if fault == Fault.NEVER_JOINS:
        wait_until(lambda: pids(agent), 60.0, "the agent never started")
        signal_part(agent, signal.SIGKILL)
        return "at launch"
    if fault == Fault.BODY_DIES:
        return "in the scenario"
    if fault == Fault.KILL_COMPLETION:
        log = out / "coordinator.log"
        wait_until(lambda: log.exists() and "cells covered" in log.read_text(), DEADLINE_S,
                   "the cells were never covered")
        at = journal_lines(journal) + int(rng.integers(0, 6))
    else:
        low, high = {Fault.KILL_START: (1, 3), Fault.KILL_EARLY: (0.05, 0.15),
                     Fault.KILL_MID: (0.4, 0.6), Fault.FREEZE: (0.05, 0.15),
                     Fault.COORDINATOR: (0.2, 0.6)}[fault]
        at = int(rng.integers(low, high + 1)) if fault == Fault.KILL_START else \
            int(rng.uniform(low, high) * batches)
    wait_until(lambda: journal_lines(journal) >= at, DEADLINE_S, f"batch {at} never came")
    if fault == Fault.FREEZE:
        signal_part(agent, signal.SIGSTOP)
        time.sleep(10.0)  # the fault: 10 s of wall time
        signal_part(agent, signal.SIGCONT)
    elif fault == Fault.COORDINATOR:
        signal_part(f"fleet.cli coordinator --scenario {scenario}", signal.SIGKILL)
    else:
        signal_part(agent, signal.SIGKILL)
    return f"batch {at}"


def closest_centres(trajectories: dict[str, np.ndarray]) -> float:
    by_tick = [{round(t, 3): (x, y) for t, x, y, *_ in tr} for tr in trajectories.values()]
    gaps = []
    for i, a in enumerate(by_tick):
        for b in by_tick[i + 1:]:
            common = sorted(a.keys() & b.keys())
            if common:
                pa, pb = np.array([a[t] for t in common]), np.array([b[t] for t in common])
                gaps.append(float(np.hypot(*(pa - pb).T).min()))
    return min(gaps) if gaps else float("nan")


def run(map_path: Path, fault: Fault, speed: float | None, victim: str, batches: int,
        rng: np.random.Generator, out: Path) -> str:
    sim = SimSettings()
    if fault == Fault.NEVER_JOINS:
        sim = SimSettings(join_timeout_s=5.0)
    elif fault == Fault.BODY_DIES:
        sim = SimSettings(faults=[FaultSettings(robot=victim,
                                                at_s=float(rng.uniform(0.2, 0.6) * batches))])
    scenario = scenario_for(map_path, out, speed, sim)
    result: dict[str, int] = {}
    t0 = time.monotonic()
    fleet = threading.Thread(target=lambda: result.update(code=supervise(scenario, out)),
                             daemon=True)
    fleet.start()
    try:
        when = inject(fault, out, victim, batches, rng)
    except TimeoutError as e:
        when = f"not done: {e}"
    fleet.join(DEADLINE_S)
    wall = time.monotonic() - t0
    left = len(pids(str(out / "scenario.json")))
    record = json.loads((out / "run.json").read_text())
    occ = load_map(map_path)
    trajs = read_trajectories(out / "trajectories.csv")
    lost = record["params"]["lost"]
    bodies = np.array([trajs[r][-1, 1:3] for r in lost if r in trajs]).reshape(-1, 2)
    fine = fine_coverage(occ, record["robot_radius_m"], record["coverage_width_m"],
                         list(trajs.values()), bodies)
    sim_log = (out / "sim.log").read_text()
    contacts = re.findall(r"(\d+) contacts", sim_log)
    ended = re.findall(r"run over: (\w[\w ]*)", (out / "coordinator.log").read_text())
    mode = "lockstep" if speed is None else f"paced {speed:g}x"
    return (f"| {map_path.stem} | {fault} | {mode} | {victim} {when} | "
            f"{result.get('code', 'hung')} | {ended[-1] if ended else '-'} | "
            f"{', '.join(lost) or '-'} | {record['metrics']['makespan_s']:.0f} | "
            f"{fine.coverage_pct:.2f} | {contacts[-1] if contacts else '-'} | "
            f"{closest_centres(trajs):.3f} | {left} | {wall:.0f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("map", nargs="?", type=Path, default=BUNDLED)
    ap.add_argument("--faults", help="comma-separated (default: all), from: "
                    + ", ".join(f.value for f in Fault))
    ap.add_argument("--victim", default="robot_2")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, help="keep the runs here (default: a temp dir)")
    args = ap.parse_args()
    wanted = {Fault(f) for f in args.faults.split(",")} if args.faults else set(Fault)
    rng = np.random.default_rng(args.seed)
    # The run's length in batches (1 s of sim time each), from a run without a fault.
    with tempfile.TemporaryDirectory() as tmp:
        root = args.out or Path(tmp)
        clean = root / "clean"
        supervise(scenario_for(args.map, clean, None, SimSettings()), clean)
        batches = int(json.loads((clean / "run.json").read_text())["metrics"]["makespan_s"])
        print(f"{args.map.stem}: a run without a fault takes {batches} s of sim time")
        print("| map | fault | mode | when | exit | ended | lost | makespan s | "
              "1 cm coverage % of the floor the bodies leave | contacts | "
              "closest centres m | processes left | wall s |")
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for k, (fault, speed) in enumerate(RUNS):
            if fault in wanted:
                print(run(args.map, fault, speed, args.victim, batches, rng,
                          root / f"{k:02d}-{fault}"), flush=True)


if __name__ == "__main__":
    main()
