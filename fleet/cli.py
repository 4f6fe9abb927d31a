"""The `fleet` command line: thin wrappers that turn errors into one-line messages."""

from __future__ import annotations

import math
import os
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from decomposition import Method
from fleet import bus
from fleet.core.choices import Rule
from fleet.core.errors import err, fail, guarded
from fleet.core.floor import prepare_floor
from fleet.core.footprint import RobotSpec
from fleet.core.maps import MapError, load_map
from fleet.core.run_record import prepare_run_dir
from fleet.offline.decompose_run import (
    decompose_map,
    parse_speeds,
    parse_starts,
    region_rows,
    write_decomposition,
)
from fleet.offline.offline_plan import warm_up
from fleet.offline.plan_run import (
    DEFAULT_MAP,
    bench_row,
    find_maps,
    markdown_table,
    parse_start,
    plan_map,
    plan_on_floor,
    write_plan_record,
)
from robot_agent.binn import BinnParams

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Multi-robot complete-coverage fleet (BINN planner).")
out = Console()


def robot_spec(radius: float, width: float | None) -> RobotSpec:
    return guarded(lambda: RobotSpec(radius_m=radius, coverage_width_m=width))


def check_rule(rule: str) -> Rule:
    if rule not in tuple(Rule):
        fail(f"unknown rule {rule!r}; choose one of {', '.join(Rule)}")
    return Rule(rule)


MapOption = Annotated[Path, typer.Option("--map", help="ROS map_server YAML file.")]
RadiusOption = Annotated[float, typer.Option("--robot-radius", help="Robot radius (m).")]
WidthOption = Annotated[float | None, typer.Option(
    "--coverage-width", help="Coverage width (m); default 2 x robot radius.")]
RuleOption = Annotated[Rule, typer.Option(help="Next-cell rule.")]


@app.command()
def plan(
    map_path: MapOption = DEFAULT_MAP,
    robot_radius: RadiusOption = 0.15,
    coverage_width: WidthOption = None,
    start: Annotated[str, typer.Option(help="'corner', 'center' or 'x,y' (m).")] = "center",
    rule: RuleOption = Rule.ZIGZAG,
    out_dir: Annotated[Path | None, typer.Option(
        "--out", help="Run record directory; default runs/plan-<time>.")] = None,
    completion: Annotated[bool, typer.Option(
        help="Add detours to floor the cell plan misses.")] = True,
    edge: Annotated[bool, typer.Option(
        help="Sweep the band along walls and obstacles with an edge pass.")] = True,
    force: Annotated[bool, typer.Option(
        help="Replace the run record already in --out.")] = False,
) -> None:
    """Plan one robot's complete coverage of a map and write the run record."""
    robot = robot_spec(robot_radius, coverage_width)
    start_value = guarded(lambda: parse_start(start))
    params = BinnParams()
    if out_dir is None:
        out_dir = Path("runs") / f"plan-{datetime.now():%Y%m%d-%H%M%S}"
    guarded(lambda: prepare_run_dir(out_dir, force))
    with err.status(f"planning {map_path.name} ..."):
        result = guarded(lambda: plan_map(map_path, robot, start_value, rule, params,
                                          completion, edge))
    record = guarded(lambda: write_plan_record(out_dir, map_path, result, params))
    table = Table(title=escape(f"{map_path.name}: {rule} from {start}"))
    table.add_column("metric")
    table.add_column("value", justify="right")
    for key, value in result.metrics.items():
        table.add_row(key, f"{value:.3f}" if isinstance(value, float) else str(value))
    out.print(table)
    out.print(truth_line(record), soft_wrap=True)
    out.print(escape(f"run record: {out_dir}"))


