"""A partitioned robot (issue 13, item 4): robot_2's agent runs in a network namespace
of its own, joined to the others by a veth pair, and talks to the coordinator over
TCP across it, as an agent on another host would; taking the link down cuts it off,
taking it up again lets it back.  Without a body link its base (in the simulator) is
cut off with it; with one (a second pair, never cut: the wiring inside a robot) it
sweeps on by itself.

Needs root (network namespaces); skipped with the reason where they are not permitted.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest
from checkers import read_csv
from test_fleet_runtime import (
    check_record,
    check_rejoined_and_drove,
    every_part_exits_cleanly,
    journal_lines,
    no_process_left,
    scenario_for,
    wait_for_line,
)

from fleet import bus
from fleet.coordinator.coordinator_policy import CoordinatorPolicy
from fleet.coordinator.journal import read_journal, replay
from fleet.core.fleet_world import build_world
from fleet.core.maps import load_map
from fleet.run.up import part_commands, start_part, stop_all

CUT_S = 10.0  # how long the link stays down [wall s]


def ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True)


@contextlib.contextmanager
def namespace_with_links(n: int = 1):
    """A network namespace joined to this one by ``n`` veth pairs: (namespace, [(host-side
    link, host-side address)] one per pair)."""
    tag = f"{os.getpid() % 10000}"
    ns = f"fleetp{tag}"
    subnet = 16 + os.getpid() % 200
    made = ip("netns", "add", ns)
    if made.returncode != 0:
        pytest.skip(f"network namespaces are not permitted here: {made.stderr.strip()}")
    links = []
    try:
        for i in range(n):
            host_end, ns_end = f"fpa{tag}x{i}", f"fpb{tag}x{i}"
            host_ip, ns_ip = f"10.231.{subnet}.{4 * i + 1}", f"10.231.{subnet}.{4 * i + 2}"
            links.append((host_end, host_ip))
            for cmd in (["link", "add", host_end, "type", "veth", "peer", "name", ns_end],
                        ["link", "set", ns_end, "netns", ns],
                        ["addr", "add", f"{host_ip}/30", "dev", host_end],
                        ["link", "set", host_end, "up"],
                        ["netns", "exec", ns, "ip", "addr", "add", f"{ns_ip}/30", "dev",
                         ns_end],
                        ["netns", "exec", ns, "ip", "link", "set", ns_end, "up"]):
                done = ip(*cmd)
                assert done.returncode == 0, f"ip {' '.join(cmd)}: {done.stderr}"
        assert ip("netns", "exec", ns, "ip", "link", "set", "lo", "up").returncode == 0
        yield ns, links
    finally:
        for host_end, _ in links:
            ip("link", "del", host_end)  # takes its peer with it
        ip("netns", "del", ns)


def cut_off_commands(out: Path, scenario, ns: str, fleet_ip: str,
                     body_ip: str | None = None) -> dict[str, list[str]]:
    """The parts of a run whose robot_2 agent runs in ``ns``, reaching the coordinator
    at ``fleet_ip`` (and, with ``body_ip``, the simulator's body link there)."""
    path = out / "scenario.json"
    scenario.save(path)
    port = bus.free_port()
    parts = part_commands(path, scenario, f"tcp/127.0.0.1:{port}")
    parts["coordinator"][parts["coordinator"].index("--listen") + 1] = f"tcp/0.0.0.0:{port}"
    victim = parts["robot_2"]
    victim[victim.index("--connect") + 1] = f"tcp/{fleet_ip}:{port}"  # across the link
    if body_ip is not None:
        body_port = bus.free_port()
        parts["sim"] += ["--body-listen", f"tcp/{body_ip}:{body_port}"]
        victim += ["--body", f"tcp/{body_ip}:{body_port}"]
    parts["robot_2"] = ["ip", "netns", "exec", ns, *victim]
    return parts


def test_a_partitioned_agent_is_lost_then_takes_part_again(tmp_path):
    """robot_2's link is down for 10 s of a paced run (20x): its token lapses at the
    coordinator, its work goes to the others and its body stays an obstacle; when the
    link is back its session reconnects across the veth pair, the coordinator splits the
    remaining work with it again, and it drives on; the run completes with no collision
    and no process left."""
    out = tmp_path / "run"
    out.mkdir()
    with namespace_with_links() as (ns, [(host_end, host_ip)]):
        scenario = msgspec.structs.replace(scenario_for(out), speed=20.0)
        parts = cut_off_commands(out, scenario, ns, host_ip)
        procs = {}
        try:
            for name, cmd in parts.items():
                procs[name] = start_part(name, cmd, out)
            deadline = time.monotonic() + 120.0
            while journal_lines(out / "journal.jsonl") < 20:  # 20 s of sim time
                assert time.monotonic() < deadline, "the run did not get under way"
                time.sleep(0.02)
            assert ip("link", "set", host_end, "down").returncode == 0
            cut_at = time.monotonic()
            assert wait_for_line(out / "coordinator.log", "robot_2 lost", 10.0) is not None, \
                "robot_2 was not counted lost while cut off"
            time.sleep(max(CUT_S - (time.monotonic() - cut_at), 0.0))  # the fault itself
            assert ip("link", "set", host_end, "up").returncode == 0
            assert wait_for_line(out / "coordinator.log", "robot_2 rejoined", 60.0) is not None, \
                "robot_2 did not take part again"
            every_part_exits_cleanly(procs)
        finally:
            ip("link", "set", host_end, "up")
            stop_all(procs)
    check_rejoined_and_drove(out, "robot_2")
    assert no_process_left(str(Path(out) / "scenario.json"))


def test_a_partitioned_robot_sweeps_on_and_its_claims_are_merged(tmp_path):
    """robot_2's agent reaches its base over a body link of its own (as inside a real
    robot) and the fleet over another: with the fleet's link down for 10 s of a paced
    run (20x: 200 s of sim time) the robot is not counted lost; it sweeps on from what
    it knew while its peers hold its last claims, and when the link is back it sends
    every claim it made meanwhile.  The coordinator takes them all (none refused, their
    cells in the final coverage); the run completes with no collision, no process left."""
    out = tmp_path / "run"
    out.mkdir()
    journal = out / "journal.jsonl"
    with namespace_with_links(2) as (ns, [(fleet_end, fleet_ip), (_, body_ip)]):
        scenario = msgspec.structs.replace(scenario_for(out), speed=20.0)
        parts = cut_off_commands(out, scenario, ns, fleet_ip, body_ip)
        procs = {}
        try:
            for name, cmd in parts.items():
                procs[name] = start_part(name, cmd, out)
            deadline = time.monotonic() + 120.0
            while journal_lines(journal) < 20:  # 20 s of sim time
                assert time.monotonic() < deadline, "the run did not get under way"
                time.sleep(0.02)
            assert ip("link", "set", fleet_end, "down").returncode == 0
            cut_at = time.monotonic()
            assert wait_for_line(out / "robot_2.log", "cut off from the coordinator",
                                 10.0) is not None, "robot_2 never noticed the cut"
            alone_t = journal_lines(journal)  # a batch a sim second: its lease has lapsed
            time.sleep(max(CUT_S - (time.monotonic() - cut_at), 0.0))  # the fault itself
            back_t = journal_lines(journal)
            assert ip("link", "set", fleet_end, "up").returncode == 0
            assert wait_for_line(out / "robot_2.log", "the coordinator is back", 60.0) \
                is not None, "robot_2 did not reach the coordinator again"
            every_part_exits_cleanly(procs)
        finally:
            ip("link", "set", fleet_end, "up")
            stop_all(procs)
    log = (out / "coordinator.log").read_text()
    assert "robot_2 lost" not in log and "refused an intent of robot_2" not in log
    assert "robot_2 out of touch, driving on" in log and "robot_2 in touch again" in log
    result = check_record(out)
    assert result["record"]["completed"] is True and result["record"]["params"]["lost"] == []
    assert result["coverage"] >= 95.0
    # Cut off from the lease's lapse (3 s of wall time) until the link was back, the
    # robot swept on, and what it claimed then reached the coordinator.
    alone = (alone_t + 5.0, back_t - 5.0)
    trajectory = read_csv(out / "trajectories.csv")["robot_2"]
    moving = trajectory[(trajectory[:, 0] > alone[0]) & (trajectory[:, 0] < alone[1])]
    driven_m = np.hypot(*np.diff(moving[:, 1:3], axis=0).T).sum()
    assert driven_m > 5.0, f"robot_2 drove {driven_m:.1f} m while cut off"
    entries = read_journal(journal)
    dt_s = scenario.sim.dt_s
    claims = [i for e in entries for i in e.intents if i.robot == "robot_2"
              and alone[0] < i.tick * dt_s < alone[1]]
    cells = sorted({c for i in claims for c in i.covered})
    assert len(claims) >= 5 and cells, f"{len(claims)} claims of robot_2 while cut off"
    first = scenario.start(scenario.robot_ids[0])
    world = build_world(load_map(scenario.map), scenario.robot, (first[0], first[1]))
    final = CoordinatorPolicy(world, scenario.robot_ids,
                              {r: scenario.start(r) for r in scenario.robot_ids},
                              scenario.method, scenario.max_sim_s)
    replay(final, entries)
    assert final.book.covered[cells].all()
    assert no_process_left(str(Path(out) / "scenario.json"))
