"""Who may say what on a fleet's bus: the coordinator's (the router's) access-control
list for a fleet on mutual TLS (pure: fleet name and robots in, zenoh's
``access_control`` section out).

Every process is known by its certificate's common name (``fleet.run.certs``).
Anything not allowed below is denied, so a certificate of the fleet's CA with another
name can connect but neither publish nor subscribe.  Everyone known may subscribe to,
query and follow the liveliness of the fleet's keys and hear what the router forwards;
beyond that each identity may publish only its own keys:

    robot_<k>    fleet/<f>/robot/robot_<k>/route and /intent (its coverage deltas),
                 its token fleet/<f>/alive/agent/robot_<k>
    sim          fleet/<f>/robot/*/event, /state, /scan, fleet/<f>/sim/trajectory,
                 its token fleet/<f>/alive/sim
    viewer       its token fleet/<f>/alive/viewer
    supervisor   nothing (it follows progress)

The coordinator's own session is the router's and is not filtered.  No client may
reply to queries (the coordinator answers them all), put the coordinator's keys (acks,
regions, the coverage map, done) or declare another's token.  A process that forges the
robot field of a message on its own key is caught by ``fleet.bus.FleetContext``.
"""

from __future__ import annotations

from fleet import bus
from fleet.bus import ROLES

HEAR = ["put", "delete", "reply", "liveliness_token", "declare_subscriber",
        "declare_queryable", "query", "declare_liveliness_subscriber", "liveliness_query"]
ASK = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]


def _rule(rule_id: str, flow: str, messages: list[str], keys: list[str]) -> dict:
    return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages,
            "key_exprs": keys}


def fleet_access(fleet: str, robots: list[str]) -> dict:
    """zenoh's ``access_control`` section for fleet ``fleet`` with ``robots``."""
    everything = bus.key(fleet, "**")
    rules = [_rule("hear", "egress", HEAR, [everything]),
             _rule("ask", "ingress", ASK, [everything]),
             _rule("sim says", "ingress", ["put"],
                   [bus.key(fleet, "robot", "*", kind) for kind in ("event", "state", "scan")]
                   + [bus.key(fleet, "sim", "trajectory")]),
             _rule("sim alive", "ingress", ["liveliness_token"], [bus.alive_key(fleet, "sim")]),
             _rule("viewer alive", "ingress", ["liveliness_token"],
                   [bus.alive_key(fleet, "viewer")])]
    subjects = [{"id": "known", "cert_common_names": [*ROLES, *robots]},
                {"id": "sim", "cert_common_names": ["sim"]},
                {"id": "viewer", "cert_common_names": ["viewer"]}]
    policies = [{"rules": ["hear", "ask"], "subjects": ["known"]},
                {"rules": ["sim says", "sim alive"], "subjects": ["sim"]},
                {"rules": ["viewer alive"], "subjects": ["viewer"]}]
    for r in robots:
        rules += [_rule(f"{r} says", "ingress", ["put"],
                        [bus.robot_key(fleet, r, "route"), bus.robot_key(fleet, r, "intent")]),
                  _rule(f"{r} alive", "ingress", ["liveliness_token"],
                        [bus.alive_key(fleet, "agent", r)])]
        subjects.append({"id": r, "cert_common_names": [r]})
        policies.append({"rules": [f"{r} says", f"{r} alive"], "subjects": [r]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}
