"""The fleet bus: every key expression and message type in one place.

Keys (``<f>`` is the fleet name):

    fleet/<f>/robot/<id>/route     route to follow, or a hold         (agent -> base)
    fleet/<f>/robot/<id>/event     done / blocked / stuck / bumped /  (base -> agent)
                                   wake / news, with pose and tick
    fleet/<f>/robot/<id>/state     pose, velocity, about 1 Hz         (base -> all)
    fleet/<f>/robot/<id>/intent    cell, next cell, mode, newly       (agent -> peers,
                                   covered cells                        coordinator)
    fleet/<f>/sim/trajectory       rows of the last ticks, batched    (sim -> coordinator)
    fleet/<f>/sim/ack              the coordinator's actions on a     (coordinator -> sim,
                                   batch (regions, points, losses)      agents)
    fleet/<f>/sim/history          all rows so far, queryable         (coordinator -> viewer)
    fleet/<f>/coverage/map         all covered cells, queryable       (coordinator -> all)
    fleet/<f>/assign/<id>          region assignment, queryable       (coordinator -> all)
    fleet/<f>/progress             coverage %, sim time, robot modes  (coordinator -> all)
    fleet/<f>/done                 the run is over                    (coordinator -> all)
    fleet/<f>/alive/<role>[/<id>]  liveliness tokens (coordinator's "ready" last)

The robot interface (route, event, state) is described for driver writers in
``docs/robot-interface.md``.

Event-driven lockstep (``--speed max``, see ``fleet.sim.lockstep``): the simulator runs
the robot bases itself and stops only at a tick where a base has an event; it asks the
agents concerned one at a time in robot order and waits for each answer.  Every event
carries ``seen`` (how many answers the simulator has had from each robot so far) and
``acked`` (the last batch whose ack it applied): before deciding, an agent waits until
it holds every peer intent and ack up to those, and applies nothing newer, so what an
agent knows at an event never depends on timing.  The coordinator does the same with
the ``seen`` of each trajectory batch.  A run is thus reproducible from its seed.

Messages are msgspec structs, JSON on the wire, tagged by ``"type"`` and carrying
``"schema": SCHEMA_VERSION``; ``decode`` checks every field (types, ranges, finite
numbers; unknown fields are refused) and raises ``MessageError`` with one line saying
what is wrong, so a process can log and drop a bad message and carry on.
"""

from __future__ import annotations

import json
import socket
import threading
from pathlib import Path
from typing import Annotated, Literal

import msgspec

from fleet.core.robot_base import EventKind

SCHEMA_VERSION = 2

Finite = Annotated[float, msgspec.Meta(ge=-1e9, le=1e9)]  # NaN and inf are refused
Cell = Annotated[int, msgspec.Meta(ge=0)]
Count = Annotated[int, msgspec.Meta(ge=0)]
RobotId = Annotated[str, msgspec.Meta(min_length=1, max_length=64)]
XY = tuple[Finite, Finite]
Row = tuple[Finite, Finite, Finite, Finite]  # t [s], x [m], y [m], theta [rad]
# x [m], y [m], origin row, origin col (-1, -1: no straight move reaches the point; it is
# driven to along its run only), edge run (-1: a lone point), place along the run
VisitPoint = tuple[Finite, Finite, Finite, Finite, Finite, Finite]
# Sizes far above any real run's, so that a huge array is refused before it is used.
MAX_CELLS, MAX_POINTS, MAX_ROBOTS = 4_000_000, 200_000, 256
MAX_CONTACTS = 1000  # contacts a run record lists one by one (it counts them all)
Cells = Annotated[list[Cell], msgspec.Meta(max_length=MAX_CELLS)]
Points = Annotated[list[XY], msgspec.Meta(max_length=MAX_POINTS)]
Text = Annotated[str, msgspec.Meta(max_length=200)]
MAX_LOOKAHEAD_M = 10.0
MAX_TOLERANCE_M = 0.1


class MessageError(ValueError):
    """A message that cannot be decoded; the text says why."""


