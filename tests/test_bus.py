"""Bus keys and message types: a round trip per message type, and bad input."""

from __future__ import annotations

import numpy as np
import pytest
from fuzz_messages import fleet_keys

from fleet.bus import (
    MESSAGE_TYPES,
    AckMsg,
    AssignmentMsg,
    Contact,
    CoverageMapMsg,
    DoneMsg,
    EventMsg,
    FleetContext,
    IntentMsg,
    MessageError,
    ProgressMsg,
    RobotProgress,
    RouteMsg,
    StateMsg,
    TrajectoryMsg,
    alive_key,
    decode,
    robot_key,
    robot_of,
)
from fleet.core.robot_base import EventKind

EXAMPLES = [
    StateMsg(robot="robot_1", t=0.6, x=1.5, y=-2.0, theta=0.3, v=0.1, alive=True,
             collisions=2),
    EventMsg(robot="robot_2", seq=7, tick=12, t=0.6, kind=EventKind.DONE, route_id=6, x=1.0,
             y=2.0, theta=-0.5, seen={"robot_1": 3, "robot_2": 6}, acked=0),
    RouteMsg(robot="robot_2", seq=7, route_id=7, waypoints=[(1.0, 2.0), (1.3, 2.0)],
             append=False, wake_ticks=0, flow=[0], tolerance_m=0.003),
    TrajectoryMsg(tick=40, rows={"robot_1": [(0.0, 1.0, 2.0, 0.5)]}, final=False,
                  seen={"robot_1": 3}, lost=["robot_2"]),
    TrajectoryMsg(tick=60, final=True, contacts=[Contact(t=2.5, robot="robot_1",
                                                         with_what="obstacle 0")],
                  contacts_total=1),
    AckMsg(tick=40, revision=2, assignments={"robot_1": [7, 8]},
           visits={"robot_1": [(1.0, 2.0, 30.0, 40.0, 0.0, 3.0)]}, lost={"robot_2": (1.0, 2.5)},
           end=""),
    IntentMsg(robot="robot_1", seq=3, tick=12, cell=17, next=[18], mode="waiting", visits=3,
              x=1.5, y=-2.0, covered=[4, 5, 6]),
    CoverageMapMsg(n_cells=100, cells=[1, 2, 3], t=4.5),
    AssignmentMsg(robot="robot_1", revision=2, cells=[7, 8, 9]),
    ProgressMsg(t=3.0, coverage_pct=41.5, covered=83, n_cells=200,
                robots={"robot_1": RobotProgress(mode="moving", alive=True)}),
    DoneMsg(reason="complete", t=99.0),
]


@pytest.mark.parametrize("message", EXAMPLES, ids=lambda m: m.TYPE)
def test_round_trip(message):
    assert decode(message.encode()) == message
    assert decode(message.encode(), type(message)) == message


def test_a_contact_names_what_was_touched():
    with pytest.raises(MessageError, match="with_what"):
        decode(b'{"schema": 2, "type": "trajectory", "tick": 1, "final": true, '
               b'"contacts": [{"t": 1.0, "robot": "robot_1", "with_what": ""}]}')


def test_every_message_type_has_an_example():
    assert {m.TYPE for m in EXAMPLES} == set(MESSAGE_TYPES)


ROUTE = b'"type": "route", "robot": "r", "seq": 1, "route_id": 1'


@pytest.mark.parametrize(("payload", "error"), [
    (b"\xff\xfe", "not a JSON message"),
    (b"[1, 2]", "Expected `object`"),
    (b'{"schema": 1, "type": "route"}', "schema version"),
    (b'{"schema": 2, "type": "teleport"}', "unknown message type"),
    (b'{"schema": 2, "type": "route", "robot": "r", "seq": 1}', "missing required field"),
    (b'{"schema": 2, ' + ROUTE + b', "wake_ticks": 1.5}', "Expected `int`"),
    (b'{"schema": 2, ' + ROUTE + b', "waypoints": [[1, NaN]]}', "malformed"),
    (b'{"schema": 2, ' + ROUTE + b', "waypoints": [[1, 1e300]]}', "<= 1000000000"),
    (b'{"schema": 2, ' + ROUTE + b', "waypoints": [[1, 2, 3]]}', "length 2"),
    (b'{"schema": 2, "type": "intent", "robot": "r", "seq": 1, "tick": 0, "cell": 1, '
     b'"covered": [1, -2]}', ">= 0"),
    (b'{"schema": 2, "type": "event", "robot": "r", "seq": 1, "tick": 0, "t": 0, '
     b'"kind": "teleported", "x": 0, "y": 0, "theta": 0}', "Invalid enum value"),
    (b'{"schema": 2, "type": "done", "reason": "x", "t": 0, "extra": 1}', "unknown field"),
])
def test_bad_messages_are_one_line_errors(payload, error):
    with pytest.raises(MessageError, match=error) as info:
        decode(payload)
    assert "\n" not in str(info.value)


def test_wrong_type_for_a_key_is_rejected():
    with pytest.raises(MessageError, match="expected a 'route' message"):
        decode(EXAMPLES[0].encode(), RouteMsg)


def test_nan_never_reaches_the_wire_as_a_number():
    """msgspec writes NaN as null, which no receiver accepts as a pose."""
    payload = StateMsg(robot="r", t=0.0, x=float("nan"), y=0.0, theta=0.0).encode()
    with pytest.raises(MessageError, match="got `null`"):
        decode(payload)


def test_keys():
    assert robot_key("f", "robot_1", "route") == "fleet/f/robot/robot_1/route"
    assert robot_of(robot_key("f", "robot_7", "event")) == "robot_7"
    assert robot_of(alive_key("f", "agent", "robot_2")) == "robot_2"
    with pytest.raises(MessageError):
        robot_of("fleet/f/coverage/map")


def test_no_fuzzed_message_gets_through_the_decoder_and_the_fleet_check():
    """20,000 seeded bad messages (tests/fuzz_messages.py), each on a key of the fleet:
    every one is refused with a one-line MessageError, none raises anything else."""
    from fuzz_messages import bad_messages

    robots = ["robot_1", "robot_2", "robot_3"]
    context = FleetContext(frozenset(robots), n_cells=500)
    keys = fleet_keys("f", robots)
    seen_reasons = set()
    for key, payload in bad_messages(np.random.default_rng(7), "f", robots, 500, 20_000):
        with pytest.raises(MessageError) as info:
            context.check(decode(payload, keys[key]), key)
        assert "\n" not in str(info.value)
        seen_reasons.add(str(info.value).split(" ")[0])
    assert len(seen_reasons) >= 8  # the mutations reach many different checks
