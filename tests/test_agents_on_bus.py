"""The simulator's side of the questions to agents (``fleet.sim.process.AgentsOnBus``),
on real zenoh sessions in this process: a router and two clients."""

from __future__ import annotations

import logging
import threading
import time

from fleet import bus
from fleet.core.robot_base import EventKind
from fleet.sim import process
from fleet.sim.process import AgentsOnBus
from robot_agent.agent_process import SentIntents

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


def test_an_agent_on_the_body_link_stays_there_while_its_fleet_link_is_cut(loopback_clients):
    """An agent on the fleet's router and on the simulator's body link (a router of the
    simulator's own): cut from the fleet (its token gone there) it still counts as there,
    hears its events on the body link and answers there; gone from both, it is gone."""
    sim_side, agent_side = loopback_clients
    body_endpoint = f"tcp/127.0.0.1:{bus.free_port()}"
    body = bus.open_listener([body_endpoint], "the body link")
    agent_body = bus.open_client([body_endpoint], threading.Event(), logging.getLogger("test"))
    try:
        agents = AgentsOnBus(sim_side, FLEET, ["robot_1"], threading.Event(), 5.0, body=body)
        heard: list[bus.EventMsg] = []
        agent_body.declare_subscriber(
            bus.robot_key(FLEET, "robot_1", "event"),
            lambda s: heard.append(bus.decode(bytes(s.payload), bus.EventMsg)))
        alive = bus.alive_key(FLEET, "agent", "robot_1")
        on_fleet = agent_side.liveliness().declare_token(alive)
        on_body = agent_body.liveliness().declare_token(alive)
        assert wait_until(lambda: agents.tokens[0] and agents.tokens[1], 10.0)
        on_fleet.undeclare()  # the fleet's link cut
        assert wait_until(lambda: not agents.tokens[0], 10.0)
        assert agents.is_alive("robot_1") and agents.gone() == []
        event = bus.EventMsg(robot="robot_1", seq=3, tick=60, t=3.0, kind=EventKind.DONE,
                             x=1.0, y=1.0, theta=0.0)
        agents.ask(event)
        assert wait_until(lambda: heard, 10.0) and heard[0] == event
        agent_body.put(bus.robot_key(FLEET, "robot_1", "route"),
                       bus.RouteMsg(robot="robot_1", seq=3, route_id=3).encode())
        answer = agents.answer(event)
        assert answer is not None and answer.seq == 3
        on_body.undeclare()
        assert wait_until(lambda: not agents.is_alive("robot_1"), 10.0)
        assert wait_until(lambda: agents.gone() == ["robot_1"], 10.0)
    finally:
        agent_body.close()
        body.close()


def test_intents_sent_while_the_coordinator_is_away_are_all_kept_to_send_again():
    sent = SentIntents(keep=3)
    for i in range(5):
        sent.add(bytes([i]))
    sent.went_away()  # the last 3 before, and every one while away
    for i in range(5, 10):
        sent.add(bytes([i]))
    assert sent.back() == [bytes([i]) for i in range(2, 10)]
    sent.add(b"x")  # back: only the recent ones are kept again
    assert sent.back() == [bytes([8]), bytes([9]), b"x"]
