"""The simulator's side of the questions to agents (``fleet.sim.process.AgentsOnBus``),
on real zenoh sessions in this process: a router and two clients."""

from __future__ import annotations

import threading
import time

from fleet import bus
from fleet.core.robot_base import EventKind
from fleet.sim import process
from fleet.sim.process import AgentsOnBus

FLEET = "qa"


def wait_until(condition, deadline_s: float) -> bool:
    end = time.monotonic() + deadline_s
    while not condition():
        if time.monotonic() > end:
            return False
        threading.Event().wait(0.01)
    return True


def test_a_question_asked_before_an_agent_went_away_is_asked_again_when_it_is_back(
        loopback_clients, monkeypatch):
    """An agent whose token goes and comes back (its router restarted, its link cut and
    healed) never had the question asked before, or its answer was lost: the question
    is overdue as soon as the agent is back, not OVERDUE_S later; one asked of an agent
    that stayed is not."""
    monkeypatch.setattr(process, "OVERDUE_S", 3600.0)  # only the return makes it overdue
    sim_side, agent_side = loopback_clients
    agents = AgentsOnBus(sim_side, FLEET, ["robot_1", "robot_2"], threading.Event(), 1.0)
    tokens = {r: agent_side.liveliness().declare_token(bus.alive_key(FLEET, "agent", r))
              for r in ("robot_1", "robot_2")}
    assert wait_until(lambda: all(agents.is_alive(r) for r in tokens), 10.0)
    for r in tokens:
        agents.ask(bus.EventMsg(robot=r, seq=7, tick=100, t=5.0, kind=EventKind.DONE,
                                x=1.0, y=1.0, theta=0.0))
    tokens["robot_1"].undeclare()
    assert wait_until(lambda: not agents.is_alive("robot_1"), 10.0)
    assert agents.overdue() == []  # gone: it is the liveliness that counts it lost
    tokens["robot_1"] = agent_side.liveliness().declare_token(
        bus.alive_key(FLEET, "agent", "robot_1"))
    assert wait_until(lambda: agents.is_alive("robot_1"), 10.0)
    assert agents.overdue() == ["robot_1"]  # at once, not OVERDUE_S after it was asked
    assert agents.overdue() == []  # once per question
    for token in tokens.values():
        token.undeclare()