def key(fleet: str, *parts: str) -> str:
    return "/".join(("fleet", fleet, *parts))


def robot_key(fleet: str, robot: str, kind: str) -> str:
    """``fleet/<f>/robot/<id>/<kind>``: route, event, state or intent."""
    return key(fleet, "robot", robot, kind)


def assign_key(fleet: str, robot: str) -> str:
    return key(fleet, "assign", robot)


def alive_key(fleet: str, role: str, robot: str | None = None) -> str:
    return key(fleet, "alive", role) if robot is None else key(fleet, "alive", role, robot)


def robot_of(key_expr: str) -> str:
    """The robot id in ``fleet/<f>/robot/<id>/...`` or ``fleet/<f>/alive/agent/<id>``."""
    parts = str(key_expr).split("/")
    if len(parts) >= 4 and parts[2] in ("robot", "assign"):
        return parts[3]
    if len(parts) >= 5 and parts[2] == "alive":
        return parts[4]
    raise MessageError(f"no robot id in key {key_expr!r}")


class Message(msgspec.Struct, tag_field="type", forbid_unknown_fields=True, kw_only=True):
    """Base of all bus messages."""

    schema: Literal[2] = SCHEMA_VERSION

    @property
    def TYPE(self) -> str:  # noqa: N802 (the wire tag)
        return type(self).__struct_config__.tag

    def encode(self) -> bytes:
        return msgspec.json.encode(self)


class StateMsg(Message, tag="state"):
    """A robot base's low-rate state (about 1 Hz): map-frame pose [m, rad], velocity
    [m/s, rad/s], sim time [s], whether it still works, its contact count."""

    robot: RobotId
    t: Finite
    x: Finite
    y: Finite
    theta: Finite
    v: Finite = 0.0
    omega: Finite = 0.0
    alive: bool = True
    collisions: Count = 0


class EventMsg(Message, tag="event"):
    """The base asks its agent for a decision: ``kind`` happened at ``tick`` (sim time
    ``t`` [s]) to route ``route_id``, the robot standing at (x, y, theta) [m, rad].
    ``seq`` counts the robot's events from 1; ``seen`` and ``acked`` are the lockstep
    barrier (see the module docstring)."""

    robot: RobotId
    seq: Count
    tick: Count
    t: Finite
    kind: EventKind
    x: Finite
    y: Finite
    theta: Finite
    route_id: int = -1
    seen: Annotated[dict[RobotId, Count], msgspec.Meta(max_length=MAX_ROBOTS)] = {}
    acked: int = -1


class RouteMsg(Message, tag="route"):
    """The agent's answer to event ``seq``: follow ``waypoints`` [m] as route
    ``route_id``; with ``append``, extend the route being followed (no waypoints and
    ``append``: go on as you are); no waypoints: stand still and send a ``wake`` event
    after ``wake_ticks`` ticks (0: only on news).  ``lookahead_m`` > 0: send a
    ``near_end`` event once the robot is that close to the last waypoint [m].
    ``flow``: indices into ``waypoints`` of turns to drive through (checked by the
    agent, ``fleet.core.cornering``; 0 on an append: a lane's U-turn through the old
    last waypoint, see ``fleet.core.controller``); ``tolerance_m`` > 0: reach the waypoints this
    closely (a route along a wall), instead of the base's own tolerance."""

    robot: RobotId
    seq: Count
    route_id: int
    waypoints: Points = []
    append: bool = False
    wake_ticks: Count = 0
    lookahead_m: Annotated[float, msgspec.Meta(ge=0.0, le=MAX_LOOKAHEAD_M)] = 0.0
    flow: Annotated[list[Count], msgspec.Meta(max_length=MAX_POINTS)] = []
    tolerance_m: Annotated[float, msgspec.Meta(ge=0.0, le=MAX_TOLERANCE_M)] = 0.0


