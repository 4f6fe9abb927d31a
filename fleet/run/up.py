"""`fleet up`: start coordinator, simulator and one agent per robot; supervise them.

Every part is a separate OS process started with ``subprocess`` (never a fork after a
zenoh session exists), each in its own session (process group).  The supervisor
follows the run on the bus (progress messages) and stops every process when the
coordinator has finished, on Ctrl-C, or when any part fails.  A coordinator killed by a
signal is started again with ``--resume``: it replays the run's journal and the others
reconnect to it.  No process outlives it.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from fleet import bus
from fleet.core.fleet_scenario import FleetScenario

log = logging.getLogger("fleet.up")
VIEWER_FINISH_S = 60.0  # after the coordinator is done, the viewer feed logs its backlog
COORDINATOR_RESTARTS = 3  # a coordinator that keeps dying ends the run


def part_commands(scenario_path: Path, scenario: FleetScenario, endpoint: str,
                  view_args: list[str] | None = None, real_robots: bool = False,
                  tls_dir: Path | None = None) -> dict[str, list[str]]:
    """The command line of every part; ``view_args`` (e.g. ``["--save", "a.rrd"]``) adds
    the viewer feed; ``real_robots``: the robots are ROS 2 robots out there, followed by
    the tracker instead of simulated; ``tls_dir``: every part shows its own certificate
    from there (a fleet on mutual TLS)."""
    py = sys.executable
    world = ["track"] if real_robots else ["sim"]
    parts = {"coordinator": [py, "-m", "fleet.cli", "coordinator", "--scenario",
                             str(scenario_path), "--listen", endpoint],
             world[0]: [py, "-m", "fleet.cli", *world, "--scenario", str(scenario_path),
                        "--connect", endpoint]}
    # ROS 2 robots (scenario ``ros2``): each agent drives its robot on ROS 2 topics; in
    # lockstep on the simulator's clock, paced on the wall clock as on real robots.
    ros = []
    if scenario.ros2 is not None:
        lockstep = scenario.speed is None and not real_robots
        ros = ["--robot", "ros2", *(["--sim-time"] if lockstep else [])]
    for r in scenario.robot_ids:
        parts[r] = [py, "-m", "robot_agent.cli", "run", "--scenario", str(scenario_path),
                    "--id", r, "--connect", endpoint, *ros]
    if view_args:
        parts["viewer"] = [py, "-m", "fleet.cli", "view", "--scenario", str(scenario_path),
                           "--connect", endpoint, *view_args]
    if tls_dir is not None:
        parts = {name: [*cmd, "--tls", str(tls_dir)] for name, cmd in parts.items()}
    return parts


def stop_all(procs: dict[str, subprocess.Popen], grace_s: float = 15.0) -> None:
    """SIGTERM every part's process group, then SIGKILL what is still there after
    ``grace_s`` (the coordinator needs a few seconds to write the run record)."""
    for p in procs.values():
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for p in procs.values():
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(max(deadline - time.monotonic(), 0.01))
    for p in procs.values():
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)
        p.wait()


def resume_command(out: Path, endpoint: str, tls_dir: Path | None = None) -> list[str]:
    """The command line of a coordinator that takes over the run in ``out``."""
    return [sys.executable, "-m", "fleet.cli", "coordinator", "--resume", str(out),
            "--listen", endpoint, *(["--tls", str(tls_dir)] if tls_dir is not None else [])]


def start_part(name: str, cmd: list[str], out: Path, append: bool = False
               ) -> subprocess.Popen:
    """Start one part in its own session, logging to ``out/<name>.log``."""
    env = {**os.environ, bus.PARENT_ENV: str(os.getpid())}
    with (out / f"{name}.log").open("a" if append else "w") as log_file:
        return subprocess.Popen(cmd, stdout=log_file, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, env=env, start_new_session=True)


def killed(code: int | None) -> bool:
    """The exit code of a process killed by a signal other than a request to stop."""
    return code is not None and code < 0 and -code not in (signal.SIGTERM, signal.SIGINT)


def launch(scenario: FleetScenario, out: Path, view_args: list[str] | None = None,
           real_robots: bool = False, endpoint: str | None = None,
           tls_dir: Path | None = None) -> tuple[dict[str, subprocess.Popen], str]:
    """Write the scenario into ``out`` and start every part; returns (processes, endpoint).

    Each part logs to ``out/<part>.log``; the coordinator listens on ``endpoint``
    (default: a free port on loopback; with ``tls_dir``, on TLS only).
    """
    out.mkdir(parents=True, exist_ok=True)
    scenario_path = out / "scenario.json"
    scenario.save(scenario_path)
    endpoint = endpoint or f"tcp/127.0.0.1:{bus.free_port()}"
    if tls_dir is not None:
        endpoint = bus.tls_endpoint(endpoint)
    procs: dict[str, subprocess.Popen] = {}
    try:
        for name, cmd in part_commands(scenario_path, scenario, endpoint, view_args,
                                       real_robots, tls_dir).items():
            procs[name] = start_part(name, cmd, out)
    except BaseException:
        stop_all(procs)
        raise
    return procs, endpoint


def supervise(scenario: FleetScenario, out: Path, on_progress=None,
              view_args: list[str] | None = None, real_robots: bool = False,
              endpoint: str | None = None, tls_dir: Path | None = None) -> int:
    """Run the fleet to its end; returns the coordinator's exit code (0 = complete).

    A lost agent is the coordinator's business (its work goes to the others); a
    coordinator killed by a signal is restarted from its journal (up to
    COORDINATOR_RESTARTS times); a coordinator that exits or a simulator that fails ends
    the run; a viewer feed that fails does not.  ``tls_dir``: the fleet's certificates
    (`fleet certs`): the bus runs over mutual TLS with the coordinator's access list.
    """
    procs, endpoint = launch(scenario, out, view_args, real_robots, endpoint, tls_dir)
    identity = bus.tls_identity(tls_dir, "supervisor") if tls_dir is not None else None
    world = procs["track" if real_robots else "sim"]
    progress_stop = threading.Event()
    watcher = None
    restarts = 0
    try:
        if on_progress is not None:
            watcher = threading.Thread(target=_watch_progress,
                                       args=(scenario.fleet, endpoint, on_progress,
                                             progress_stop, identity), daemon=True)
            watcher.start()
        while True:
            code = procs["coordinator"].poll()
            if killed(code) and restarts < COORDINATOR_RESTARTS:
                restarts += 1
                log.warning("the coordinator was killed (signal %d); restarting it from "
                            "its journal (%d of %d)", -code, restarts, COORDINATOR_RESTARTS)
                procs["coordinator"] = start_part(
                    "coordinator", resume_command(out, endpoint, tls_dir), out, append=True)
                continue
            if code is not None:
                if "viewer" in procs:
                    with contextlib.suppress(subprocess.TimeoutExpired):
                        procs["viewer"].wait(VIEWER_FINISH_S)
                return code
            if world.poll() not in (None, 0):
                stop_all({"coordinator": procs["coordinator"]}, grace_s=10.0)
                return 3
            time.sleep(0.1)
    finally:
        progress_stop.set()
        if watcher is not None:
            watcher.join(timeout=3.0)
        stop_all(procs)


def _watch_progress(fleet: str, endpoint: str, on_progress, stop: threading.Event,
                    tls: bus.Tls | None = None) -> None:
    def on_sample(sample) -> None:
        try:
            msg = bus.decode(sample.payload.to_bytes(), bus.ProgressMsg)
        except bus.MessageError:
            return
        on_progress(msg)

    session = bus.open_client([endpoint], stop, log, tls=tls)
    if session is None:
        return
    with session:
        sub = session.declare_subscriber(bus.key(fleet, "progress"), on_sample)
        stop.wait()
        sub.undeclare()