def truth_line(metrics: dict) -> str:
    """The run's figures against the continuous truth (``fleet.core.fine_coverage``)."""
    if "floor_m2" not in metrics:
        return ""
    return (f"on a 1 cm grid: floor {metrics['floor_m2']:.1f} m², coverage "
            f"{metrics['fine_coverage_pct']:.2f} %\n"
            f"lower bound T* {metrics['lower_bound_s']:.0f} s, makespan / T* "
            f"{metrics['makespan_over_lower_bound']:.2f}, redundancy "
            f"{metrics['fine_redundancy']:.2f}, rotation "
            f"{metrics['rotation_rad_per_m2']:.2f} rad/m²")


def contact_line(contacts: dict | None) -> str:
    """What the bodies touched, as the simulator saw it (a run record's ``contacts``)."""
    if contacts is None:
        return "contacts: not known (no simulator)"
    if not contacts["total"]:
        return "contacts: none (walls, robots, moving obstacles)"
    listed = contacts["listed"]
    return (f"contacts: {contacts['total']} ({listed['wall']} with walls, "
            f"{listed['robot']} between robots, {listed['obstacle']} with moving obstacles "
            f"among the first {len(contacts['first'])}; run.json lists them)")


@app.command("bench-plan")
def bench_plan(
    directory: Annotated[Path, typer.Argument(help="Folder searched for map YAML files.")],
    robot_radius: RadiusOption = 0.15,
    coverage_width: WidthOption = None,
    rules: Annotated[str, typer.Option(help="Comma-separated rules.")] = ",".join(Rule),
    starts: Annotated[str, typer.Option(help="Comma-separated starts.")] = "corner,center",
    output: Annotated[Path | None, typer.Option(
        "--output", help="Also write the markdown table to this file.")] = None,
) -> None:
    """Plan every map under DIRECTORY from each start with each rule; print a markdown table."""
    robot = robot_spec(robot_radius, coverage_width)
    rule_list = [check_rule(r.strip()) for r in rules.split(",") if r.strip()]
    start_list = [s.strip() for s in starts.split(",") if s.strip()]
    for s in start_list:
        guarded(lambda s=s: parse_start(s))
    if not directory.is_dir():
        fail(f"{directory}: not a directory")
    maps = find_maps(directory)
    if not maps:
        fail(f"{directory}: no map YAML files found")
    warm_up()
    rows: list[dict] = []
    failures: list[str] = []
    total = len(maps) * len(start_list) * len(rule_list)
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=err) as progress:
        task = progress.add_task("bench-plan", total=total)
        for map_path in maps:
            for start in start_list:
                progress.update(task, description=escape(f"{map_path.stem} {start}"))
                t0 = time.perf_counter()
                try:
                    fl = prepare_floor(load_map(map_path), robot, parse_start(start))
                except (MapError, ValueError) as exc:
                    failures.append(str(exc))
                    progress.advance(task, len(rule_list))
                    continue
                setup_s = time.perf_counter() - t0
                for rule in rule_list:
                    result = plan_on_floor(fl, rule, BinnParams(), True, setup_s)
                    rows.append(bench_row(map_path.stem, start, rule, result))
                    progress.advance(task)
    table = markdown_table(rows)
    out.print(table, markup=False, highlight=False, soft_wrap=True)
    if output is not None:
        output.write_text(table + "\n")
    for message in failures:
        err.print(f"[yellow]skipped:[/] {escape(message)}", highlight=False, soft_wrap=True)


