"""A partitioned robot (issue 13, item 4): robot_2's agent runs in a network namespace
of its own, joined to the others by a veth pair, and talks to the coordinator over
TCP across it, as an agent on another host would; taking the link down cuts it off,
taking it up again lets it back.

Needs root (network namespaces); skipped with the reason where they are not permitted.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import time
from pathlib import Path

import msgspec
import pytest
from test_fleet_runtime import (
    check_rejoined_and_drove,
    journal_lines,
    no_process_left,
    scenario_for,
    wait_for_line,
)

from fleet import bus
from fleet.run.up import part_commands, start_part, stop_all

CUT_S = 10.0  # how long the link stays down [wall s]


def ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True)


@contextlib.contextmanager
def namespace_with_link():
    """A network namespace joined to this one by a veth pair: (namespace, host-side
    link, host-side address)."""
    tag = f"{os.getpid() % 10000}"
    ns, host_end, ns_end = f"fleetp{tag}", f"fpa{tag}", f"fpb{tag}"
    subnet = 16 + os.getpid() % 200
    host_ip, ns_ip = f"10.231.{subnet}.1", f"10.231.{subnet}.2"
    made = ip("netns", "add", ns)
    if made.returncode != 0:
        pytest.skip(f"network namespaces are not permitted here: {made.stderr.strip()}")
    try:
        for cmd in (["link", "add", host_end, "type", "veth", "peer", "name", ns_end],
                    ["link", "set", ns_end, "netns", ns],
                    ["addr", "add", f"{host_ip}/30", "dev", host_end],
                    ["link", "set", host_end, "up"],
                    ["netns", "exec", ns, "ip", "addr", "add", f"{ns_ip}/30", "dev", ns_end],
                    ["netns", "exec", ns, "ip", "link", "set", ns_end, "up"],
                    ["netns", "exec", ns, "ip", "link", "set", "lo", "up"]):
            done = ip(*cmd)
            assert done.returncode == 0, f"ip {' '.join(cmd)}: {done.stderr}"
        yield ns, host_end, host_ip
    finally:
        ip("link", "del", host_end)  # takes its peer with it
        ip("netns", "del", ns)


def test_a_partitioned_agent_is_lost_then_takes_part_again(tmp_path):
    """robot_2's link is down for 10 s of a paced run (20x): its token lapses at the
    coordinator, its work goes to the others and its body stays an obstacle; when the
    link is back its session reconnects across the veth pair, the coordinator splits the
    remaining work with it again, and it drives on; the run completes with no collision
    and no process left."""
    out = tmp_path / "run"
    out.mkdir()
    with namespace_with_link() as (ns, host_end, host_ip):
        scenario = msgspec.structs.replace(scenario_for(out), speed=20.0)
        path = out / "scenario.json"
        scenario.save(path)
        port = bus.free_port()
        parts = part_commands(path, scenario, f"tcp/127.0.0.1:{port}")
        parts["coordinator"][parts["coordinator"].index("--listen") + 1] = f"tcp/0.0.0.0:{port}"
        victim = parts["robot_2"]
        victim[victim.index("--connect") + 1] = f"tcp/{host_ip}:{port}"  # across the link
        parts["robot_2"] = ["ip", "netns", "exec", ns, *victim]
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
            procs["coordinator"].wait(timeout=300)
            assert procs["coordinator"].returncode == 0
            for name, p in procs.items():
                assert p.wait(timeout=30) == 0, f"{name} exited with {p.returncode}"
        finally:
            ip("link", "set", host_end, "up")
            stop_all(procs)
    check_rejoined_and_drove(out, "robot_2")
    assert no_process_left(str(Path(out) / "scenario.json"))
