"""The fleet runtime end to end: real processes on loopback, real zenoh sessions.

Each test starts coordinator, simulator and agents as separate processes (own process
groups, a free port, multicast scouting off), waits on events with deadlines, and
stops every process it started.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest
import zenoh
from checkers import (
    colliding_points,
    continuous_coverage,
    disk_union,
    reachable_floor,
    read_csv,
    to_pixel,
)
from conftest import BUNDLED_MAP, SMALL_MAP
from fuzz_messages import bad_messages
from recordings import last_scalar, recording_contents

from fleet import bus, cli
from fleet.coordinator.coordinator_policy import CoordinatorPolicy
from fleet.coordinator.journal import read_journal, replay
from fleet.core.fine_coverage import fine_coverage
from fleet.core.fleet_scenario import (
    FleetScenario,
    RobotStart,
    SimSettings,
    load_fleet_scenario,
)
from fleet.core.fleet_world import build_world, spread_start_poses
from fleet.core.footprint import RobotSpec
from fleet.core.maps import load_map
from fleet.run.fleet_loop import run_fleet
from fleet.run.up import launch, part_commands, start_part, stop_all
from fleet.sim.simulator import SimConfig, SimRobot, Simulator

VIEW_ENTITIES = ["/world/map", "/world/regions", "/world/coverage", "/metrics/coverage_pct"]
ROBOT_ENTITIES = ["body", "heading", "trail/0"]


def check_recording(path: Path, robots: list[str], coverage_pct: float, tol: float) -> dict:
    """The recording has the view's entities; its last coverage is the record's."""
    contents = recording_contents(path)
    for entity in VIEW_ENTITIES + [f"/world/robots/{r}/{e}" for r in robots
                                   for e in ROBOT_ENTITIES]:
        assert entity in contents, f"{path} lacks {entity}"
    for m in ("path_length_m", "turns", "overlap_pct"):
        for r in robots:
            assert f"/metrics/{m}/{r}" in contents
    _t, last = last_scalar(contents["/metrics/coverage_pct"])
    assert abs(last - coverage_pct) <= tol, (last, coverage_pct)
    return contents


def scenario_for(out: Path, k: int = 3, map_path: Path = SMALL_MAP,
                 edge_pass: bool = False) -> FleetScenario:
    """A scenario for ``k`` robots spread over the map.  The runtime and fault tests
    complete the floor with lone points (``edge_pass`` False: their completion takes
    half the time); the edge pass through the bus is checked by
    ``test_fleet_up_and_the_in_process_loop_give_the_same_run`` on the small map and the
    default ``fleet up`` run."""
    occ = load_map(map_path)
    world = build_world(occ, RobotSpec(0.15), "center")
    poses = spread_start_poses(world, k)
    return FleetScenario(fleet=f"t{os.getpid()}x{time.monotonic_ns() % 10**6}",
                         map=str(map_path), out=str(out), edge_pass=edge_pass,
                         robots={f"robot_{i + 1}": RobotStart(start=p)
                                 for i, p in enumerate(poses)})


def check_record(out: Path, simulated: bool = True) -> dict:
    """The record's figures, checked: no trajectory point overlaps a wall, centres never
    closer than two radii, and (``simulated``) the simulator counted no contact; real
    robots' records know no contacts."""
    record = json.loads((out / "run.json").read_text())
    occ = load_map(record["map"])
    trajs = read_csv(out / "trajectories.csv")
    rows = np.concatenate(list(trajs.values()))
    r, c = to_pixel(occ, rows[:, 1], rows[:, 2])
    assert not colliding_points(occ, r, c, 3.0).any()
    start = next(iter(trajs.values()))[0]
    r0, c0 = to_pixel(occ, start[1:2], start[2:3])
    floor = reachable_floor(occ, (r0[0], c0[0]), 3.0, 3.0)
    coverage = 100.0 * (disk_union(occ.shape, r, c, 3.0) & floor).sum() / floor.sum()
    # On the 1 cm grid, of the floor the lost bodies (where they stand last) leave.
    bodies = np.array([trajs[b][-1, 1:3] for b in record["params"]["lost"] if b in trajs])
    fine = fine_coverage(occ, record["robot_radius_m"], record["coverage_width_m"],
                         list(trajs.values()), bodies.reshape(-1, 2)).coverage_pct
    ids = sorted(trajs)
    by_time = [{round(t, 3): (x, y) for t, x, y, _ in trajs[i]} for i in ids]
    for i in range(len(ids)):
        for j in range(i + 1, len(ids)):
            common = by_time[i].keys() & by_time[j].keys()
            gaps = [np.hypot(by_time[i][t][0] - by_time[j][t][0],
                             by_time[i][t][1] - by_time[j][t][1]) for t in common]
            assert min(gaps) >= 0.30 - 1e-4  # centres never closer than two radii
    # The simulator stops a body at contact, so the trajectories never overlap a wall or
    # each other: its contact count says whether anything was touched at all.
    contacts = record["contacts"]
    if simulated:
        assert contacts is not None and contacts["total"] == 0, contacts
    else:
        assert contacts is None and record["metrics"]["contacts"] is None
    return {"record": record, "coverage": coverage, "fine_coverage": fine}


