"""What an agent does with what it hears: peers' intents, the coordinator's acks, and
its base's events (answered with a route and an intent).  Shared by the agent process
and the in-process fleet loop, so both act alike."""

from __future__ import annotations

import numpy as np

from fleet.bus import AckMsg, EventMsg, IntentMsg, RouteMsg
from robot_agent.brain import AgentBrain


def apply_intent(brain: AgentBrain, msg: IntentMsg, rank: int) -> bool:
    """A peer's intent: its newly covered cells, where it is and where it heads.  False
    (and nothing taken) when it claims cells it cannot have covered from where it says
    it stands (``FleetWorld.claims_near``): a forged or broken message."""
    if msg.robot == brain.robot:
        return True
    if not brain.world.claims_near(msg.covered, (msg.x, msg.y)):
        return False
    brain.merge_coverage(msg.covered)
    brain.peer(msg.robot, msg.cell, msg.next[0] if msg.next else -1, rank, msg.x, msg.y,
               msg.mode)
    return True


def apply_ack(brain: AgentBrain, ack: AckMsg) -> None:
    """The coordinator's actions: a new region, new completion points, lost peers
    (a lost body stays where it stopped, an obstacle)."""
    if brain.robot in ack.assignments:
        brain.assign(ack.assignments[brain.robot], ack.revision)
    if brain.robot in ack.visits:
        brain.visit(np.array(ack.visits[brain.robot], dtype=float).reshape(-1, 6))
        brain.points_seen = max(brain.points_seen, ack.points)
    for other, (x, y) in ack.lost.items():
        brain.lost_peer(other, x, y)
    for other in ack.rejoined:
        brain.peer_back(other)


def respond(brain: AgentBrain, event: EventMsg) -> tuple[IntentMsg, RouteMsg]:
    """The brain's decision on a base event, as the intent (for peers and coordinator)
    and the route (for the base)."""
    decision = brain.decide(event.kind, event.tick, event.x, event.y, event.seq,
                            event.route_id)
    new_route = len(decision.waypoints) > 0
    route = RouteMsg(robot=brain.robot, seq=event.seq,
                     route_id=event.seq if new_route else event.route_id,
                     waypoints=[(float(x), float(y)) for x, y in decision.waypoints],
                     append=decision.append, wake_ticks=max(decision.wake_ticks, 0),
                     lookahead_m=decision.lookahead_m, flow=list(decision.flow),
                     tolerance_m=decision.tolerance_m)
    intent = IntentMsg(robot=brain.robot, seq=event.seq, tick=event.tick,
                       cell=max(brain.state.cell, 0),
                       next=[brain.heading_to] if brain.heading_to >= 0 else [],
                       mode=str(brain.mode), visits=len(brain.visits),
                       points_seen=brain.points_seen, x=event.x, y=event.y,
                       covered=decision.covered)
    return intent, route


