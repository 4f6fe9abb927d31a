"""Bad bus messages for the fuzz tests: seeded mutations of valid messages that no
receiver may accept, each paired with the key it is published on.

Every payload is wrong by construction (never a valid message that happens to come out
of a mutation): random bytes, cut JSON, a field of the wrong type, a negative count, a
NaN or infinite number, an unknown field, an old schema version, an array longer than
the schema allows, a robot outside the fleet, a cell outside the grid, a robot's message
on another robot's key, a valid message of another type than the key carries.
"""

from __future__ import annotations

import json
from collections.abc import Iterator

import msgspec
import numpy as np

from fleet import bus
from fleet.core.robot_base import EventKind


def valid_messages(robots: list[str], n_cells: int) -> dict[type[bus.Message], bus.Message]:
    """One valid message of each type for a fleet of ``robots`` on ``n_cells`` cells."""
    r = robots[0]
    return {
        bus.StateMsg: bus.StateMsg(robot=r, t=1.0, x=1.0, y=2.0, theta=0.5),
        bus.EventMsg: bus.EventMsg(robot=r, seq=1, tick=20, t=1.0, kind=EventKind.DONE,
                                   x=1.0, y=2.0, theta=0.0, seen={r: 0}),
        bus.RouteMsg: bus.RouteMsg(robot=r, seq=1, route_id=1, waypoints=[(1.0, 2.0)]),
        bus.IntentMsg: bus.IntentMsg(robot=r, seq=1, tick=20, cell=0, next=[1],
                                     covered=[0, 1]),
        bus.TrajectoryMsg: bus.TrajectoryMsg(tick=20, rows={r: [(1.0, 1.0, 2.0, 0.0)]},
                                             seen={r: 1}),
        bus.AckMsg: bus.AckMsg(tick=20, assignments={r: [0, 1]}),
        bus.CoverageMapMsg: bus.CoverageMapMsg(n_cells=n_cells, cells=[0, 1]),
        bus.AssignmentMsg: bus.AssignmentMsg(robot=r, revision=1, cells=[0, 1]),
        bus.ProgressMsg: bus.ProgressMsg(t=1.0, coverage_pct=5.0, covered=2, n_cells=n_cells),
        bus.DoneMsg: bus.DoneMsg(reason="complete"),
    }


def fleet_keys(fleet: str, robots: list[str]) -> dict[str, type[bus.Message]]:
    """Every key the fleet's processes listen on, with the type it carries."""
    keys: dict[str, type[bus.Message]] = {
        bus.key(fleet, "sim", "trajectory"): bus.TrajectoryMsg,
        bus.key(fleet, "sim", "ack"): bus.AckMsg,
        bus.key(fleet, "coverage", "map"): bus.CoverageMapMsg,
        bus.key(fleet, "progress"): bus.ProgressMsg,
        bus.key(fleet, "done"): bus.DoneMsg,
    }
    for r in robots:
        keys[bus.robot_key(fleet, r, "route")] = bus.RouteMsg
        keys[bus.robot_key(fleet, r, "event")] = bus.EventMsg
        keys[bus.robot_key(fleet, r, "state")] = bus.StateMsg
        keys[bus.robot_key(fleet, r, "intent")] = bus.IntentMsg
        keys[bus.assign_key(fleet, r)] = bus.AssignmentMsg
    return keys


WRONG_TYPES = ["x", [1], {"a": 1}, True, None, 1.5]
LISTS = {  # field -> what one more than the schema allows looks like
    "waypoints": lambda n: [[0.0, 0.0]] * n, "cells": lambda n: [0] * n,
    "covered": lambda n: [0] * n, "next": lambda n: [0] * n,
}
LIMITS = {"waypoints": bus.MAX_POINTS, "cells": bus.MAX_CELLS, "covered": bus.MAX_CELLS,
          "next": bus.MAX_CELLS}


def _robot_fields(data: dict) -> list[str]:
    return [k for k in ("robot",) if k in data]


