"""The simulator's people: they keep clear of robots, wait for one in their way, and
then walk round it (``fleet.sim.people``)."""

from __future__ import annotations

import numpy as np
from test_simulator import room

from fleet.sim.people import PATIENCE_S, PERSONAL_GAP_M, ROUND_GAP_M, Walker, WalkerWay, walk
from fleet.sim.simulator import MovingObstacle, SimConfig, SimRobot, Simulator


def walk_past(robot_xy: tuple[float, float], way: tuple[tuple[float, float], ...],
              seconds: float):
    """A person (0.2 m, 0.4 m/s) walks ``way`` past a robot standing at ``robot_xy`` in
    an 8 x 5 m room; (the person's centres [m] every tick, the robot's contacts)."""
    person = MovingObstacle(0.2, way, 0.4)
    sim = Simulator(room(), {"a": SimRobot()}, SimConfig(obstacles=(person,)))
    sim.reset(0, {"a": (*robot_xy, 0.0)})
    centres = []
    for _ in range(int(seconds / 0.05)):
        sim.step({})
        ((_, centre, _),) = sim.obstacle_positions()
        centres.append(centre)
    return np.array(centres), sim.states["a"].collisions


def test_a_person_waits_for_a_robot_in_its_way_then_walks_round_it():
    """The robot stands on the person's way: the person stops PERSONAL_GAP_M short of
    it, waits PATIENCE_S, walks round it and on to the end of its way."""
    centres, contacts = walk_past((4.0, 2.5), ((1.0, 2.5), (7.0, 2.5)), 25.0)
    gaps = np.hypot(centres[:, 0] - 4.0, centres[:, 1] - 2.5) - 0.35
    assert contacts == 0
    assert gaps.min() >= PERSONAL_GAP_M - 1e-9
    assert np.allclose(centres[-1], (7.0, 2.5))  # reached its end
    stood = np.all(np.abs(np.diff(centres, axis=0)) < 1e-12, axis=1)
    assert stood.sum() * 0.05 >= PATIENCE_S - 0.05  # it waited before it went round
    off_way = np.abs(centres[:, 1] - 2.5).max()
    assert 0.35 + PERSONAL_GAP_M < off_way < 0.35 + ROUND_GAP_M + 0.05


def test_a_person_walks_round_a_robot_by_a_wall_on_the_open_side():
    """The robot stands by the wall (y = 0.05 m) where the person's way runs: the
    person goes round it on the side away from the wall, not through the wall."""
    centres, contacts = walk_past((4.0, 0.3), ((1.0, 0.5), (7.0, 0.5)), 25.0)
    assert contacts == 0 and np.allclose(centres[-1], (7.0, 0.5))
    assert centres[:, 1].min() >= 0.5 - 1e-9  # never towards the wall


def test_a_person_does_not_step_nearer_a_robot_that_came_too_close():
    """A robot has come to stand 1 cm from a person, on its way ahead: the person takes
    no step that brings it nearer the robot, and walks round it and on."""
    way = WalkerWay(np.array([[0.0, 0.0], [2.0, 0.0]]), np.array([0.0, 2.0]), loop=False)
    walker = Walker(s=0.0, xy=np.array([0.0, 0.0]))
    robot = np.array([[0.3, 0.2, 0.15]])  # 0.0106 m from the person's surface
    gap0 = np.hypot(0.3, 0.2) - 0.35
    gaps = []
    for _ in range(200):
        walk(walker, way, 0.2, 0.4, robot, 0.05, lambda x, y, r: True)
        gaps.append(np.hypot(*(walker.xy - robot[0, :2])) - 0.35)
    assert min(gaps) >= gap0 - 1e-9
    assert walker.xy[0] > 1.5  # it went on past