@app.command("decompose")
def decompose_command(
    map_path: MapOption = DEFAULT_MAP,
    robots: Annotated[int, typer.Option("--robots", help="Number of robots k.")] = 3,
    starts: Annotated[str | None, typer.Option(
        help="'x,y;x,y;...' (m), one per robot; default: spread over the floor.")] = None,
    speeds: Annotated[str | None, typer.Option(
        help="Relative speeds '1,2,...', one per robot; default all 1.")] = None,
    method: Annotated[Method, typer.Option(help="Decomposition method.")] = Method.GEODESIC,
    robot_radius: RadiusOption = 0.15,
    coverage_width: WidthOption = None,
    out_dir: Annotated[Path | None, typer.Option(
        "--out", help="Write regions.png, regions.json and labels.npy here.")] = None,
) -> None:
    """Split the reachable floor into balanced connected regions, one per robot."""
    robot = robot_spec(robot_radius, coverage_width)
    if robots < 1:
        fail(f"--robots must be at least 1, got {robots}")
    starts_xy = guarded(lambda: parse_starts(starts)) if starts else None
    speed_values = guarded(lambda: parse_speeds(speeds, robots)) if speeds else None
    with err.status(f"decomposing {map_path.name} ..."):
        result = guarded(lambda: decompose_map(map_path, robot, robots, starts_xy,
                                               speed_values, method))
    table = Table(title=escape(f"{map_path.name}: {robots} regions ({method})"))
    for column in ("robot", "start x,y (m)", "cells", "area (m2)", "share", "speed",
                   "to region (m)", "whole"):
        table.add_column(column, justify="right")
    for row in region_rows(result):
        table.add_row(row["robot"], f"{row['start'][0]:.2f},{row['start'][1]:.2f}",
                      str(row["cells"]), f"{row['area_m2']:.1f}", f"{row['share']:.3f}",
                      f"{row['speed']:g}", f"{row['distance_m']:.2f}", str(row["connected"]))
    out.print(table)
    d = result.decomposition
    out.print(f"imbalance {d.imbalance:.3f}  runtime {d.runtime_s:.3f} s  "
              f"(wall {result.wall_s:.2f} s)")
    if out_dir is not None:
        guarded(lambda: write_decomposition(out_dir, map_path, result))
        out.print(escape(f"regions: {out_dir}"))


def _stop_on_signals():
    import signal
    import threading

    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def _process_setup() -> None:
    """Logging to stderr, and the GIL handed to zenoh callbacks often (see fleet.bus)."""
    import logging

    sys.setswitchinterval(bus.GIL_SWITCH_S)
    bus.exit_with_parent()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s",
                        stream=sys.stderr)


ScenarioOption = Annotated[Path, typer.Option("--scenario", help="Fleet scenario JSON.")]
TLS_NOT_ROS = ("--tls covers the fleet's own keys; ROS 2 robots talk on ROS 2 topics outside "
               "its access list: run them without --tls")
TlsOption = Annotated[Path | None, typer.Option(
    help="A fleet on mutual TLS: the directory of its certificates (`fleet certs`); the "
         "process shows its own.", metavar="DIR")]


def _identity(tls: Path | None, name: str):
    """This process's TLS files, or None without --tls (a one-line error if missing)."""
    return guarded(lambda: bus.tls_identity(tls, name)) if tls is not None else None


@app.command()
def coordinator(
    scenario_path: Annotated[Path | None, typer.Option(
        "--scenario", help="Fleet scenario JSON (with --resume: the run's own).")] = None,
    listen: Annotated[str, typer.Option(help="Zenoh endpoint to listen on.")] =
        "tcp/127.0.0.1:7447",
    resume: Annotated[Path | None, typer.Option(
        help="Take over a run whose coordinator died: replay RUN_DIR/journal.jsonl, "
             "then go on (listen where the dead one did).", metavar="RUN_DIR")] = None,
    tls: TlsOption = None,
) -> None:
    """Run the fleet coordinator (the zenoh router): regions, coverage map, run record.

    It journals what it acts on into the run directory (the scenario's ``out``), so that
    ``--resume`` can take over the run if it dies; `fleet up` does that by itself."""
    from fleet.coordinator.fleet_record import write_fleet_record
    from fleet.coordinator.process import run_coordinator
    from fleet.core.fleet_scenario import load_fleet_scenario

    _process_setup()
    guarded(lambda: bus.check_endpoint(listen))
    identity = _identity(tls, "coordinator")
    if tls is not None:
        listen = guarded(lambda: bus.tls_endpoint(listen))
    if scenario_path is None and resume is None:
        fail("give --scenario FILE, or --resume RUN_DIR to take over a run")
    path = scenario_path or resume / "scenario.json"
    scenario = guarded(lambda: load_fleet_scenario(path))
    run_dir = resume or Path(scenario.out)
    guarded(lambda: run_dir.mkdir(parents=True, exist_ok=True))
    stop = _stop_on_signals()

    def record(world, trajectories, book, completed, t, contacts):
        write_fleet_record(run_dir, scenario, world, trajectories, book, completed, t,
                           contacts)

    raise typer.Exit(guarded(lambda: run_coordinator(scenario, [listen], stop, record,
                                                     run_dir, resume is not None, identity)))


