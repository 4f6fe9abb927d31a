"""One agent brain against the real simulator: giving way, and a lost body's cells."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SMALL_MAP

from fleet.coverage_book import BODY_GUARD_M, CoverageBook
from fleet.fleet_world import build_world
from fleet.footprint import RobotSpec
from fleet.maps import load_map
from fleet.simulator import SimConfig, SimRobot, Simulator
from robot_agent.brain import AgentBrain


@pytest.fixture(scope="module")
def world():
    occ = load_map(SMALL_MAP)
    return occ, build_world(occ, RobotSpec(0.15), "center")


def test_a_move_a_peer_with_priority_claims_goes_back_to_its_cell(world):
    """Both robots started towards the same place in the same tick: the one without
    priority gives way and drives back to the anchor it left."""
    occ, world = world
    grid = world.grid
    brain = AgentBrain(world, "robot_2", rank=1)
    brain.assign(list(range(world.n_cells)), 1)
    start = int(np.argmax((grid.neighbours[:, ::2] >= 0).all(axis=1)))  # 4 edge neighbours
    x0, y0 = world.anchor_xy(start)
    sim = Simulator(occ, {"robot_2": SimRobot()}, SimConfig())
    st = sim.reset(0, {"robot_2": (x0, y0, 0.0)})["robot_2"]
    for _ in range(200):  # until a move has started
        command, _ = brain.tick(st.x, st.y, st.theta, st.v, st.omega, st.collisions)
        st = sim.step({"robot_2": command})["robot_2"]
        if brain.target >= 0 and np.hypot(st.x - x0, st.y - y0) > 0.02:
            break
    target = brain.target
    assert target >= 0 and target != start
    # robot_1 (priority) heads for the same cell, standing two cells beyond it.
    brain.peer("robot_1", -1, target, 0)
    command, _ = brain.tick(st.x, st.y, st.theta, st.v, st.omega, st.collisions)
    assert brain.target == start and brain.heading_to == start  # peers see it give way
    for _ in range(400):  # back at the anchor it plans anew, away from the claimed cell
        st = sim.step({"robot_2": command})["robot_2"]
        command, _ = brain.tick(st.x, st.y, st.theta, st.v, st.omega, st.collisions)
        if brain.target != start:
            break
    assert brain.state.cell == start and brain.target != target
    assert np.hypot(st.x - x0, st.y - y0) < 0.03
    assert brain.known_covered[start] and not brain.known_covered[target]

def test_a_lost_body_blocks_every_anchor_within_two_radii_of_it(world):
    _, world = world
    book = CoverageBook(world, ["robot_1", "robot_2"])
    anchors = world.to_xy(world.grid.anchors)
    a = int(np.argmax((world.grid.neighbours[:, ::2] >= 0).all(axis=1)))
    b = int(world.grid.neighbours[a, 0])
    body = (anchors[a] + anchors[b]) / 2  # stopped half-way between two cells
    positions = {"robot_1": int(world.grid.neighbours[b, 0]), "robot_2": a}
    book.partition(positions)
    book.robot_lost("robot_2", {"robot_1": positions["robot_1"]}, -1, tuple(body))
    gap = np.hypot(*(anchors - body).T)
    reach = 2 * world.floor.robot.radius_m + BODY_GUARD_M
    assert book.blocked[gap < reach].all()
    assert book.blocked[[a, b]].all() and (gap < reach).sum() >= 4  # both cells and more
    assert not book.blocked[gap >= reach].any()
