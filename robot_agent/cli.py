"""The per-robot agent command line, `robot-agent run`: one robot's planner on the
fleet bus (offline plans are `fleet plan`)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="One robot of the coverage fleet.")


@app.command("run")
def run(
    scenario_path: Annotated[Path, typer.Option("--scenario", help="Fleet scenario JSON.")],
    robot_id: Annotated[str, typer.Option("--id", help="Robot id, e.g. robot_1.")],
    connect: Annotated[str, typer.Option(help="Zenoh endpoint of the coordinator.")] =
        "tcp/127.0.0.1:7447",
) -> None:
    """Run this robot's agent on the bus: plan its region, drive it, report coverage."""
    import logging
    import signal
    import threading

    from fleet import bus
    from fleet.core.errors import guarded
    from fleet.core.fleet_scenario import load_fleet_scenario
    from robot_agent.agent_process import run_agent

    sys.setswitchinterval(bus.GIL_SWITCH_S)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    guarded(lambda: bus.check_endpoint(connect))
    scenario = guarded(lambda: load_fleet_scenario(scenario_path))
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    bus.exit_with_parent()
    raise typer.Exit(guarded(lambda: run_agent(scenario, robot_id, [connect], stop)))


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