@app.command()
def certs(
    directory: Annotated[Path, typer.Argument(help="Where to write the certificates.")],
    robots: Annotated[int, typer.Option(help="Robots robot_1..robot_N.", min=0)] = 3,
    robot_id: Annotated[list[str] | None, typer.Option(
        "--id", help="A robot id beyond robot_1..robot_N (repeat for more).")] = None,
    host: Annotated[list[str] | None, typer.Option(
        help="A host name or address the coordinator is reached at besides localhost "
             "(repeat for more).")] = None,
    fleet_name: Annotated[str, typer.Option("--fleet", help="Named in the CA.")] = "fleet",
) -> None:
    """Make a fleet's certificate set for `fleet up --tls DIR`: a CA (ca.pem; keep ca.key
    safe) and a key and certificate per process (coordinator, sim, supervisor, viewer,
    each robot), named by its identity.  Run again with more --id to add robots."""
    from fleet.run.certs import CertError, fleet_identities, make_certs

    names = [f"robot_{i + 1}" for i in range(robots)] + list(robot_id or [])
    try:
        written = make_certs(directory, fleet_identities(names), list(host or []), fleet_name)
    except (CertError, OSError) as exc:
        fail(str(exc))
    err.print(escape(f"{len(written)} certificates and ca.pem in {directory}: "
                     f"fleet up --tls {directory} --robots {robots}"))


@app.command()
def sim(
    scenario_path: ScenarioOption,
    connect: Annotated[str, typer.Option(help="Zenoh endpoint of the coordinator.")] =
        "tcp/127.0.0.1:7447",
    ros2: Annotated[bool, typer.Option(
        "--ros2", help="Expose the robots as ROS 2 robots (odom, scan, cmd_vel; the "
                       "scenario's ros2 settings, else rmw_zenoh keys on domain 0); the "
                       "agents must run with --robot ros2.")] = False,
    robots_only: Annotated[bool, typer.Option(
        help="Only the robots, as ROS 2 robots (odom, scan, cmd_vel), paced: a stand-in "
             "for real robots, followed by `fleet track`.")] = False,
    tls: TlsOption = None,
    body_listen: Annotated[str | None, typer.Option(
        help="Also listen here for agents started with --body: the link inside each "
             "robot, between its agent and its base (plain TCP).", metavar="ENDPOINT")]
        = None,
) -> None:
    """Run the simulator process: robot states on the sim clock, commands in."""
    import msgspec

    from fleet.core.fleet_scenario import Ros2Settings, load_fleet_scenario
    from fleet.sim.process import run_ros_robots, run_sim

    _process_setup()
    guarded(lambda: bus.check_endpoint(connect))
    scenario = guarded(lambda: load_fleet_scenario(scenario_path))
    if ros2 and scenario.ros2 is None:
        scenario = msgspec.structs.replace(scenario, ros2=Ros2Settings())
    if tls is not None and (robots_only or scenario.ros2 is not None):
        fail(TLS_NOT_ROS)
    if body_listen is not None:
        guarded(lambda: bus.check_endpoint(body_listen))
        if tls is not None or robots_only or scenario.ros2 is not None:
            fail("--body-listen is the plain-TCP link inside simulated robots on the fleet's "
                 "keys: not with --tls, --ros2 or --robots-only")
    identity = _identity(tls, "sim")
    stop = _stop_on_signals()
    if robots_only:
        raise typer.Exit(guarded(lambda: run_ros_robots(scenario, [connect], stop)))
    raise typer.Exit(guarded(lambda: run_sim(scenario, [connect], stop, tls=identity,
                                             body_listen=[body_listen] if body_listen
                                             else None)))


