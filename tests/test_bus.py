"""Bus keys and message codecs: a round trip per message type, and bad input."""

from __future__ import annotations

import pytest

from fleet.bus import (
    MESSAGE_TYPES,
    AckMsg,
    AssignmentMsg,
    CommandMsg,
    CoverageDeltaMsg,
    CoverageMapMsg,
    DoneMsg,
    IntentMsg,
    MessageError,
    ProgressMsg,
    RobotStateMsg,
    TrajectoryMsg,
    VisitsMsg,
    alive_key,
    cmd_key,
    decode,
    robot_of,
    state_key,
)

EXAMPLES = [
    RobotStateMsg("robot_1", 12, 0.6, 1.5, -2.0, 0.3, 0.1, 0.0, True, 2),
    CommandMsg("robot_2", 12, 0.25, -1.0),
    TrajectoryMsg(40, {"robot_1": [[0.0, 1.0, 2.0, 0.5]]}, False),
    AckMsg(40),
    IntentMsg("robot_1", 12, 17, [18, 19], "waiting", 3, 1.5, -2.0),
    VisitsMsg("robot_2", [[1.0, 2.0, 30.0, 40.0]]),
    CoverageDeltaMsg("robot_3", 12, [4, 5, 6]),
    CoverageMapMsg(100, [1, 2, 3], 4.5),
    AssignmentMsg("robot_1", 2, [7, 8, 9]),
    ProgressMsg(3.0, 41.5, 83, 200, {"robot_1": {"state": "sweeping"}}),
    DoneMsg("complete", 99.0),
]


@pytest.mark.parametrize("message", EXAMPLES, ids=lambda m: m.TYPE)
def test_round_trip(message):
    assert decode(message.encode()) == message
    assert decode(message.encode(), type(message)) == message


def test_every_message_type_has_an_example():
    assert {m.TYPE for m in EXAMPLES} == set(MESSAGE_TYPES)


@pytest.mark.parametrize(("payload", "error"), [
    (b"\xff\xfe", "not JSON"),
    (b"[1, 2]", "not a JSON object"),
    (b'{"schema": 2, "type": "cmd"}', "schema version"),
    (b'{"schema": 1, "type": "teleport"}', "unknown message type"),
    (b'{"schema": 1, "type": "cmd", "robot": "r", "tick": 1, "omega": 0}', "lacks field"),
    (b'{"schema": 1, "type": "cmd", "robot": "r", "tick": 1.5, "v": 0, "omega": 0}', "integer"),
    (b'{"schema": 1, "type": "cmd", "robot": "r", "tick": 1, "v": 0, "omega": NaN}', "finite"),
    (b'{"schema": 1, "type": "coverage_delta", "robot": "r", "tick": 0, "cells": [1, -2]}',
     "cell ids"),
    (b'{"schema": 1, "type": "done", "reason": "x", "t": 0, "extra": 1}', "unknown fields"),
])
def test_bad_messages_are_one_line_errors(payload, error):
    with pytest.raises(MessageError, match=error) as info:
        decode(payload)
    assert "\n" not in str(info.value)


def test_wrong_type_for_a_key_is_rejected():
    with pytest.raises(MessageError, match="expected a 'cmd' message"):
        decode(EXAMPLES[0].encode(), CommandMsg)


def test_keys():
    assert state_key("f", "robot_1") == "fleet/f/robot/robot_1/state"
    assert cmd_key("f", "robot_1") == "fleet/f/robot/robot_1/cmd"
    assert robot_of(state_key("f", "robot_7")) == "robot_7"
    assert robot_of(alive_key("f", "agent", "robot_2")) == "robot_2"
    with pytest.raises(MessageError):
        robot_of("fleet/f/coverage/delta")