class IntentMsg(Message, tag="intent"):
    """What an agent decided at event ``seq`` (tick ``tick``): the cell it stands on,
    the cells it heads for, its mode, its pending completion points (as of the
    coordinator's hand-out ``points_seen``), where it is [m], and the cells it newly
    covered."""

    robot: RobotId
    seq: Count
    tick: Count
    cell: int
    next: Cells = []
    mode: Text = "moving"
    visits: Count = 0
    points_seen: Count = 0
    x: Finite = 0.0
    y: Finite = 0.0
    covered: Cells = []


class Contact(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """A body touched something: at ``t`` [s], robot ``robot`` with ``with_what`` (a
    wall, a robot id, or ``obstacle <n>``: a moving obstacle such as a person)."""

    t: Finite
    robot: RobotId
    with_what: Annotated[str, msgspec.Meta(min_length=1, max_length=80)]


class TrajectoryMsg(Message, tag="trajectory"):
    """Rows (t, x, y, theta) of every robot since the last batch, up to and including
    tick ``tick``; ``seen`` the answers the simulator has had per robot, ``lost`` the
    robots it no longer asks (agent gone, or body dead), ``rejoined`` lost robots whose
    agents are back, ``cut_off`` robots whose agents it hears only on the body link
    (cut off from the fleet, still driving; ``fleet.sim.process.AgentsOnBus``); ``final``
    ends the rows.  The final batch of a simulator also says
    every contact of the run (``contacts_total``; the first MAX_CONTACTS of them in
    ``contacts``); None where nobody knows them (real robots)."""

    tick: Count = 0
    rows: Annotated[dict[RobotId, Annotated[list[Row], msgspec.Meta(max_length=MAX_POINTS)]],
                    msgspec.Meta(max_length=MAX_ROBOTS)] = {}
    final: bool = False
    seen: Annotated[dict[RobotId, Count], msgspec.Meta(max_length=MAX_ROBOTS)] = {}
    lost: Annotated[list[RobotId], msgspec.Meta(max_length=MAX_ROBOTS)] = []
    rejoined: Annotated[list[RobotId], msgspec.Meta(max_length=MAX_ROBOTS)] = []
    cut_off: Annotated[list[RobotId], msgspec.Meta(max_length=MAX_ROBOTS)] = []
    contacts: Annotated[list[Contact], msgspec.Meta(max_length=MAX_CONTACTS)] | None = None
    contacts_total: Count = 0


class AckMsg(Message, tag="ack"):
    """The coordinator has acted on the batch of tick ``tick``: new regions
    (``assignments``, revision ``revision``), new completion points (``visits``), lost
    robots' bodies (x, y) [m], robots that take part again (``rejoined``: their bodies
    are robots again); ``end`` non-empty ends the run (the reason).  ``points`` counts
    the hand-outs of completion points so far: agents echo the last they applied."""

    tick: Count
    revision: Count = 0
    points: Count = 0
    assignments: Annotated[dict[RobotId, Cells], msgspec.Meta(max_length=MAX_ROBOTS)] = {}
    visits: Annotated[dict[RobotId, Annotated[list[VisitPoint],
                                              msgspec.Meta(max_length=MAX_POINTS)]],
                      msgspec.Meta(max_length=MAX_ROBOTS)] = {}
    lost: Annotated[dict[RobotId, XY], msgspec.Meta(max_length=MAX_ROBOTS)] = {}
    rejoined: Annotated[list[RobotId], msgspec.Meta(max_length=MAX_ROBOTS)] = []
    end: Text = ""


class CoverageMapMsg(Message, tag="coverage_map"):
    n_cells: Count
    cells: Cells
    t: Finite = 0.0


class AssignmentMsg(Message, tag="assign"):
    robot: RobotId
    revision: Count
    cells: Cells


class RobotProgress(msgspec.Struct, forbid_unknown_fields=True):
    mode: Text = "starting"
    alive: bool = True


class ProgressMsg(Message, tag="progress"):
    t: Finite
    coverage_pct: Finite
    covered: Count
    n_cells: Count
    robots: Annotated[dict[RobotId, RobotProgress], msgspec.Meta(max_length=MAX_ROBOTS)] = {}


class DoneMsg(Message, tag="done"):
    reason: Text
    t: Finite = 0.0


MESSAGE_TYPES: dict[str, type[Message]] = {
    m.__struct_config__.tag: m for m in (StateMsg, EventMsg, RouteMsg, IntentMsg,
                                         TrajectoryMsg, AckMsg, CoverageMapMsg,
                                         AssignmentMsg, ProgressMsg, DoneMsg)
}
_DECODER = msgspec.json.Decoder(StateMsg | EventMsg | RouteMsg | IntentMsg | TrajectoryMsg
                                | AckMsg | CoverageMapMsg | AssignmentMsg | ProgressMsg
                                | DoneMsg)


def decode(payload: bytes, expected: type[Message] | None = None) -> Message:
    """Parse and validate one message (of type ``expected`` if given)."""
    try:
        msg = _DECODER.decode(payload)
    except msgspec.ValidationError as exc:
        text = str(exc)
        if "$.schema" in text:
            raise MessageError(f"schema version: {text}, expected {SCHEMA_VERSION}") from None
        if "$.type" in text or "tag" in text:
            raise MessageError(f"unknown message type ({text})") from None
        raise MessageError(text.replace("\n", " ")) from None
    except msgspec.DecodeError as exc:
        raise MessageError(f"not a JSON message ({exc})".replace("\n", " ")) from None
    if expected is not None and not isinstance(msg, expected):
        raise MessageError(f"expected a {expected.__struct_config__.tag!r} message, "
                           f"got {msg.TYPE!r}")
    return msg


class FleetContext(msgspec.Struct, frozen=True):
    """What a well-formed message must also agree with: the fleet's robots, and the
    number of coverage cells (None where the process does not know the grid)."""

    robots: frozenset[str]
    n_cells: int | None = None

    def check(self, msg: Message, key_expr: str = "") -> None:
        """MessageError when ``msg`` names a robot outside the fleet, a cell outside the
        grid, or another robot than its key."""
        named = set()
        cells: list[list[int]] = []
        match msg:
            case StateMsg() | RouteMsg():
                named.add(msg.robot)
            case EventMsg():
                named |= {msg.robot, *msg.seen}
            case IntentMsg():
                named.add(msg.robot)
                cells += [msg.next, msg.covered, [max(msg.cell, 0)]]
            case AssignmentMsg():
                named.add(msg.robot)
                cells.append(msg.cells)
            case TrajectoryMsg():
                named |= {*msg.rows, *msg.seen, *msg.lost}
            case AckMsg():
                named |= {*msg.assignments, *msg.visits, *msg.lost}
                cells += list(msg.assignments.values())
            case CoverageMapMsg():
                if self.n_cells is not None and msg.n_cells != self.n_cells:
                    raise MessageError(f"coverage map of {msg.n_cells} cells, the grid has "
                                       f"{self.n_cells}")
                cells.append(msg.cells)
            case ProgressMsg():
                named |= set(msg.robots)
        strangers = named - self.robots
        if strangers:
            raise MessageError(f"names robots outside the fleet: {sorted(strangers)[:3]}")
        if self.n_cells is not None:
            top = max((max(c) for c in cells if c), default=-1)
            if top >= self.n_cells:
                raise MessageError(f"names cell {top}, the grid has {self.n_cells}")
        robot = getattr(msg, "robot", None)
        if robot is not None and key_expr:
            try:
                owner = robot_of(key_expr)
            except MessageError:
                return  # a key of no robot (queries, fleet-wide keys)
            if owner != robot:
                raise MessageError(f"a message of {robot} on {owner}'s key")


def decode_sample(sample, expected: type[Message], log,
                  context: FleetContext | None = None) -> Message | None:
    """Decode a zenoh sample's payload (and check it against ``context``); log and
    return None when it is not valid."""
    try:
        msg = decode(sample.payload.to_bytes(), expected)
        if context is not None:
            context.check(msg, str(sample.key_expr))
        return msg
    except MessageError as exc:
        log.warning("dropped a message on %s: %s", sample.key_expr, exc)
        return None


# A bus process hands the GIL to its zenoh callbacks this often [s] (Python's default is
# 5 ms): in lockstep every answer crosses several processes' callbacks, and a busy main
# thread would hold each for up to the switch interval (measured: 78x -> 100x real time
# on the bundled map).
GIL_SWITCH_S = 1e-4
BARRIER_TIMEOUT_S = 10.0  # how long to wait for the messages a batch or an event counts


def publisher(session, key_expr: str, express: bool = True):
    """A publisher for what must arrive (congestion blocks rather than drops), in order;
    ``express``: without batching delay."""
    import zenoh

    return session.declare_publisher(key_expr, congestion_control=zenoh.CongestionControl.BLOCK,
                                     express=express)


def wait_for_token(session, key_expr: str, deadline_s: float) -> bool:
    """Wait until a liveliness token on ``key_expr`` exists (history included)."""
    import zenoh

    seen = threading.Event()

    def on_token(sample):
        if sample.kind == zenoh.SampleKind.PUT:
            seen.set()

    sub = session.liveliness().declare_subscriber(key_expr, on_token, history=True)
    try:
        return seen.wait(deadline_s)
    finally:
        sub.undeclare()


def free_port() -> int:
    """A TCP port on loopback that is free now (zenoh cannot report a port-0 listener's)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


PARENT_ENV = "FLEET_PARENT_PID"  # set by `fleet up` for the parts it starts


def exit_with_parent(poll_s: float = 1.0) -> None:
    """When started by `fleet up` (``PARENT_ENV`` names its pid), send this process
    SIGTERM once that parent is gone, so that a killed `fleet up` leaves nothing behind."""
    import os
    import signal

    parent = os.environ.get(PARENT_ENV, "")
    if not parent.isdigit():
        return

    def watch() -> None:
        while True:
            try:
                os.kill(int(parent), 0)
            except ProcessLookupError:
                os.kill(os.getpid(), signal.SIGTERM)
                return
            except PermissionError:
                pass  # alive, someone else's (a recycled pid): keep watching
            threading.Event().wait(poll_s)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


CONNECT_ATTEMPT_MS = 1000  # a client tries the router this long, then looks at its stop
LEASE_MS = 3000  # a session that hears nothing from its peer this long closes it
# The router closes a link whose queue stays full this long [us] (zenoh's default: 5 s).
# A peer cut off mid-run stops reading; every message routed to it blocks the router's
# routing of everything else, so the whole fleet waited (the sim's batches unacked, the
# other agents unanswered) and the cut-off peer's lease lapse was never handled (measured
# with a 4 KB send buffer: no progress 10 s after the cut).  Closing within a third of the
# lease unblocks the others before their own links' waits and leases run out.
ROUTER_BLOCK_CLOSE_US = 1_000_000


def check_endpoint(endpoint: str) -> str:
    """``endpoint`` when zenoh can parse it, else ValueError with one line."""
    import zenoh

    try:
        zenoh.Config().insert_json5("connect/endpoints", json.dumps([endpoint]))
    except zenoh.ZError:
        raise ValueError(f"{endpoint!r} is not a zenoh endpoint; write <protocol>/<address>, "
                         "e.g. tcp/127.0.0.1:7447") from None
    return endpoint


# The identities of a fleet's processes besides its robots (whose identity is the robot
# id): the names their TLS certificates carry (``fleet.run.certs``).
ROLES = ("coordinator", "sim", "supervisor", "viewer")


class Tls(msgspec.Struct, frozen=True):
    """A process's identity on a fleet bus run over mutual TLS: the fleet's CA
    certificate, and the process's own certificate and private key (PEM file paths).
    The certificate's common name is the identity the access list knows it by."""

    ca: str
    cert: str
    key: str


def tls_identity(directory: Path, identity: str) -> Tls:
    """The TLS files of ``identity`` in a certificate directory (made by `fleet certs`);
    ValueError with one line when one is missing."""
    d = Path(directory)
    files = Tls(ca=str(d / "ca.pem"), cert=str(d / f"{identity}.pem"),
                key=str(d / f"{identity}.key"))
    for path in (files.ca, files.cert, files.key):
        if not Path(path).is_file():
            raise ValueError(f"no {path}: make the fleet's certificates with "
                             f"`fleet certs {directory} --robots N` (identity {identity!r})")
    return files


def tls_endpoint(endpoint: str) -> str:
    """``endpoint`` on the TLS link: tcp/HOST:PORT becomes tls/HOST:PORT, 127.0.0.1 as
    localhost (the name the fleet's certificates carry)."""
    proto, _, address = endpoint.partition("/")
    if proto == "tls":
        return endpoint
    host, _, port = address.rpartition(":")
    if proto != "tcp" or not port:
        raise ValueError(f"{endpoint!r}: a TLS fleet needs a tcp/HOST:PORT or "
                         "tls/HOST:PORT endpoint")
    return f"tls/{'localhost' if host == '127.0.0.1' else host}:{port}"


def session_config(mode: str, listen: list[str] | None = None,
                   connect: list[str] | None = None, lease_ms: int = LEASE_MS,
                   timestamping: bool = False, tls: Tls | None = None,
                   access: dict | None = None):
    """A zenoh config: multicast scouting off, a short lease; a client's open gives up
    after CONNECT_ATTEMPT_MS (``open_client`` tries again until it is stopped).
    ``timestamping``: samples get timestamps (a latched ROS 2 publisher needs them).
    ``tls``: links are TLS only, both sides show a certificate of the fleet's CA;
    ``access``: the router's access-control section (``fleet.coordinator.access``)."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
        conf.insert_json5("connect/timeout_ms", str(CONNECT_ATTEMPT_MS))
        conf.insert_json5("connect/exit_on_failure", "true")
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("transport/link/tx/lease", str(lease_ms))
    if mode == "router":
        conf.insert_json5("transport/link/tx/queue/congestion_control/block/wait_before_close",
                          str(ROUTER_BLOCK_CLOSE_US))
    if timestamping:
        conf.insert_json5("timestamping/enabled", "true")
    if tls is not None:
        side = "listen" if listen else "connect"
        conf.insert_json5("transport/link/protocols", json.dumps(["tls"]))
        conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(tls.ca))
        conf.insert_json5("transport/link/tls/enable_mtls", "true")
        conf.insert_json5(f"transport/link/tls/{side}_private_key", json.dumps(tls.key))
        conf.insert_json5(f"transport/link/tls/{side}_certificate", json.dumps(tls.cert))
    if access is not None:
        conf.insert_json5("access_control", json.dumps(access))
    return conf


def open_listener(listen: list[str], what: str):
    """A router session listening on ``listen`` for ``what``; ValueError with one line
    when it cannot (an endpoint in use, an address this host does not have)."""
    import zenoh

    for endpoint in listen:
        check_endpoint(endpoint)
    try:
        return zenoh.open(session_config("router", listen=listen))
    except zenoh.ZError as exc:
        raise ValueError(f"cannot listen for {what} on {', '.join(listen)}: {exc}") from None


def open_client(connect: list[str], stop: threading.Event, log, what: str = "the coordinator",
                tls: Tls | None = None):
    """A client session to the router at ``connect``, tried again every second (saying
    so in the log) until it connects; None when ``stop`` is set first (Ctrl-C, SIGTERM).
    ``tls``: this process's certificate for a fleet on mutual TLS."""
    import zenoh

    for endpoint in connect:
        check_endpoint(endpoint)
    said = False
    while not stop.is_set():
        try:
            return zenoh.open(session_config("client", connect=connect, tls=tls))
        except zenoh.ZError:
            if not said:
                log.info("waiting for %s at %s (Ctrl-C to stop)", what, ", ".join(connect))
                said = True
    return None