@app.command()
def track(
    scenario_path: ScenarioOption,
    connect: Annotated[str, typer.Option(help="Zenoh endpoint of the coordinator.")] =
        "tcp/127.0.0.1:7447",
) -> None:
    """Follow real ROS 2 robots for the coordinator (in the simulator's place):
    trajectories from their odometry, each robot starting on its scenario start."""
    from fleet.core.fleet_scenario import load_fleet_scenario
    from fleet.track.process import run_track

    _process_setup()
    guarded(lambda: bus.check_endpoint(connect))
    scenario = guarded(lambda: load_fleet_scenario(scenario_path))
    stop = _stop_on_signals()
    raise typer.Exit(guarded(lambda: run_track(scenario, [connect], stop)))


@app.command()
def view(
    scenario_path: ScenarioOption,
    connect: Annotated[str, typer.Option(help="Zenoh endpoint of the coordinator.")] =
        "tcp/127.0.0.1:7447",
    save: Annotated[Path | None, typer.Option(help="Write the recording to this .rrd.")] =
        None,
    grpc: Annotated[str | None, typer.Option(
        help="Stream to a viewer, e.g. rerun+http://127.0.0.1:9876/proxy.")] = None,
    tls: TlsOption = None,
) -> None:
    """Run the viewer feed: record the fleet from the bus into Rerun."""
    from fleet.core.fleet_scenario import load_fleet_scenario
    from fleet.view.view_process import run_viewer

    _process_setup()
    if save is None and grpc is None:
        fail("give --save FILE.rrd and/or --grpc URL: the view needs somewhere to go")
    guarded(lambda: bus.check_endpoint(connect))
    identity = _identity(tls, "viewer")
    scenario = guarded(lambda: load_fleet_scenario(scenario_path))
    if save is not None:
        guarded(lambda: save.parent.mkdir(parents=True, exist_ok=True))
    stop = _stop_on_signals()
    raise typer.Exit(guarded(lambda: run_viewer(scenario, [connect], stop,
                                                str(save) if save else None, grpc,
                                                tls=identity)))


@app.command()
def replay(
    run_dir: Annotated[Path, typer.Argument(help="Run record directory (run.json, "
                                                 "trajectories.csv).")],
    save: Annotated[Path | None, typer.Option(
        help="Recording to write; default <run_dir>/recording.rrd.")] = None,
    viewer: Annotated[bool, typer.Option(help="Also show it in a Rerun viewer.")] = False,
) -> None:
    """Build the Rerun recording of a saved run from its run record alone."""
    from fleet.view.replay import ReplayError, build_recording
    from fleet.view.viewer_app import start_viewer, stop_viewer

    save = save or run_dir / "recording.rrd"
    viewer_proc = None
    grpc_url = None
    if viewer:
        viewer_proc, grpc_url, web_url = guarded(start_viewer)
        err.print(f"viewer: {web_url or 'native window'}")
    try:
        with Progress(TextColumn("replay"), BarColumn(), TextColumn("{task.fields[info]}"),
                      console=err) as progress:
            task = progress.add_task("replay", total=1.0, info="")

            def on_step(t: float, end_t: float) -> None:
                progress.update(task, completed=t / end_t if end_t else 1.0,
                                info=f"sim {t:7.1f} / {end_t:.1f} s")

            try:
                coverage = build_recording(run_dir, str(save), grpc_url, on_step)
            except (ReplayError, OSError) as exc:
                fail(str(exc))
        out.print(escape(f"recording {save}: coverage {coverage:.2f} %  "
                         f"(open it with `rerun {save}`)"))
        if viewer_proc is not None and web_url:
            err.print(f"web viewer at {web_url}; Ctrl-C to close it")
            _wait_for_interrupt()
    finally:
        if viewer_proc is not None and web_url:
            stop_viewer(viewer_proc)