def no_process_left(marker: str) -> bool:
    out = subprocess.run(["pgrep", "-f", marker], capture_output=True, text=True)
    return out.stdout.strip() == ""


def test_fleet_up_covers_the_floor_and_leaves_no_process(tmp_path):
    """fleet up with a live recording (--save); then fleet replay of the same record."""
    out = tmp_path / "run"
    live = tmp_path / "live.rrd"
    proc = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "up", "--robots", "3", "--map", str(SMALL_MAP),
         "--out", str(out), "--save", str(live)], capture_output=True, text=True,
        timeout=600, start_new_session=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "fleet" in proc.stdout and "run record" in proc.stdout
    result = check_record(out)
    record = result["record"]
    assert record["completed"] is True
    assert result["coverage"] >= 95.0
    assert abs(result["coverage"] - record["metrics"]["coverage_pct"]) <= 1.0
    m = record["metrics"]  # the figures against the continuous truth
    area, exact = continuous_coverage(load_map(record["map"]),
                                      list(read_csv(out / "trajectories.csv").values()),
                                      0.15, 0.3)
    assert abs(m["fine_coverage_pct"] - exact) <= 0.3 and m["floor_m2"] == pytest.approx(
        area, rel=3e-3)
    assert m["lower_bound_s"] == pytest.approx(m["floor_m2"] / (3 * 0.3 * 0.3))
    assert m["makespan_over_lower_bound"] == pytest.approx(m["makespan_s"] / m["lower_bound_s"])
    assert "makespan / T*" in proc.stdout
    assert no_process_left(str(out / "scenario.json"))
    robots = sorted(record["robots"])
    contents = check_recording(live, robots, record["metrics"]["coverage_pct"], 1e-9)
    assert all(f"/world/robots/{r}/next" in contents for r in robots)  # intents came through
    assert not (out / "recording.rrd").exists()  # --save replaces the default recording

    replayed = tmp_path / "replay.rrd"
    proc = subprocess.run([sys.executable, "-m", "fleet.cli", "replay", str(out), "--save",
                           str(replayed)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    # trajectories.csv rounds to 10 um, so the replayed figure may differ in the last digits
    check_recording(replayed, robots, record["metrics"]["coverage_pct"], 0.05)


def client(endpoint: str, deadline_s: float = 60.0):
    """A zenoh client session to the fleet's router, which may still be starting."""
    gave_up = threading.Event()
    timer = threading.Timer(deadline_s, gave_up.set)
    timer.start()
    try:
        session = bus.open_client([endpoint], gave_up, logging.getLogger("test"))
    finally:
        timer.cancel()
    assert session is not None, f"no router at {endpoint} after {deadline_s} s"
    return session


def wait_progress(endpoint: str, fleet: str, at_least_pct: float, deadline_s: float) -> bool:
    reached = threading.Event()

    def on_progress(sample):
        try:
            msg = bus.decode(sample.payload.to_bytes(), bus.ProgressMsg)
        except bus.MessageError:
            return
        if msg.coverage_pct >= at_least_pct:
            reached.set()

    with client(endpoint) as session:
        sub = session.declare_subscriber(bus.key(fleet, "progress"), on_progress)
        ok = reached.wait(deadline_s)
        sub.undeclare()
    return ok


def wait_for_line(path: Path, text: str, deadline_s: float) -> float | None:
    """Seconds until ``text`` shows up in the file, or None."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < deadline_s:
        if path.exists() and text in path.read_text():
            return time.monotonic() - t0
        time.sleep(0.05)
    return None


def journal_lines(path: Path) -> int:
    return path.read_bytes().count(b"\n") if path.exists() else 0


@pytest.mark.parametrize(("speed", "kill_at"), [(None, 60), (40.0, 40)])
def test_a_killed_coordinator_is_restarted_and_loses_nothing(tmp_path, speed, kill_at):
    """SIGKILL the coordinator (the router) of `fleet up` after ``kill_at`` batches: the
    supervisor restarts it from its journal, everyone reconnects, the run completes, and
    every batch the dead one had acknowledged is in the final coverage."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "fleet.cli", "up", "--robots", "3", "--map", str(SMALL_MAP),
           "--out", str(out), "--no-recording"]
    up = subprocess.Popen(cmd + (["--speed", str(speed)] if speed else []), text=True,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          start_new_session=True)
    journal = out / "journal.jsonl"
    try:
        deadline = time.monotonic() + 120.0
        while journal_lines(journal) < kill_at and up.poll() is None:
            assert time.monotonic() < deadline, "the run did not get under way"
            time.sleep(0.02)
        found = subprocess.run(["pgrep", "-f", f"coordinator --scenario {out}/scenario.json"],
                               capture_output=True, text=True).stdout.split()
        assert len(found) == 1
        os.kill(int(found[0]), signal.SIGKILL)
        before = journal.read_bytes()
        acknowledged = before[:before.rindex(b"\n") + 1]
        stdout, _ = up.communicate(timeout=300)
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGKILL)
    assert up.returncode == 0, stdout[-2000:]
    assert "the coordinator was killed (signal 9); restarting it" in stdout
    log = (out / "coordinator.log").read_text()
    assert "resumed from" in log and "run over: complete" in log
    entries = read_journal(journal)
    assert journal.read_bytes().startswith(acknowledged)  # appended to, never rewritten
    claimed = {c for e in read_journal_bytes(acknowledged, tmp_path) for i in e.intents
               for c in i.covered}
    scenario = load_fleet_scenario(out / "scenario.json")  # the policy as it was made
    first = scenario.start(scenario.robot_ids[0])
    world = build_world(load_map(SMALL_MAP), scenario.robot, (first[0], first[1]))
    final = CoordinatorPolicy(world, scenario.robot_ids,
                              {r: scenario.start(r) for r in scenario.robot_ids},
                              scenario.method, scenario.max_sim_s)
    replay(final, entries)
    record = json.loads((out / "run.json").read_text())
    assert claimed and final.book.covered[sorted(claimed)].all()
    assert record["metrics"]["cell_coverage_pct"] == 100.0
    result = check_record(out)
    assert result["record"]["completed"] is True
    assert result["coverage"] >= 95.0
    assert no_process_left(str(out / "scenario.json"))


