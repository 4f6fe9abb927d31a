"""The named choices of a run: the planner's next-cell rule, the simulator's fault kinds
and how ROS 2 robots are reached.

They live in the core because the scenario (``fleet.core.fleet_scenario``) names them
and every room reads the scenario; the planner and the simulator give them meaning.
"""

from __future__ import annotations

from enum import StrEnum


class Rule(StrEnum):
    """Next-cell rule of the BINN planner (``robot_agent.planner``)."""

    ZIGZAG = "zigzag"  # boustrophedon lanes, boundary first (this project's default)
    YANG_LUO = "yang-luo"  # argmax activity + turn term (Yang & Luo 2004)
    HEURISTIC = "heuristic"  # first uncovered neighbour in a fixed order (Lin 2019)


class FaultKind(StrEnum):
    """What a simulator fault does to a robot's body."""

    DIE = "die"  # stops for good; its agent is lost to the fleet
    STALL = "stall"  # stands still from then on, its agent keeps talking


class RosKeys(StrEnum):
    """How ROS 2 topics map onto zenoh key expressions (``fleet.ros2.keys``)."""

    RMW_ZENOH = "rmw_zenoh"  # <domain>/<topic>/<dds type>/<type hash>, with an attachment
    ROS2DDS = "ros2dds"  # zenoh-bridge-ros2dds: the topic name alone


class RosDistro(StrEnum):
    """The ROS 2 distribution whose type hashes rmw_zenoh keys carry."""

    HUMBLE = "humble"  # no type hashes: "TypeHashNotSupported"
    JAZZY = "jazzy"  # RIHS01 hashes (also Kilted and Rolling for the types used here)