def _interrupt_on_signals() -> None:
    """Ctrl-C and SIGTERM both raise KeyboardInterrupt, so a supervisor stops its parts
    either way (also where the parent shell ignores SIGINT, as for background jobs)."""
    import signal

    def interrupt(*_) -> None:
        raise KeyboardInterrupt

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, interrupt)


def _wait_for_interrupt() -> None:
    """Block until Ctrl-C or SIGTERM."""
    import contextlib

    _interrupt_on_signals()
    with contextlib.suppress(KeyboardInterrupt):  # the interrupt is the way out
        while True:
            time.sleep(1.0)


INTERRUPTED_RECORDING_S = 5.0  # after Ctrl-C, rebuild the recording only if it is quick


class _OutOfTimeError(Exception):
    """The recording's time budget ran out."""


def _rebuild_recording(out_dir: Path, budget_s: float | None) -> None:
    """recording.rrd from the run record; given up (and said so) after ``budget_s``."""
    from fleet.view.replay import ReplayError, build_recording

    path = out_dir / "recording.rrd"
    deadline = time.monotonic() + (budget_s if budget_s is not None else math.inf)

    def on_step(t: float, end_t: float) -> None:
        if time.monotonic() > deadline:
            raise _OutOfTimeError

    try:
        build_recording(out_dir, str(path), None, on_step)
    except (ReplayError, OSError) as exc:
        err.print(escape(f"no recording: {exc}"))
    except _OutOfTimeError:
        path.unlink(missing_ok=True)
        err.print(escape(f"interrupted: recording skipped (build it with `fleet replay "
                         f"{out_dir}`)"))