def test_a_frozen_agent_is_lost_then_takes_part_again(tmp_path):
    """SIGSTOP robot_2's agent for 10 s of a paced run (20x), then SIGCONT: its token lapses
    and its work goes to the others; when it wakes it reconnects, the coordinator splits
    the remaining work with it again, and it starts afresh (the coverage fetched anew)
    and drives on; the run completes without a collision."""
    out = tmp_path / "run"
    scenario = msgspec.structs.replace(scenario_for(out), speed=20.0)
    procs, _ = launch(scenario, out)
    try:
        deadline = time.monotonic() + 120.0
        while journal_lines(out / "journal.jsonl") < 20:  # 20 s of sim time
            assert time.monotonic() < deadline, "the run did not get under way"
            time.sleep(0.02)
        os.killpg(procs["robot_2"].pid, signal.SIGSTOP)
        frozen_at = time.monotonic()
        lost = wait_for_line(out / "coordinator.log", "robot_2 lost", 8.0)
        assert lost is not None, "robot_2 was not counted lost while frozen"
        time.sleep(max(10.0 - (time.monotonic() - frozen_at), 0.0))  # the fault: 10 s
        os.killpg(procs["robot_2"].pid, signal.SIGCONT)
        back = wait_for_line(out / "coordinator.log", "robot_2 rejoined", 30.0)
        assert back is not None, "robot_2 did not take part again"
        procs["coordinator"].wait(timeout=300)
        assert procs["coordinator"].returncode == 0
        check_rejoined_and_drove(out, "robot_2")
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(procs["robot_2"].pid, signal.SIGCONT)
        stop_all(procs)
    assert no_process_left(str(out / "scenario.json"))


