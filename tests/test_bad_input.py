"""Bad input at the command lines and in map files: one line, exit 2, no traceback, nothing
started or written; processes that wait stay interruptible; a killed supervisor's parts go."""

from __future__ import annotations

import os
import signal
import socket
import struct
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
from conftest import BUNDLED_MAP, SMALL_MAP, room, write_map
from PIL import Image
from typer.testing import CliRunner

from fleet import bus
from fleet.cli import app
from fleet.core.fleet_scenario import FleetScenario, RobotStart
from fleet.core.floor import prepare_floor
from fleet.core.footprint import RobotSpec
from fleet.core.maps import MapError, load_map
from fleet.core.run_record import JOURNAL_NAME, prepare_run_dir


def cli(*args: str, module: str = "fleet.cli", timeout: float = 120) -> subprocess.CompletedProcess:
    """The command in a process of its own."""
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True,
                          text=True, timeout=timeout)


def fleet(*args: str) -> subprocess.CompletedProcess:
    """`fleet ARGS` in this process (the same Typer app, without a Python start-up)."""
    result = CliRunner().invoke(app, list(args))
    return subprocess.CompletedProcess(["fleet", *args], result.exit_code, result.stdout,
                                       result.stderr)


def assert_one_line_error(proc: subprocess.CompletedProcess, message: str) -> None:
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


@pytest.mark.parametrize(("args", "message"), [
    (["plan", "--robot-radius", "inf"], "robot radius must be in [0.02, 2] m, got inf"),
    (["decompose", "--robot-radius", "nan"], "robot radius must be in [0.02, 2] m, got nan"),
    (["plan", "--coverage-width", "100"], "coverage width must be > 0 m and at most 4 x"),
    (["plan", "--coverage-width", "inf"], "coverage width must be > 0 m and at most 4 x"),
    (["decompose", "--coverage-width", "inf"], "coverage width must be > 0 m and at most 4 x"),
    (["plan", "--start", "nan,1"], "start must be 'corner', 'center' or 'x,y' in metres"),
    (["decompose", "--starts", "1,inf;2,2"], "starts must be 'x,y;x,y;...' in metres"),
    (["decompose", "--robots", "3", "--speeds", "1,1e-300,1"], "differ by more than 100x"),
    (["plan", "--map", "maps/a[/]b[bold].yaml"], "maps/a[/]b[bold].yaml: map file does not"),
    (["up", "--robot-radius", "1e-6"], "--robot-radius 1e-06: expected float >= 0.02"),
    (["up", "--speed", "inf"], "--speed 'inf': must be a factor of real time"),
    (["up", "--starts", "1,2;nan,3", "--robots", "2"], "starts must be 'x,y;x,y;...'"),
])
def test_absurd_values_are_refused_in_one_line(tmp_path, args, message):
    proc = fleet(*args, "--out", str(tmp_path / "run"))
    assert_one_line_error(proc, message)
    assert not (tmp_path / "run").exists()


def test_out_must_be_a_new_or_empty_folder_or_an_old_run_with_force(tmp_path):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    assert_one_line_error(fleet("up", "--out", str(a_file)), "exists and is not a directory")
    assert_one_line_error(fleet("plan", "--out", str(a_file)), "exists and is not a directory")
    old = tmp_path / "old"
    old.mkdir()
    (old / "run.json").write_text("{}")
    (old / "sim.log").write_text("")
    (old / JOURNAL_NAME).write_text("")  # the coordinator's journal is the run's too
    assert_one_line_error(fleet("up", "--out", str(old)), "already holds a run record; choose a "
                                                        "new --out; pass --force to replace it")
    (tmp_path / "home").mkdir()
    (tmp_path / "home" / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="already holds other files"):
        prepare_run_dir(tmp_path / "home", force=True)
    assert (tmp_path / "home" / "notes.txt").exists()
    prepare_run_dir(old, force=True)
    assert list(old.iterdir()) == []
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    if os.geteuid() != 0:  # root writes anywhere
        with pytest.raises(ValueError, match="not a writable folder"):
            prepare_run_dir(locked / "run")


