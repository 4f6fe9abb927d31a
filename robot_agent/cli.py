"""The per-robot agent command line, `robot-agent run`: one robot's planner on the
fleet bus (offline plans are `fleet plan`)."""

from __future__ import annotations

import sys
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from fleet.core.choices import RosDistro, RosKeys


class RobotKind(StrEnum):
    """What the agent drives."""

    SIM = "sim"  # a base behind the robot interface's route and event keys (fleet sim)
    ROS2 = "ros2"  # a ROS 2 robot: odom and scan in, cmd_vel out, the base in this agent


def parse_pose(text: str) -> tuple[float, float, float]:
    """``x,y,theta`` [m, m, rad] as numbers; ValueError with one line otherwise."""
    import math

    try:
        x, y, theta = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--initial-pose {text!r}: write x,y,theta in metres and radians, "
                         "e.g. 1.0,2.5,0.0") from None
    if not all(math.isfinite(v) for v in (x, y, theta)):
        raise ValueError(f"--initial-pose {text!r}: values must be finite")
    return x, y, theta


app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="One robot of the coverage fleet.")


@app.command("run")
def run(
    scenario_path: Annotated[Path, typer.Option("--scenario", help="Fleet scenario JSON.")],
    robot_id: Annotated[str, typer.Option("--id", help="Robot id, e.g. robot_1.")],
    connect: Annotated[str, typer.Option(help="Zenoh endpoint of the coordinator.")] =
        "tcp/127.0.0.1:7447",
    robot: Annotated[RobotKind, typer.Option(
        "--robot", help="sim: a base behind the route/event keys; ros2: a ROS 2 robot.")] =
        RobotKind.SIM,
    ros_namespace: Annotated[str | None, typer.Option(
        help="The ROS 2 robot's namespace (default /<id>).")] = None,
    ros_keys: Annotated[RosKeys | None, typer.Option(
        help="rmw_zenoh or ros2dds (zenoh-bridge-ros2dds) keys (default: scenario's, "
             "else rmw_zenoh).")] = None,
    ros_domain: Annotated[int | None, typer.Option(
        help="ROS_DOMAIN_ID (default: scenario's, else 0).", min=0, max=232)] = None,
    ros_distro: Annotated[RosDistro | None, typer.Option(
        help="Type hashes of this distribution (default: scenario's, else jazzy).")] = None,
    cmd_vel_stamped: Annotated[bool | None, typer.Option(
        "--cmd-vel-stamped/--cmd-vel-twist",
        help="Publish TwistStamped rather than Twist.")] = None,
    initial_pose: Annotated[str | None, typer.Option(
        help="x,y,theta: the map pose of the robot's odometry origin, where it was booted "
             "or reset (default: the scenario's start).")]
        = None,
    sim_time: Annotated[bool, typer.Option(
        help="Odometry stamps are a simulator's clock: no wall-clock staleness.")] = False,
    tls: Annotated[Path | None, typer.Option(
        help="A fleet on mutual TLS: the directory of its certificates (`fleet certs`); "
             "the agent shows <id>.pem.", metavar="DIR")] = None,
    body: Annotated[str | None, typer.Option(
        help="Zenoh endpoint of the simulator's body link (`fleet sim --body-listen`): "
             "events and routes go there, as inside a real robot, so the robot sweeps on "
             "when the link to the coordinator is cut.", metavar="ENDPOINT")] = None,
) -> None:
    """Run this robot's agent on the bus: plan its region, drive it, report coverage."""
    import logging
    import signal
    import threading

    from fleet import bus
    from fleet.core.errors import fail, guarded
    from fleet.core.fleet_scenario import load_fleet_scenario
    from robot_agent.agent_process import run_agent

    sys.setswitchinterval(bus.GIL_SWITCH_S)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    guarded(lambda: bus.check_endpoint(connect))
    if body is not None:
        guarded(lambda: bus.check_endpoint(body))
        if tls is not None or robot == RobotKind.ROS2:
            fail("--body is the plain-TCP link inside a simulated robot: not with --tls, and a "
                 "ROS 2 robot's base runs in its agent")
    scenario = guarded(lambda: load_fleet_scenario(scenario_path))
    identity = None
    if tls is not None:
        if robot == RobotKind.ROS2:
            fail("--tls is for robots on the fleet's keys; a ROS 2 robot's topics are outside "
                 "the fleet's access list: run it without --tls")
        identity = guarded(lambda: bus.tls_identity(tls, robot_id))
    ros = None
    if robot == RobotKind.ROS2:
        ros = guarded(lambda: ros_robot(scenario, robot_id, ros_namespace, ros_keys, ros_domain,
                                        ros_distro, cmd_vel_stamped, initial_pose, sim_time))
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    bus.exit_with_parent()
    raise typer.Exit(guarded(lambda: run_agent(scenario, robot_id, [connect], stop, ros,
                                               identity, [body] if body else None)))


def ros_robot(scenario, robot_id: str, namespace: str | None, keys: RosKeys | None,
              domain: int | None, distro: RosDistro | None, stamped: bool | None,
              initial_pose: str | None, sim_time: bool):
    """The ROS 2 robot the flags describe, the scenario's ``ros2`` settings filling in."""
    import msgspec

    from fleet.core.fleet_scenario import Ros2Settings
    from fleet.ros2.keys import topic_name
    from robot_agent.ros_driver import RosRobot

    if robot_id not in scenario.robots:
        raise ValueError(f"robot {robot_id!r} is not in the scenario "
                         f"({', '.join(scenario.robot_ids)})")
    given = {"keys": keys, "domain": domain, "distro": distro, "cmd_vel_stamped": stamped}
    settings = msgspec.structs.replace(scenario.ros2 or Ros2Settings(),
                                       **{k: v for k, v in given.items() if v is not None})
    namespace = namespace if namespace is not None else "/" + robot_id
    topic_name(namespace, "odom")  # a bad namespace fails here, with one line
    start = parse_pose(initial_pose) if initial_pose else scenario.start(robot_id)
    return RosRobot(settings, namespace, start, sim_time)


@app.callback()
def agent() -> None:
    """One robot of the coverage fleet."""


def main() -> None:
    try:
        app()
    except KeyboardInterrupt:
        sys.exit(130)


if __name__ == "__main__":
    main()