def check_rejoined_and_drove(out: Path, robot: str) -> None:
    """The run of a robot that was lost and came back: complete, nobody lost in the end,
    >= 95 % (no wall overlap, centres never closer than two radii), and the robot drove
    more than 1 m after it rejoined."""
    assert "counted as lost and back" in (out / f"{robot}.log").read_text()
    result = check_record(out)
    record = result["record"]
    assert record["completed"] is True and record["params"]["lost"] == []
    assert result["coverage"] >= 95.0
    rejoined_t = float(re.search(rf"t=([0-9.]+) {robot} rejoined",
                                 (out / "coordinator.log").read_text()).group(1))
    trajectory = read_csv(out / "trajectories.csv")[robot]
    after = trajectory[trajectory[:, 0] > rejoined_t]
    assert np.hypot(*np.diff(after[:, 1:3], axis=0).T).sum() > 1.0  # it drives again


def read_journal_bytes(data: bytes, tmp_path: Path):
    path = tmp_path / "acknowledged.jsonl"
    path.write_bytes(data)
    return read_journal(path)


def test_an_agent_that_never_joins_counts_as_lost(tmp_path):
    """robot_3's agent is killed the moment it starts, long before it could join: after
    the scenario's join deadline its robot counts as lost (its body an obstacle where
    it stands), and the other two cover the floor."""
    out = tmp_path / "run"
    scenario = msgspec.structs.replace(scenario_for(out),
                                       sim=SimSettings(join_timeout_s=5.0))
    procs, _ = launch(scenario, out)
    try:
        os.killpg(procs["robot_3"].pid, signal.SIGKILL)
        procs["coordinator"].wait(timeout=300)
        assert procs["coordinator"].returncode == 0
        assert "agents robot_3 did not join in 5 s" in (out / "sim.log").read_text()
        assert "robot_3 lost" in (out / "coordinator.log").read_text()
        result = check_record(out)
        assert result["record"]["completed"] is True
        assert result["record"]["params"]["lost"] == ["robot_3"]
        assert result["record"]["params"]["sim"]["join_timeout_s"] == 5.0
        assert result["coverage"] >= 95.0
    finally:
        stop_all(procs)
    assert no_process_left(str(out / "scenario.json"))


GARBAGE = [b"", b"\x00\xff", b"[1,2,3]", b'{"schema": 2, "type": "route", "robot": "robot_1"}',
           b'{"schema": 9}', json.dumps({"schema": 2, "type": "done", "reason": 3}).encode(),
           json.dumps({"schema": 2, "type": "route", "robot": "robot_1", "seq": 1,
                       "route_id": 1, "waypoints": [[1e12, 0.0]]}).encode()]