def png_header(width: int, height: int) -> bytes:
    """A PNG whose header claims width x height grey pixels (no image data)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0,
                                                              0, 0, 0)) + chunk(b"IEND", b""))


def test_huge_images_and_lattices_are_refused_with_the_limit(tmp_path):
    for side, message in [(6000, "is 6000 x 6000 pixels, more pixels than the 25,000,000"),
                          (60000, "has more pixels than the 25,000,000 this program takes")]:
        image = tmp_path / "big.png"
        image.write_bytes(png_header(side, side))
        path = tmp_path / "big.yaml"
        path.write_text("image: big.png\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n"
                        "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
        with pytest.raises(MapError, match=message):
            load_map(path)
    assert_one_line_error(fleet("plan", "--map", str(path)), "more pixels than the 25,000,000")
    coarse = write_map(tmp_path, room(200, 200), name="coarse", resolution=0.5)
    with pytest.raises(MapError, match=r"a lattice of [\d,]+ pixels, more than the 40,000,000"):
        prepare_floor(load_map(coarse), RobotSpec(0.03), "center")  # 49 x 49 sub-pixels
    assert_one_line_error(fleet("plan", "--map", str(coarse), "--robot-radius", "0.03"),
                          "more than the 40,000,000 this program takes")
    absurd = write_map(tmp_path, room(50, 50), name="absurd", resolution=1000)
    with pytest.raises(MapError, match=r"'resolution' must be in \(0, 1\] m/px"):
        load_map(absurd)


def test_16_bit_maps_read_like_their_8_bit_twins(tmp_path):
    grey8 = np.asarray(Image.open(SMALL_MAP.with_suffix(".pgm")))
    twin = write_map(tmp_path, grey8, name="eight")
    image16 = tmp_path / "sixteen.png"
    Image.fromarray(grey8.astype(np.uint16) * 257).save(image16)  # 255 -> 65535
    assert Image.open(image16).mode.startswith("I")
    path = tmp_path / "sixteen.yaml"
    path.write_text(twin.read_text().replace("eight.pgm", "sixteen.png"))
    assert np.array_equal(load_map(path).classes, load_map(twin).classes)


def test_yaml_1_1_exponents_in_a_map_are_numbers(tmp_path):
    path = write_map(tmp_path, room(60, 60), resolution="5e-2", origin=("-1e0", 0, 0))
    occ = load_map(path)
    assert occ.resolution_m == 0.05 and occ.origin == (-1.0, 0.0, 0.0)


def small_scenario(tmp_path: Path) -> Path:
    path = tmp_path / "scenario.json"
    FleetScenario(fleet="lonely", map=str(SMALL_MAP), out=str(tmp_path),
                  robots={"robot_1": RobotStart(start=(-1.0, -0.5, 0.0))}).save(path)
    return path


def test_bad_endpoints_are_one_line_errors(tmp_path):
    scenario = small_scenario(tmp_path)
    proc = cli("run", "--scenario", str(scenario), "--id", "robot_1", "--connect", "garbage",
               module="robot_agent.cli")
    assert_one_line_error(proc, "'garbage' is not a zenoh endpoint")
    assert_one_line_error(cli("sim", "--scenario", str(scenario), "--connect", "x"),
                          "'x' is not a zenoh endpoint")
    assert_one_line_error(cli("run", "--scenario", str(scenario), "--id", "robot_1", "--body",
                              "y", module="robot_agent.cli"), "'y' is not a zenoh endpoint")
    assert_one_line_error(cli("run", "--scenario", str(scenario), "--id", "robot_1", "--body",
                              "tcp/127.0.0.1:1", "--robot", "ros2", module="robot_agent.cli"),
                          "--body is the plain-TCP link inside a simulated robot")
    assert_one_line_error(cli("sim", "--scenario", str(scenario), "--body-listen", "z"),
                          "'z' is not a zenoh endpoint")
    taken = f"tcp/127.0.0.1:{bus.free_port()}"
    with socket.create_server(("127.0.0.1", int(taken.rsplit(":", 1)[1]))):
        assert_one_line_error(cli("sim", "--scenario", str(scenario), "--body-listen", taken),
                              "cannot listen for the robots' body link on " + taken)


def test_a_resume_without_a_readable_journal_is_a_one_line_error(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    assert_one_line_error(fleet("coordinator"), "give --scenario FILE, or --resume RUN_DIR")
    assert_one_line_error(fleet("coordinator", "--resume", str(run)), "scenario file does not")
    small_scenario(tmp_path).rename(run / "scenario.json")
    # These get as far as the coordinator itself: in a process of their own.
    assert_one_line_error(cli("coordinator", "--resume", str(run)), "cannot read the journal")
    (run / "journal.jsonl").write_text('{"batch": {"type": "trajectory"}, "intents": []}\n'
                                       '{"batch": 1}\n')
    assert_one_line_error(cli("coordinator", "--resume", str(run)),
                          "journal.jsonl, line 2: Expected `object`, got `int`")


def test_real_robots_need_their_starts(tmp_path):
    proc = fleet("up", "--robots", "2", "--real-robots", "--out", str(tmp_path / "run"))
    assert_one_line_error(proc, "--real-robots needs --starts")


@pytest.mark.parametrize(("args", "message"), [
    (["--ros-namespace", "/robot 1"], "'/robot 1/odom' is not a ROS 2 topic name"),
    (["--initial-pose", "1,2"], "--initial-pose '1,2': write x,y,theta"),
    (["--initial-pose", "1,nan,0"], "--initial-pose '1,nan,0': values must be finite"),
    (["--id", "robot_9"], "robot 'robot_9' is not in the scenario"),
])
def test_bad_ros2_robot_options_are_one_line_errors(tmp_path, args, message):
    scenario = small_scenario(tmp_path)
    proc = cli("run", "--scenario", str(scenario), "--id", "robot_1", "--robot", "ros2", *args,
               module="robot_agent.cli")
    assert_one_line_error(proc, message)


def test_help_keeps_its_units():
    proc = fleet("plan", "--help")
    assert proc.returncode == 0 and "Robot radius (m)" in " ".join(proc.stdout.split())


@pytest.mark.parametrize(("part", "sig"), [("robot_agent.cli", signal.SIGINT),
                                           ("robot_agent.cli", signal.SIGTERM),
                                           ("fleet.cli", signal.SIGINT)])
def test_a_part_waiting_for_a_missing_coordinator_says_so_and_stops_on_a_signal(tmp_path,
                                                                                part, sig):
    scenario = small_scenario(tmp_path)
    log = tmp_path / "part.log"
    args = ["run", "--id", "robot_1"] if part == "robot_agent.cli" else ["sim"]
    with log.open("w") as fh:
        proc = subprocess.Popen([sys.executable, "-m", part, *args, "--scenario",
                                 str(scenario), "--connect", "tcp/127.0.0.1:9"], stdout=fh,
                                stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 90
        while "waiting for the coordinator at tcp/127.0.0.1:9" not in log.read_text():
            assert proc.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.05)
        proc.send_signal(sig)
        assert proc.wait(timeout=10) != 0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert "Traceback" not in log.read_text()


def parts_of(marker: str) -> list[int]:
    out = subprocess.run(["pgrep", "-f", marker], capture_output=True, text=True)
    return [int(p) for p in out.stdout.split()]


def test_the_parts_of_a_killed_fleet_up_exit_by_themselves(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "fleet.cli", "up", "--robots", "2", "--map",
                             str(BUNDLED_MAP), "--speed", "1", "--out", str(out),
                             "--no-recording"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    marker = str(out / "scenario.json")
    try:
        deadline = time.monotonic() + 120
        while len(parts_of(marker)) < 4:  # coordinator, sim, two agents
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.1)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        deadline = time.monotonic() + 30
        while parts_of(marker) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert parts_of(marker) == []
    finally:
        for pid in parts_of(marker):
            os.kill(pid, signal.SIGKILL)
