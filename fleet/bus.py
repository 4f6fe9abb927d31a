"""The fleet bus: every key expression and message codec in one place.

Keys (``<f>`` is the fleet name):

    fleet/<f>/robot/<id>/state     pose, velocity, tick, sim time    (sim -> agent)
    fleet/<f>/sim/trajectory       states of the last ticks, batched  (sim -> coordinator)
    fleet/<f>/sim/ack              coordinator done with a batch      (coordinator -> sim)
    fleet/<f>/sim/history          all rows so far, queryable         (coordinator -> viewer)
    fleet/<f>/robot/<id>/cmd       velocity command for a tick        (agent -> sim)
    fleet/<f>/robot/<id>/intent    cells the agent is heading for     (agent -> peers)
    fleet/<f>/coverage/delta       newly covered cells                (agents -> coordinator)
    fleet/<f>/coverage/map         all covered cells, queryable       (coordinator -> all)
    fleet/<f>/assign/<id>          region assignment, queryable       (coordinator -> agent)
    fleet/<f>/progress             coverage %, sim time, robot states (coordinator -> all)
    fleet/<f>/visits/<id>          floor-completion points            (coordinator -> agent)
    fleet/<f>/done                 the run is over                    (coordinator -> all)
    fleet/<f>/alive/<role>[/<id>]  liveliness tokens (coordinator's "ready" last)

Lockstep (``--speed max``): the simulator publishes the states of tick k once every
live agent has answered tick k-1, and every TRAJECTORY_BATCH_TICKS ticks it waits for
the coordinator's ack of the batch it just sent, so the coordinator's decisions
(assignments, completion points, the end) take effect at a fixed tick.  Agents tag
intents and coverage deltas with their tick and apply a peer's message of tick j at
tick j + 1: with per-link FIFO delivery through the router, what an agent knows at a
tick never depends on timing, and a run is reproducible from its seed.

Messages are JSON objects with ``"schema": SCHEMA_VERSION`` and ``"type"``; ``decode``
validates the type and every field and raises ``MessageError`` with one line saying
what is wrong, so a process can log and drop a bad message and carry on.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any, ClassVar

SCHEMA_VERSION = 1
NO_BODY = 1e9  # near_dx/near_dy when no other body is in proximity range


class MessageError(ValueError):
    """A message that cannot be decoded; the text says why."""


def key(fleet: str, *parts: str) -> str:
    return "/".join(("fleet", fleet, *parts))


def state_key(fleet: str, robot: str) -> str:
    return key(fleet, "robot", robot, "state")


def cmd_key(fleet: str, robot: str) -> str:
    return key(fleet, "robot", robot, "cmd")


def intent_key(fleet: str, robot: str) -> str:
    return key(fleet, "robot", robot, "intent")


def assign_key(fleet: str, robot: str) -> str:
    return key(fleet, "assign", robot)


def visits_key(fleet: str, robot: str) -> str:
    return key(fleet, "visits", robot)


def alive_key(fleet: str, role: str, robot: str | None = None) -> str:
    return key(fleet, "alive", role) if robot is None else key(fleet, "alive", role, robot)


def robot_of(key_expr: str) -> str:
    """The robot id in ``fleet/<f>/robot/<id>/...`` or ``fleet/<f>/alive/agent/<id>``."""
    parts = str(key_expr).split("/")
    if len(parts) >= 4 and parts[2] in ("robot", "assign", "visits"):
        return parts[3]
    if len(parts) >= 5 and parts[2] == "alive":
        return parts[4]
    raise MessageError(f"no robot id in key {key_expr!r}")


def _check(value: Any, kind: Any, name: str) -> Any:
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or \
                not math.isfinite(value):
            raise MessageError(f"field {name!r} must be a finite number, got {value!r}")
        return float(value)
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise MessageError(f"field {name!r} must be an integer, got {value!r}")
        return value
    if kind is bool:
        if not isinstance(value, bool):
            raise MessageError(f"field {name!r} must be true or false, got {value!r}")
        return value
    if kind is str:
        if not isinstance(value, str):
            raise MessageError(f"field {name!r} must be a string, got {value!r}")
        return value
    if kind == "cells":
        if not isinstance(value, list) or not all(
                isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value):
            raise MessageError(f"field {name!r} must be a list of cell ids >= 0")
        return value
    if kind == "points":
        if not isinstance(value, list) or not all(
                isinstance(p, list) and len(p) == 4 and all(
                    isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                    for v in p) for p in value):
            raise MessageError(f"field {name!r} must be a list of [x, y, row, col] numbers")
        return [[float(v) for v in p] for p in value]
    if kind == "robots":
        if not isinstance(value, dict):
            raise MessageError(f"field {name!r} must be an object")
        return value
    raise AssertionError(kind)


@dataclass
class Message:
    """Base of all bus messages; subclasses list their fields with ``SCHEMA`` kinds."""

    TYPE: ClassVar[str] = ""
    SCHEMA: ClassVar[dict[str, Any]] = {}

    def encode(self) -> bytes:
        return json.dumps({"schema": SCHEMA_VERSION, "type": self.TYPE, **asdict(self)},
                          separators=(",", ":")).encode()


@dataclass
class RobotStateMsg(Message):
    TYPE: ClassVar[str] = "state"
    SCHEMA: ClassVar[dict[str, Any]] = {"robot": str, "tick": int, "t": float, "x": float,
                                        "y": float, "theta": float, "v": float,
                                        "omega": float, "alive": bool, "collisions": int,
                                        "near_dx": float, "near_dy": float}
    robot: str
    tick: int
    t: float
    x: float
    y: float
    theta: float
    v: float = 0.0
    omega: float = 0.0
    alive: bool = True
    collisions: int = 0
    near_dx: float = NO_BODY  # offset [m] to the nearest other body, NO_BODY if none near
    near_dy: float = NO_BODY


@dataclass
class TrajectoryMsg(Message):
    """Rows (t, x, y, theta) of every robot since the last batch, up to and including
    tick ``tick``; ``final`` ends them."""

    TYPE: ClassVar[str] = "trajectory"
    SCHEMA: ClassVar[dict[str, Any]] = {"tick": int, "rows": "robots", "final": bool}
    tick: int = 0
    rows: dict = field(default_factory=dict)
    final: bool = False


def trajectory_rows(msg: TrajectoryMsg) -> dict[str, list[tuple[float, float, float, float]]]:
    """The well-formed (t, x, y, theta) rows of a batch per robot; malformed rows dropped
    (``rows`` is only checked to be an object on receipt)."""
    out = {}
    for r, batch in msg.rows.items():
        if not isinstance(batch, list):
            continue
        out[r] = [tuple(float(v) for v in row) for row in batch
                  if isinstance(row, list) and len(row) == 4 and all(
                      isinstance(v, int | float) and not isinstance(v, bool) for v in row)]
    return out


@dataclass
class AckMsg(Message):
    """The coordinator has acted on the trajectory batch of tick ``tick``."""

    TYPE: ClassVar[str] = "ack"
    SCHEMA: ClassVar[dict[str, Any]] = {"tick": int}
    tick: int


@dataclass
class CommandMsg(Message):
    TYPE: ClassVar[str] = "cmd"
    SCHEMA: ClassVar[dict[str, Any]] = {"robot": str, "tick": int, "v": float, "omega": float}
    robot: str
    tick: int
    v: float
    omega: float


@dataclass
class IntentMsg(Message):
    TYPE: ClassVar[str] = "intent"
    SCHEMA: ClassVar[dict[str, Any]] = {"robot": str, "tick": int, "cell": int,
                                        "next": "cells", "mode": str, "visits": int,
                                        "x": float, "y": float}
    robot: str
    tick: int
    cell: int
    next: list[int] = field(default_factory=list)
    mode: str = "moving"
    visits: int = 0
    x: float = 0.0
    y: float = 0.0


@dataclass
class VisitsMsg(Message):
    TYPE: ClassVar[str] = "visits"
    SCHEMA: ClassVar[dict[str, Any]] = {"robot": str, "points": "points"}
    robot: str
    points: list[list[float]] = field(default_factory=list)


@dataclass
class CoverageDeltaMsg(Message):
    TYPE: ClassVar[str] = "coverage_delta"
    SCHEMA: ClassVar[dict[str, Any]] = {"robot": str, "tick": int, "cells": "cells"}
    robot: str
    tick: int
    cells: list[int]


@dataclass
class CoverageMapMsg(Message):
    TYPE: ClassVar[str] = "coverage_map"
    SCHEMA: ClassVar[dict[str, Any]] = {"n_cells": int, "cells": "cells", "t": float}
    n_cells: int
    cells: list[int]
    t: float = 0.0


@dataclass
class AssignmentMsg(Message):
    TYPE: ClassVar[str] = "assign"
    SCHEMA: ClassVar[dict[str, Any]] = {"robot": str, "revision": int, "cells": "cells"}
    robot: str
    revision: int
    cells: list[int]


@dataclass
class ProgressMsg(Message):
    TYPE: ClassVar[str] = "progress"
    SCHEMA: ClassVar[dict[str, Any]] = {"t": float, "coverage_pct": float, "covered": int,
                                        "n_cells": int, "robots": "robots"}
    t: float
    coverage_pct: float
    covered: int
    n_cells: int
    robots: dict = field(default_factory=dict)


@dataclass
class DoneMsg(Message):
    TYPE: ClassVar[str] = "done"
    SCHEMA: ClassVar[dict[str, Any]] = {"reason": str, "t": float}
    reason: str
    t: float = 0.0


MESSAGE_TYPES: dict[str, type[Message]] = {
    m.TYPE: m for m in (RobotStateMsg, TrajectoryMsg, AckMsg, CommandMsg, IntentMsg,
                        CoverageDeltaMsg, CoverageMapMsg, AssignmentMsg, VisitsMsg,
                        ProgressMsg, DoneMsg)
}


def decode(payload: bytes, expected: type[Message] | None = None) -> Message:
    """Parse and validate one message (of type ``expected`` if given)."""
    try:
        data = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MessageError(f"not JSON ({exc.__class__.__name__})") from None
    if not isinstance(data, dict):
        raise MessageError("not a JSON object")
    if data.get("schema") != SCHEMA_VERSION:
        raise MessageError(f"schema version {data.get('schema')!r}, expected {SCHEMA_VERSION}")
    cls = MESSAGE_TYPES.get(data.get("type"))
    if cls is None:
        raise MessageError(f"unknown message type {data.get('type')!r}")
    if expected is not None and cls is not expected:
        raise MessageError(f"expected a {expected.TYPE!r} message, got {cls.TYPE!r}")
    values = {}
    names = {f.name for f in fields(cls)}
    for name, kind in cls.SCHEMA.items():
        if name not in data:
            raise MessageError(f"{cls.TYPE} message lacks field {name!r}")
        values[name] = _check(data[name], kind, name)
    extra = set(data) - names - {"schema", "type"}
    if extra:
        raise MessageError(f"{cls.TYPE} message has unknown fields {sorted(extra)}")
    return cls(**values)


def decode_sample(sample, expected: type[Message], log) -> Message | None:
    """Decode a zenoh sample's payload; log and return None when it is not valid."""
    try:
        return decode(sample.payload.to_bytes(), expected)
    except MessageError as exc:
        log.warning("dropped a message on %s: %s", sample.key_expr, exc)
        return None


def session_config(mode: str, listen: list[str] | None = None,
                   connect: list[str] | None = None, lease_ms: int = 3000):
    """A zenoh config: multicast scouting off, a short lease, clients wait for the router."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
        conf.insert_json5("connect/timeout_ms", "-1")
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("transport/link/tx/lease", str(lease_ms))
    return conf
