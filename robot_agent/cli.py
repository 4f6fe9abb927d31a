"""The per-robot agent command line, `robot-agent`.

Today an agent plans its robot's coverage offline (`robot-agent plan`); the agent that
drives a robot over the fleet bus joins it with the fleet runtime.
"""

from __future__ import annotations

from fleet.cli import app as fleet_app


def main() -> None:
    """`robot-agent plan ...` is `fleet plan ...` for one robot."""
    from fleet.cli import main as fleet_main

    fleet_app.info.name = "robot-agent"
    fleet_main()


if __name__ == "__main__":
    main()
