"""The architecture's import directions, read from the source (every import, also the
ones inside functions): the agent sits on the shared core, the bus and the ROS 2
codec only, the roles
below the supervisor never import the agent, the pure cores never import zenoh or
rerun, and the rooms import each other without a cycle."""

from __future__ import annotations

import ast

from conftest import REPO

PACKAGES = ("fleet", "robot_agent", "decomposition")
ROOMS = ("fleet.core", "fleet.sim", "fleet.coordinator", "fleet.view", "fleet.offline",
         "fleet.run", "fleet.track", "fleet.ros2", "fleet.bus", "fleet.cli", "robot_agent",
         "decomposition")
PURE = ("fleet.core", "decomposition", "robot_agent.binn", "robot_agent.planner")


def module_imports() -> dict[str, set[str]]:
    """Dotted module name -> every module it imports (absolute names)."""
    out = {}
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*.py")):
            name = ".".join(path.relative_to(REPO).with_suffix("").parts)
            name = name.removesuffix(".__init__")
            found = set()
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.Import):
                    found |= {a.name for a in node.names}
                elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                    found.add(node.module)
                    found |= {f"{node.module}.{a.name}" for a in node.names}
            out[name] = found
    return out


def room_of(module: str) -> str | None:
    for room in ROOMS:
        if module == room or module.startswith(room + "."):
            return room
    return None


def under(module: str, prefixes) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def test_every_fleet_module_lives_in_a_room():
    stray = [m for m in module_imports() if m.startswith("fleet.") and room_of(m) is None]
    assert stray == []


def test_the_agent_uses_only_the_core_the_bus_and_ros2():
    bad = {m: sorted(i for i in imps if i.startswith("fleet") and i != "fleet"
                     and not under(i, ("fleet.core", "fleet.bus", "fleet.ros2")))
           for m, imps in module_imports().items() if m.startswith("robot_agent")}
    assert {m: v for m, v in bad.items() if v} == {}


def test_core_sim_coordinator_and_view_never_import_the_agent():
    bad = {m: sorted(i for i in imps if under(i, ("robot_agent",)))
           for m, imps in module_imports().items()
           if under(m, ("fleet.core", "fleet.sim", "fleet.coordinator", "fleet.view",
                        "fleet.ros2", "fleet.bus"))}
    assert {m: v for m, v in bad.items() if v} == {}


def test_pure_cores_never_import_zenoh_or_rerun():
    bad = {m: sorted(i for i in imps if under(i, ("zenoh", "rerun")))
           for m, imps in module_imports().items() if under(m, PURE)}
    assert {m: v for m, v in bad.items() if v} == {}


def test_rooms_import_each_other_without_a_cycle():
    edges: dict[str, set[str]] = {room: set() for room in ROOMS}
    for module, imps in module_imports().items():
        src = room_of(module)
        for i in imps:
            dst = room_of(i)
            if src and dst and dst != src:
                edges[src].add(dst)
    state: dict[str, int] = {}  # 1 on the path, 2 done

    def visit(room: str, path: list[str]) -> None:
        state[room] = 1
        for nxt in sorted(edges[room]):
            assert state.get(nxt) != 1, " -> ".join([*path, room, nxt])
            if nxt not in state:
                visit(nxt, [*path, room])
        state[room] = 2

    for room in ROOMS:
        if room not in state:
            visit(room, [])
    assert edges["robot_agent"] <= {"fleet.core", "fleet.bus", "fleet.ros2", "decomposition"}
    assert "fleet.ros2" not in edges["fleet.core"]  # the core knows no ROS 2 codec