def bad_messages(rng: np.random.Generator, fleet: str, robots: list[str], n_cells: int,
                 n: int, huge: int = 2) -> Iterator[tuple[str, bytes]]:
    """``n`` (key, payload) pairs, every payload invalid for its key; ``huge`` of them
    carry an array one element longer than the schema allows (megabytes each)."""
    keys = fleet_keys(fleet, robots)
    key_list = sorted(keys)
    valid = valid_messages(robots, n_cells)
    stranger = "robot_" + "9" * 6
    for i in range(n):
        key = key_list[int(rng.integers(len(key_list)))]
        kind = keys[key]
        own = key.split("/")[3] if key.split("/")[2] in ("robot", "assign") else robots[0]
        msg = valid[kind]
        if "robot" in msg.__struct_fields__:
            msg = msgspec.structs.replace(msg, robot=own)
        data = msgspec.to_builtins(msg)
        fields = [f for f in data if f not in ("type", "schema")]
        how = int(rng.integers(12)) if i >= huge else 12
        if how == 0:
            payload = rng.bytes(int(rng.integers(0, 200)))
            if payload[:1] in (b"{", b"[", b" ", b"\t", b"\n", b"\r"):
                payload = b"\xff" + payload  # never accidentally JSON
        elif how == 1:
            text = json.dumps(data).encode()
            payload = text[:int(rng.integers(0, len(text) - 1))]
        elif how == 2:
            field = fields[int(rng.integers(len(fields)))]
            wrong = [w for w in WRONG_TYPES if type(w) is not type(data[field])]
            data[field] = wrong[int(rng.integers(len(wrong)))]
            payload = json.dumps(data).encode()
        elif how == 3:
            counts = [f for f in ("seq", "tick", "covered", "n_cells", "wake_ticks", "visits")
                      if isinstance(data.get(f), int) and not isinstance(data.get(f), bool)]
            if counts:
                data[counts[int(rng.integers(len(counts)))]] = -int(rng.integers(1, 10**6))
            else:
                data["schema"] = -1
            payload = json.dumps(data).encode()
        elif how == 4:
            numbers = [f for f in fields if isinstance(data[f], float)]
            text = json.dumps(data)
            if numbers:
                field = numbers[int(rng.integers(len(numbers)))]
                bad = ["NaN", "Infinity", "-Infinity", "1e999"][int(rng.integers(4))]
                text = text.replace(f'"{field}": {json.dumps(data[field])}', f'"{field}": {bad}')
            else:
                text = text[:-1] + ', "t": NaN}'
            payload = text.encode()
        elif how == 5:
            data[f"unknown_{int(rng.integers(100))}"] = 1
            payload = json.dumps(data).encode()
        elif how == 6:
            data["schema"] = int(rng.choice([0, 1, 3, 99]))
            payload = json.dumps(data).encode()
        elif how == 7:  # a robot outside the fleet, where messages name robots
            named = [f for f in ("rows", "seen", "assignments", "visits", "robots") if
                     isinstance(data.get(f), dict)]
            if "robot" in data:
                data["robot"] = stranger
            elif named:
                data[named[0]] = {stranger: next(iter(data[named[0]].values()), 0)}
            elif "lost" in data:
                data["lost"] = [stranger] if kind is bus.TrajectoryMsg else {stranger: [0, 0]}
            else:
                data["robot"] = stranger  # an unknown field where there is none
            payload = json.dumps(data).encode()
        elif how == 8 and n_cells is not None:  # a cell outside the grid
            lists = [f for f in ("cells", "covered", "next") if f in data]
            if lists:
                data[lists[0]] = [0, n_cells + int(rng.integers(0, 10**6))]
            elif "assignments" in data:
                data["assignments"] = {robots[0]: [n_cells]}
            else:
                data["tick"] = "late"
            payload = json.dumps(data).encode()
        elif how == 9 and "robot" in data and len(robots) > 1:  # another robot's message
            data["robot"] = next(r for r in robots if r != own)
            payload = json.dumps(data).encode()
        elif how == 10:  # a valid message of another type than the key carries
            others = [m for t, m in valid.items() if t is not kind]
            payload = others[int(rng.integers(len(others)))].encode()
        elif how == 11:
            payload = json.dumps([data]).encode()
        else:  # how == 12 (and where a rule above does not apply): a huge array
            lists = [f for f in LISTS if f in data]
            if lists and how == 12:
                field = lists[0]
                data[field] = LISTS[field](LIMITS[field] + 1)
            else:
                data["type"] = "teleport"
            payload = json.dumps(data).encode()
        yield key, payload