@app.command()
def up(
    robots: Annotated[int | None, typer.Option(
        "--robots", help="Number of robots (default 3).")] = None,
    map_path: Annotated[Path | None, typer.Option(
        "--map", help="ROS map_server YAML file (default: the bundled map).")] = None,
    robot_radius: Annotated[float | None, typer.Option(
        "--robot-radius", help="Robot radius in m (default 0.15).")] = None,
    coverage_width: WidthOption = None,
    starts: Annotated[str | None, typer.Option(
        help="'x,y;x,y;...' in m, one per robot; default: spread over the floor.")] = None,
    speed: Annotated[str | None, typer.Option(
        help="Sim speed: a factor of real time, or 'max' (lockstep; the default).")] = None,
    seed: Annotated[int | None, typer.Option(help="Seed of the run's noise (default 0).")]
        = None,
    rule: Annotated[Rule | None, typer.Option(help="Next-cell rule (default zigzag).")]
        = None,
    method: Annotated[Method | None, typer.Option(
        help="Decomposition method (default geodesic).")] = None,
    max_sim_s: Annotated[float | None, typer.Option(
        "--max-sim-s", help="Give up after this much sim time in s (default 36000).")] = None,
    out_dir: Annotated[Path | None, typer.Option(
        "--out", help="Run record directory; default runs/fleet-<time>.")] = None,
    config: Annotated[Path | None, typer.Option(
        help="Settings YAML (any of the options above, and sim: lidar/obstacles/faults); "
             "flags given win over the file.")] = None,
    viewer: Annotated[bool, typer.Option(
        help="Watch live in Rerun: a native viewer, or the web viewer on loopback "
             "when there is no display.")] = False,
    save: Annotated[Path | None, typer.Option(
        help="Record the live view to this .rrd (headless).")] = None,
    recording: Annotated[bool, typer.Option(
        help="Leave recording.rrd in the run record (rebuilt from it after the run) "
             "when neither --viewer nor --save is given.")] = True,
    force: Annotated[bool, typer.Option(
        help="Replace the run record already in --out.")] = False,
    ros2: Annotated[bool, typer.Option(
        "--ros2", help="Drive every robot through ROS 2 messages over zenoh (odom, scan, "
                       "cmd_vel; the settings file's ros2: section picks the keys).")] = False,
    real_robots: Annotated[bool, typer.Option(
        help="The robots are real ROS 2 robots on the zenoh network (implies --ros2): "
             "no simulator; `fleet track` follows their odometry.  Each robot's odometry "
             "must start at its start (--starts), facing +x of the map.")] = False,
    listen: Annotated[str | None, typer.Option(
        help="Zenoh endpoint the coordinator listens on (default: a free port on "
             "loopback), e.g. tcp/0.0.0.0:7447 for robots on the network.")] = None,
    tls: Annotated[Path | None, typer.Option(
        help="Run the bus over mutual TLS with the certificates in DIR (`fleet certs DIR "
             "--robots N`): each process shows its own, the coordinator lets each publish "
             "only its own keys.", metavar="DIR")] = None,
) -> None:
    """Start coordinator, simulator and one agent per robot; cover the floor; report."""
    from fleet.core.fleet_scenario import (
        FleetScenario,
        RobotStart,
        Ros2Settings,
        layered_config,
        read_config_file,
    )
    from fleet.core.fleet_world import build_world, spread_start_poses
    from fleet.run.up import supervise

    if listen is not None:
        guarded(lambda: bus.check_endpoint(listen))
    ros2 = ros2 or real_robots
    if tls is not None and ros2:
        fail(TLS_NOT_ROS)
    file_data = guarded(lambda: read_config_file(config)) if config is not None else {}
    if config is not None and isinstance(file_data.get("map"), str):
        file_data["map"] = str(config.parent / file_data["map"])  # relative to the file
    flags = {"robots": robots, "map": str(map_path) if map_path else None,
             "robot_radius_m": robot_radius, "coverage_width_m": coverage_width,
             "starts": guarded(lambda: parse_starts(starts)) if starts else None,
             "speed": speed.strip().lower() if speed else None, "seed": seed,
             "rule": rule, "method": method, "max_sim_s": max_sim_s}
    cfg = guarded(lambda: layered_config(file_data, str(config) if config else None, flags))
    map_path = Path(cfg.map) if cfg.map else DEFAULT_MAP
    robots = cfg.robots
    robot = robot_spec(cfg.robot_radius_m, cfg.coverage_width_m)
    occ = guarded(lambda: load_map(map_path))
    if real_robots and not cfg.starts:
        fail("--real-robots needs --starts: where each robot stands (facing +x of the map) "
             "when the run begins, e.g. --starts '1.0,2.0;3.0,2.0'")
    if cfg.starts:
        poses = [(x, y, 0.0) for x, y in cfg.starts]
        if len(poses) != robots:
            fail(f"{robots} robots need {robots} starts, got {len(poses)}")
        guarded(lambda: build_world(occ, robot, poses[0][:2]))
    else:
        world = guarded(lambda: build_world(occ, robot, "center"))
        poses = guarded(lambda: spread_start_poses(world, robots))
    out_dir = out_dir or Path("runs") / f"fleet-{datetime.now():%Y%m%d-%H%M%S}"
    guarded(lambda: prepare_run_dir(out_dir, force))
    scenario = FleetScenario(
        fleet=f"f{os.getpid()}", map=str(map_path.resolve()),
        robots={f"robot_{i + 1}": RobotStart(start=p) for i, p in enumerate(poses)},
        robot_radius_m=cfg.robot_radius_m, coverage_width_m=cfg.coverage_width_m,
        speed=None if cfg.speed == "max" else cfg.speed, seed=cfg.seed, method=cfg.method,
        rule=cfg.rule, max_sim_s=cfg.max_sim_s, edge_pass=cfg.edge_pass, sim=cfg.sim,
        out=str(out_dir.resolve()), ros2=cfg.ros2 or (Ros2Settings() if ros2 else None))
    if tls is not None:
        if scenario.ros2 is not None:
            fail(TLS_NOT_ROS)
        tls = tls.resolve()
        for name in [*bus.ROLES, *scenario.robot_ids]:
            _identity(tls, name)  # all there before anything starts
        if listen is not None:
            listen = guarded(lambda: bus.tls_endpoint(listen))
    _interrupt_on_signals()  # from here on, Ctrl-C and SIGTERM stop the fleet
    over = f", over ROS 2 ({scenario.ros2.keys} keys)" if scenario.ros2 else ""
    over += ", real robots" if real_robots else ""
    err.print(escape(f"fleet of {robots} on {map_path.name}{over}, run record {out_dir}"))
    view_args: list[str] = []
    viewer_proc = web_url = None
    if save is not None:
        guarded(lambda: save.parent.mkdir(parents=True, exist_ok=True))
        view_args += ["--save", str(save.resolve())]
    if viewer:
        from fleet.view.viewer_app import start_viewer

        viewer_proc, grpc_url, web_url = guarded(start_viewer)
        view_args += ["--grpc", grpc_url]
        err.print(f"viewer: {web_url}" if web_url else "viewer: native window")
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[info]}"),
                  TimeElapsedColumn(), console=err) as progress:
        task = progress.add_task("coverage", total=100.0, info="starting")

        def on_progress(msg) -> None:
            modes = " ".join(f"{r[-1]}:{v.mode[:4]}" for r, v in sorted(msg.robots.items()))
            progress.update(task, completed=msg.coverage_pct,
                            info=f"{msg.coverage_pct:5.1f} %  sim {msg.t:7.1f} s  {modes}")

        try:
            code = supervise(scenario, out_dir, on_progress, view_args or None, real_robots,
                             listen, tls)
        except KeyboardInterrupt:
            code = 130
    if not view_args and recording and (out_dir / "run.json").exists():
        _rebuild_recording(out_dir, INTERRUPTED_RECORDING_S if code == 130 else None)
    record = out_dir / "run.json"
    if record.exists():
        import json

        saved = json.loads(record.read_text())
        metrics = saved["metrics"]
        table = Table(title=escape(f"fleet of {robots}: {map_path.name}"))
        table.add_column("robot")
        for col in ("coverage %", "path m", "turns", "overlap %", "makespan s"):
            table.add_column(col, justify="right")
        rows = [("fleet", metrics), *sorted(metrics["robots"].items())]
        for name, m in rows:
            table.add_row(name, f"{m.get('coverage_pct', 0):.1f}",
                          f"{m.get('path_length_m', 0):.1f}", str(m.get("turns", 0)),
                          f"{m.get('overlap_pct', 0):.1f}", f"{m.get('makespan_s', 0):.1f}")
        out.print(table)
        out.print(truth_line(metrics), soft_wrap=True)
        out.print(contact_line(saved.get("contacts")), soft_wrap=True)
    out.print(escape(f"run record: {out_dir}"))
    if viewer_proc is not None:
        from fleet.view.viewer_app import stop_viewer

        if web_url and code != 130:
            err.print(f"web viewer at {web_url}; Ctrl-C to close it")
            _wait_for_interrupt()
        if web_url:
            stop_viewer(viewer_proc)
    raise typer.Exit(0 if code == 0 else 1)


def main() -> None:
    try:
        app()
    except KeyboardInterrupt:
        err.print("interrupted")
        sys.exit(130)


if __name__ == "__main__":
    main()