PEOPLE = Path(__file__).resolve().parents[1] / "configs" / "people_crossing.yaml"


def test_people_crossing_the_bundled_map(tmp_path):
    """Two people walk loops across the bundled map (``configs/people_crossing.yaml``)
    while `fleet up` sweeps it with 3 robots through the bus: the run completes, covers
    98 % or more of the floor on the 1 cm grid, and no body touches a person, a wall or
    another robot (the simulator's contacts in the record; the trajectories checked
    against the walls and each other as well)."""
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "up", "--config", str(PEOPLE), "--out", str(out),
         "--no-recording"], capture_output=True, text=True, timeout=600,
        start_new_session=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = check_record(out)
    record = result["record"]
    assert len(record["params"]["sim"]["obstacles"]) == 2
    assert record["completed"] is True
    assert result["fine_coverage"] >= 98.0
    assert record["contacts"] == {"total": 0, "listed": {"wall": 0, "robot": 0, "obstacle": 0},
                                  "first": []}
    assert record["metrics"]["contacts"] == 0
    assert "contacts: none" in proc.stdout
    assert no_process_left(str(out / "scenario.json"))


def every_part_exits_cleanly(procs: dict) -> None:
    """The coordinator ends the run with exit 0, and every other part exits 0 after it."""
    procs["coordinator"].wait(timeout=300)
    assert procs["coordinator"].returncode == 0
    for name, p in procs.items():
        assert p.wait(timeout=30) == 0, f"{name} exited with {p.returncode}"


def run_to_end(scenario: FleetScenario, out: Path, view_args=None, during=None,
               at_pct: float = 5.0) -> dict:
    """Launch a fleet, call ``during(endpoint)`` once it is under way (``at_pct`` covered),
    wait for the end."""
    procs, endpoint = launch(scenario, out, view_args)
    try:
        if during is not None:
            assert wait_progress(endpoint, scenario.fleet, at_pct, 180.0)
            during(endpoint)
        every_part_exits_cleanly(procs)
    finally:
        stop_all(procs)
    return procs


