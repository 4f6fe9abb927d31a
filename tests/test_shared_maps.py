"""Every shared map, both starts, every rule: all cells; from the centre with the default
rule (all but the largest map): collision-free, >= 99 % floor.

Each full plan is checked against an independent recomputation from its trajectory
rows, rounded as trajectories.csv rounds them.
"""

from __future__ import annotations

import numpy as np
import pytest
from checkers import recompute
from conftest import shared_map, shared_map_names

from fleet.core.floor import prepare_floor
from fleet.core.footprint import RobotSpec
from fleet.core.maps import load_map
from fleet.offline.offline_plan import plan_offline
from fleet.offline.plan_run import plan_on_floor
from robot_agent.planner import RULES


def as_written(traj: np.ndarray) -> np.ndarray:
    """The trajectory as trajectories.csv stores it (t to 1 ms, x, y, theta to 1e-5)."""
    return np.column_stack([np.round(traj[:, 0], 3), np.round(traj[:, 1:], 5)])


@pytest.mark.parametrize("name", shared_map_names())
def test_shared_map_is_covered(name):
    occ = load_map(shared_map(name))
    robot = RobotSpec(0.15)
    for start in ("corner", "center"):
        fl = prepare_floor(occ, robot, start)
        for rule in RULES:
            # The other rules and the corner start are checked for their cells only:
            # the edge pass and the completion after the cells are the same steps.
            # Suite time: the corner start checks the cells; the largest map's full plan
            # (99.69 %) is measured by benchmarks/bench_plan_truth.py.
            full = rule == "zigzag" and start == "center" and name != "ipa_office_g_furnished"
            if not full:  # the cells only: no trajectory to time (three quarters of a plan)
                plan = plan_offline(fl, rule, completion=False, edge=False)
                assert plan.cell_plan.covered.all(), (name, start, rule)
                continue
            result = plan_on_floor(fl, rule)
            m = result.metrics
            assert result.plan.cell_plan.covered.all(), (name, start, rule)
            assert m["cell_coverage_pct"] == 100.0
            check = recompute(occ, as_written(result.trajectory), 0.15, 0.3)
            assert check["collisions"] == 0, (name, start)
            assert m["coverage_pct"] >= 99.0, (name, start, m["coverage_pct"])
            assert check["coverage_pct"] >= 99.0, (name, start, check["coverage_pct"])
            assert abs(check["coverage_pct"] - m["coverage_pct"]) <= 1.0, (name, start)
            # The edge pass sweeps the whole boundary, lanes beside it overlap it: the
            # cluttered maps' long boundaries repeat most (turtlebot3_world 0.70).
            assert m["redundancy"] <= 0.80, (name, start, m["redundancy"])
