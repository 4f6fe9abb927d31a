"""The per-robot agent command line, `robot-agent`.

Today an agent plans its own robot's coverage offline (`robot-agent plan`, the same
command as `fleet plan`); the agent process that drives a robot over the fleet bus
joins it with the fleet runtime.
"""

from __future__ import annotations

import sys

import typer

from fleet.cli import plan

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="One robot of the coverage fleet.")
app.command("plan")(plan)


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