def test_garbage_is_dropped_and_changes_nothing(tmp_path):
    """10,000 seeded bad messages (tests/fuzz_messages.py: random bytes, wrong types,
    out-of-range ids and cells, huge arrays, unknown fields, old schemas, NaN poses,
    other robots' keys) and a few hand-written ones on every key are logged and dropped
    by every process, an intent forged in robot_1's name claiming the whole floor is
    refused, and the run ends as a clean run of the same scenario does.  The
    viewer feed joins mid-run (it catches up from the coordinator's history) and sees
    the garbage too.  The clean run is the in-process loop: lockstep makes both the
    same, to the tick (this is also the bundled map's check that the bus and one process
    give the same run)."""
    out = tmp_path / "run"
    scenario = scenario_for(out, k=2, map_path=BUNDLED_MAP)  # long enough to join late
    f = scenario.fleet
    keys = [*(bus.robot_key(f, "robot_1", kind) for kind in ("route", "event", "state")),
            bus.robot_key(f, "robot_2", "intent"), bus.key(f, "coverage", "map"),
            bus.assign_key(f, "robot_1"), bus.key(f, "progress"), bus.key(f, "done"),
            bus.key(f, "sim", "trajectory"), bus.key(f, "sim", "ack")]
    n_cells = build_world(load_map(BUNDLED_MAP), scenario.robot, "center").n_cells
    fuzz = list(bad_messages(np.random.default_rng(11), f, scenario.robot_ids, n_cells,
                             10_000))
    for_coordinator = sum(1 for key, _ in fuzz if key.endswith(("/intent", "/trajectory")))
    late = tmp_path / "late.rrd"
    viewer: list[subprocess.Popen] = []

    def join_and_publish_garbage(endpoint: str) -> None:
        block = zenoh.CongestionControl.BLOCK  # every message arrives

        def publish_fuzz() -> None:
            with client(endpoint) as session:
                for key, payload in fuzz:
                    session.put(key, payload, congestion_control=block)

        # The fuzz from as early as the run is under way, while the viewer joins: all of
        # it must be in before the run ends (a faster fleet once ended before the last
        # of it came, under load).
        fuzzer = threading.Thread(target=publish_fuzz)
        fuzzer.start()
        with (out / "viewer.log").open("w") as log:
            viewer.append(subprocess.Popen(
                [sys.executable, "-m", "fleet.cli", "view", "--scenario",
                 str(out / "scenario.json"), "--connect", endpoint, "--save", str(late)],
                stdout=log, stderr=subprocess.STDOUT, start_new_session=True))
        assert wait_for_line(out / "viewer.log", "viewer recording", 120.0) is not None
        with client(endpoint) as session:
            for key in keys:
                for payload in GARBAGE:
                    session.put(key, payload, congestion_control=block)
            # Well formed, in robot_1's name on its key: the whole floor covered.
            forged = bus.IntentMsg(robot="robot_1", seq=1, tick=0, cell=0, mode="idle",
                                   x=-50.0, y=-50.0, covered=list(range(n_cells)))
            session.put(bus.robot_key(f, "robot_1", "intent"), forged.encode(),
                        congestion_control=block)
        fuzzer.join()

    try:
        procs = run_to_end(scenario, out, during=join_and_publish_garbage, at_pct=0.5)
        assert viewer[0].wait(timeout=60) == 0
    finally:
        stop_all(dict(enumerate(viewer)))
    logs = "".join((out / f"{n}.log").read_text() for n in [*procs, "viewer"])
    assert "dropped a message" in (out / "viewer.log").read_text()
    assert "Traceback" not in logs
    dropped = (out / "coordinator.log").read_text().count("dropped a message")
    assert dropped == for_coordinator + 2 * len(GARBAGE)  # every one seen, every one dropped
    for part in ("coordinator", "robot_2"):  # the forged intent, refused by both
        assert (out / f"{part}.log").read_text().count("refused an intent of robot_1") == 1
    record = check_record(out)["record"]
    assert record["completed"] is True
    check_recording(late, sorted(record["robots"]), record["metrics"]["coverage_pct"], 1e-9)
    assert_same_run_in_process(scenario, out)


def test_ctrl_c_stops_every_process_and_keeps_the_record(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "fleet.cli", "up", "--robots", "2", "--map", str(SMALL_MAP),
         "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True)
    try:
        assert wait_for_line(out / "coordinator.log", "coordinator ready", 120.0) is not None
        assert wait_for_line(out / "sim.log", "tick 2000", 120.0) is not None
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal sends
        t0 = time.monotonic()
        _, stderr = proc.communicate(timeout=60)
        stopping_s = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode != 0  # interrupted, not complete
    # the parts' grace (15 s) and the recording's budget (5 s) bound the stop
    assert stopping_s < 15.0 + cli.INTERRUPTED_RECORDING_S + 5.0
    record = json.loads((out / "run.json").read_text())
    assert record["completed"] is False
    assert (out / "trajectories.csv").stat().st_size > 1000
    assert no_process_left(str(out / "scenario.json"))
    # the default recording is rebuilt from what was recorded, unless that takes longer
    # than its budget (a loaded machine), which the terminal says
    if (out / "recording.rrd").exists():
        check_recording(out / "recording.rrd", sorted(record["robots"]),
                        record["metrics"]["coverage_pct"], 0.05)
    else:
        assert "recording skipped (build it with `fleet replay" in stderr


@pytest.mark.parametrize("bad", ["missing", "broken"])
def test_bad_scenario_is_a_clean_error(tmp_path, bad):
    path = tmp_path / "scenario.json"
    if bad == "broken":
        path.write_text("{not json")
    proc = subprocess.run([sys.executable, "-m", "fleet.cli", "coordinator", "--scenario",
                           str(path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "scenario" in proc.stderr and "Traceback" not in proc.stderr


# The small map with the edge pass; the bundled map (2 robots, lone points) is the
# garbage test's clean run.  One robot on the bundled map took 16-25 s of the suite and
# showed nothing the others do not.
@pytest.mark.parametrize("k", [1, 3], ids=["turtlebot3_world-1", "turtlebot3_world-3"])
def test_fleet_up_and_the_in_process_loop_give_the_same_run(tmp_path, k):
    """One loop, one policy: through the bus (one process per part) and in one process,
    the same scenario gives the same trajectories and makespan, to the tick."""
    out = tmp_path / "run"
    scenario = scenario_for(out, k=k, map_path=SMALL_MAP, edge_pass=True)
    run_to_end(scenario, out)
    assert_same_run_in_process(scenario, out)


def test_agents_on_the_body_link_give_the_same_run(tmp_path):
    """Every agent also on the simulator's body link (``--body-listen``, ``--body``):
    events and routes go there, the rest through the coordinator, and in lockstep the
    run is still the in-process loop's, to the tick."""
    out = tmp_path / "run"
    out.mkdir()
    scenario = scenario_for(out, k=3, map_path=SMALL_MAP, edge_pass=True)
    path = out / "scenario.json"
    scenario.save(path)
    body = f"tcp/127.0.0.1:{bus.free_port()}"
    parts = part_commands(path, scenario, f"tcp/127.0.0.1:{bus.free_port()}")
    parts["sim"] += ["--body-listen", body]
    for r in scenario.robot_ids:
        parts[r] += ["--body", body]
    procs = {}
    try:
        for name, cmd in parts.items():
            procs[name] = start_part(name, cmd, out)
        every_part_exits_cleanly(procs)
    finally:
        stop_all(procs)
    assert "the robots' body link listens on " + body in (out / "sim.log").read_text()
    assert_same_run_in_process(scenario, out)


def assert_same_run_in_process(scenario: FleetScenario, out: Path) -> None:
    """The run record in ``out`` is the in-process loop's run of ``scenario``."""
    record = json.loads((out / "run.json").read_text())
    bus_rows = read_csv(out / "trajectories.csv")
    occ = load_map(scenario.map)
    world = build_world(occ, scenario.robot, scenario.start(scenario.robot_ids[0])[:2])
    starts = {r: scenario.start(r) for r in scenario.robot_ids}
    sim = Simulator(occ, {r: SimRobot(scenario.robot_radius_m) for r in starts}, SimConfig())
    result = run_fleet(world, sim, starts, seed=scenario.seed, edge_pass=scenario.edge_pass)
    assert result.completed and record["completed"]
    assert record["metrics"]["makespan_s"] == pytest.approx(result.makespan_s, abs=1e-6)
    for r in starts:
        assert bus_rows[r].shape == result.trajectories[r].shape
        # trajectories.csv keeps 10 um and 1e-6 s
        assert np.abs(bus_rows[r] - result.trajectories[r]).max() < 2e-5


def test_a_paced_run_completes(tmp_path):
    """--speed 40: the simulator keeps to 40x real time without waiting for agents;
    their answers take effect when they arrive, and the run still completes."""
    out = tmp_path / "run"
    scenario = msgspec.structs.replace(scenario_for(out, k=2), speed=40.0)
    t0 = time.monotonic()
    run_to_end(scenario, out)
    result = check_record(out)
    makespan = result["record"]["metrics"]["makespan_s"]
    assert result["record"]["completed"] is True
    assert result["coverage"] >= 95.0
    assert time.monotonic() - t0 >= makespan / 40.0  # paced, not as fast as it goes
    sim_log = (out / "sim.log").read_text()
    assert "no answer" not in sim_log
