"""The fleet's pure cores in lockstep: coverage book, agent brains and simulator."""

from __future__ import annotations

import numpy as np
import pytest
from checkers import colliding_points, disk_union, reachable_floor, to_pixel
from conftest import BUNDLED_MAP, SMALL_MAP

from fleet.bus import MAX_CONTACTS, AckMsg, IntentMsg, TrajectoryMsg
from fleet.coordinator.completion_book import REACH_M, share_points
from fleet.coordinator.coordinator_policy import STALL_S, CoordinatorPolicy
from fleet.coordinator.coverage_book import CoverageBook
from fleet.coordinator.fleet_record import contact_record
from fleet.core.fine_coverage import fine_coverage
from fleet.core.fleet_world import build_world, spread_start_poses
from fleet.core.footprint import RobotSpec
from fleet.core.maps import load_map
from fleet.run.fleet_loop import BrainsInProcess, FleetResult, PolicyInProcess, run_fleet
from fleet.sim.lockstep import FleetStepper, run_lockstep
from fleet.sim.simulator import Fault, MovingObstacle, SimConfig, SimRobot, Simulator
from robot_agent.answer import apply_ack, apply_intent
from robot_agent.brain import AgentBrain


@pytest.fixture(scope="module")
def small_world():
    occ = load_map(SMALL_MAP)
    return occ, build_world(occ, RobotSpec(0.15), "center")


def fleet_run(occ, world, k, faults=()):
    starts = {f"robot_{i + 1}": p for i, p in enumerate(spread_start_poses(world, k))}
    sim = Simulator(occ, {r: SimRobot() for r in starts}, SimConfig(faults=tuple(faults)))
    return run_fleet(world, sim, starts, max_sim_s=5000), sim


def recomputed_coverage(occ, result) -> float:
    rows = np.concatenate(list(result.trajectories.values()))
    r, c = to_pixel(occ, rows[:, 1], rows[:, 2])
    first = result.trajectories["robot_1"][0]
    r0, c0 = to_pixel(occ, first[1:2], first[2:3])
    floor = reachable_floor(occ, (r0[0], c0[0]), 3.0, 3.0)
    return 100.0 * (disk_union(occ.shape, r, c, 3.0) & floor).sum() / floor.sum()


def assert_never_touching(occ, result) -> None:
    trajs = list(result.trajectories.values())
    for traj in trajs:
        r, c = to_pixel(occ, traj[:, 1], traj[:, 2])
        assert not colliding_points(occ, r, c, 3.0).any()
    n = min(len(t) for t in trajs)
    for i in range(len(trajs)):
        for j in range(i + 1, len(trajs)):
            gap = np.hypot(*(trajs[i][:n, 1:3] - trajs[j][:n, 1:3]).T)
            assert gap.min() >= 0.30 - 1e-9


def test_three_robots_cover_the_floor_faster_than_one(small_world):
    occ, world = small_world
    one, _ = fleet_run(occ, world, 1)
    three, sim = fleet_run(occ, world, 3)
    for result in (one, three):
        assert result.completed
        assert recomputed_coverage(occ, result) >= 95.0
        assert_never_touching(occ, result)
    assert three.makespan_s <= 0.6 * one.makespan_s
    assert len(sim.collisions) <= 5  # bumps are stopped at contact and re-planned


def test_a_lost_robot_hands_its_cells_to_the_others(small_world):
    occ, world = small_world
    result, sim = fleet_run(occ, world, 3, [Fault("robot_2", 40.0, "die")])
    assert result.completed
    assert any("robot_2 lost" in e for e in result.events)
    assert recomputed_coverage(occ, result) >= 95.0
    assert_never_touching(occ, result)
    assert not sim.states["robot_2"].alive


class AgentKilledAt(BrainsInProcess):
    """The agents of this process, but ``robot``'s agent stops answering at sim time
    ``at_s`` and is reported gone ``lag_s`` later, as a SIGKILL of its process and the
    lapse of its liveliness token are on the bus (its base drives out the route it had,
    then stands)."""

    def __init__(self, brains, policy, sim, robot: str, at_s: float, lag_s: float) -> None:
        super().__init__(brains, policy)
        self.sim, self.robot, self.at_s, self.lag_s = sim, robot, at_s, lag_s
        self.reported = False

    def ask(self, event) -> None:
        if event.robot == self.robot and self.sim.t >= self.at_s:
            self.last = None
            return
        super().ask(event)

    def gone(self) -> list[str]:
        if not self.reported and self.sim.t >= self.at_s + self.lag_s:
            self.reported = True
            return [self.robot]
        return []


def run_in_process(occ, world, k: int, make_agents) -> tuple[str, Simulator, CoordinatorPolicy]:
    """A fleet of ``k`` in one process whose agents are ``make_agents(brains, policy,
    sim)``; (end, simulator, policy) when it is over."""
    starts = {f"robot_{i + 1}": p for i, p in enumerate(spread_start_poses(world, k))}
    robots = sorted(starts)
    sim = Simulator(occ, {r: SimRobot() for r in starts}, SimConfig())
    policy = CoordinatorPolicy(world, robots, starts, max_sim_s=5000)
    brains = {r: AgentBrain(world, r, rank=i) for i, r in enumerate(robots)}
    for r, brain in brains.items():
        brain.assign(policy.book.cells_of(r), policy.book.revision)
    end = run_lockstep(FleetStepper(sim, starts), make_agents(brains, policy, sim),
                       PolicyInProcess(policy, brains), lockstep=True, stopped=lambda: False)
    return end, sim, policy


def run_with_agent_killed(occ, world, at_s: float, lag_s: float = 5.0, victim: str = "robot_2",
                          k: int = 3) -> tuple[str, FleetResult]:
    """A fleet of ``k`` in one process whose ``victim``'s agent is killed at ``at_s``."""
    end, sim, policy = run_in_process(
        occ, world, k, lambda b, p, s: AgentKilledAt(b, p, s, victim, at_s, lag_s))
    trajectories = {r: np.array(v, dtype=float).reshape(-1, 4) for r, v in policy.rows.items()}
    return end, FleetResult(trajectories, end == "complete", policy.t, 0.0,
                            policy.book.coverage_pct, len(sim.collisions), policy.repartitions,
                            policy.log)


@pytest.mark.parametrize(("victim", "at_s"), [("robot_2", 62.5), ("robot_2", 70.0),
                                              ("robot_2", 150.0), ("robot_1", 130.0),
                                              ("robot_1", 195.0), ("robot_3", 35.0)])
def test_an_agent_killed_at_any_moment_leaves_no_floor_behind(small_world, victim, at_s):
    """The in-process twin of the runtime's kill test, at moments where the survivors
    once failed (every one of these below 96 %, robot_2 at 70 s "stalled" at 90 %):
    they drove their visit routes into the lost body and gave up the points one by one,
    and a robot with priority and one boxed in by the body waited on each other for
    good.  benchmarks/bench_loss.py --agent sweeps 216 moments."""
    occ, world = small_world
    end, result = run_with_agent_killed(occ, world, at_s, victim=victim)
    assert end == "complete"
    assert any(f"{victim} lost" in e for e in result.events)
    assert recomputed_coverage(occ, result) >= 96.0
    # On the 1 cm grid, of the floor the body does not occupy or wall off: 98.0-98.7 %
    # (96.5-98.2 % before the floor round a body went to points clear of it).
    body = result.trajectories[victim][-1:, 1:3]
    fine = fine_coverage(occ, 0.15, 0.3, list(result.trajectories.values()), body)
    assert fine.coverage_pct >= 97.5
    assert_never_touching(occ, result)


def test_no_completion_route_drives_into_a_wall_after_a_route_was_given_up():
    """Bundled map, robot_3's agent killed in the completion tour (1300 s): robot_1,
    held on its way from a visit point, once planned its next route from that point's
    origin, and the unchecked leg from where it was held ran into a wall."""
    occ = load_map(BUNDLED_MAP)
    world = build_world(occ, RobotSpec(0.15), "center")
    end, result = run_with_agent_killed(occ, world, 1300.0, victim="robot_3")
    assert end == "complete"
    assert result.collisions == 0
    assert_never_touching(occ, result)


def test_coverage_book_is_a_grow_only_union(small_world):
    _, world = small_world
    book = CoverageBook(world, ["robot_1", "robot_2"])
    assert book.merge([3, 4, 4, 5]) == [3, 4, 5]
    assert book.merge([5, 4, 3]) == []  # duplicated and reordered deltas add nothing
    assert book.merge([-1, world.n_cells + 7]) == []  # out-of-range ids are dropped
    assert book.covered.sum() == 3


def test_start_poses_spread_from_a_chosen_first_cell(small_world):
    """Spread from a given first cell (the benchmark's other start sets): the first pose
    stands on that cell's anchor, the others on distinct cells, two radii apart."""
    _, world = small_world
    default = spread_start_poses(world, 3)
    first = world.cell_of(*default[2][:2])  # spread from where the third stood
    poses = spread_start_poses(world, 3, first)
    assert np.allclose(poses[0][:2], world.anchor_xy(first))
    assert len({world.cell_of(x, y) for x, y, _ in poses}) == 3
    xy = np.array([p[:2] for p in poses])
    assert min(np.hypot(*(a - b)) for i, a in enumerate(xy) for b in xy[i + 1:]) >= 0.3
    assert poses != default


def test_coverage_book_repartitions_what_remains(small_world):
    _, world = small_world
    robots = ["robot_1", "robot_2", "robot_3"]
    book = CoverageBook(world, robots)
    cells = [world.cell_of(x, y) for x, y, _ in spread_start_poses(world, 3)]
    positions = dict(zip(robots, cells, strict=True))
    book.partition(positions)
    assert (book.owner >= 0).all()
    book.merge(book.cells_of("robot_1")[:10])
    lost_cells = set(book.cells_of("robot_2"))
    book.robot_lost("robot_2", positions, body_cells=cells[1])
    assert book.remaining("robot_2") == 0
    survivors = set(book.cells_of("robot_1")) | set(book.cells_of("robot_3"))
    assert lost_cells - set(np.nonzero(book.blocked)[0]) <= survivors
    todo = ~book.covered & ~book.blocked
    assert set(np.nonzero(todo)[0]) == survivors
    assert book.blocked[cells[1]]


def test_the_last_few_cells_beside_a_robot_are_its_own(small_world):
    """Four cells left round robot_1, the others farther off: all four are robot_1's.
    Split into balanced regions, two robots waiting outside got them, held robot_1's
    way out while it held their cells, and the run stalled (freiburg079)."""
    _, world = small_world
    grid = world.grid
    robots = ["robot_1", "robot_2", "robot_3"]
    book = CoverageBook(world, robots)
    middle = int(np.argmax((grid.neighbours[:, ::2] >= 0).all(axis=1)))
    left = [int(c) for c in grid.neighbours[middle, ::2]]
    book.merge([c for c in range(world.n_cells) if c not in left])
    far = np.hypot(*(grid.blocks - grid.blocks[middle]).T)
    others = [int(c) for c in np.argsort(far)[[-1, -2]]]
    book.partition(dict(zip(robots, [middle, *others], strict=True)))
    assert sorted(book.cells_of("robot_1")) == sorted(left)
    assert book.remaining("robot_2") == book.remaining("robot_3") == 0


def test_a_last_cell_goes_to_the_robot_nearest_along_the_floor(tmp_map):
    """Fewer cells left than robots: a cell goes to the robot with the shortest way to
    it, not to the one nearest in a straight line across a wall.  That one waited for
    good behind an idle peer parked by the cell (freiburg079, other starts: stalled)."""
    grey = np.zeros((64, 104), dtype=np.uint8)
    grey[2:62, 2:102] = 254  # a 5 m x 3 m room
    grey[2:50, 50:54] = 0    # a wall down its middle, a door at the bottom
    occ = load_map(tmp_map(grey))
    world = build_world(occ, RobotSpec(0.15), "center")

    def cell(row: float, col: float) -> int:
        return world.cell_of(*occ.pixel_to_world(np.array(row), np.array(col)))

    target, across, along = cell(8.0, 58.0), cell(8.0, 44.0), cell(8.0, 80.0)
    assert min(target, across, along) >= 0
    grid = world.grid
    gaps = [np.hypot(*(grid.blocks[c] - grid.blocks[target])) for c in (across, along)]
    assert gaps[0] < gaps[1]  # the robot across the wall is nearer in a straight line
    robots = ["robot_1", "robot_2", "robot_3"]
    book = CoverageBook(world, robots)
    book.merge([c for c in range(world.n_cells) if c != target])
    book.partition(dict(zip(robots, [across, along, cell(56.0, 10.0)], strict=True)))
    assert book.cells_of("robot_2") == [target]


def test_cells_a_lost_body_walls_off_are_blocked(tmp_map):
    """A body in the mouth of a dead-end corridor: the corridor behind it is given up,
    the room in front of it is not (else the fleet would wait for it forever)."""
    grey = np.zeros((70, 130), dtype=np.uint8)
    grey[2:68, 2:68] = 254           # a 3.3 m room
    grey[31:39, 68:128] = 254        # a 0.4 m wide, 3 m long dead-end corridor east of it
    occ = load_map(tmp_map(grey))
    world = build_world(occ, RobotSpec(0.15), "center")
    robots = ["robot_1", "robot_2"]
    book = CoverageBook(world, robots)
    row = 35.0
    corridor = [world.cell_of(*world.floor.occ.pixel_to_world(np.array(row), np.array(c)))
                for c in (75.0, 100.0, 124.0)]
    assert min(corridor) >= 0
    body = world.cell_of(*occ.pixel_to_world(np.array(row), np.array(80.0)))
    room_cell = world.cell_of(*occ.pixel_to_world(np.array(20.0), np.array(20.0)))
    positions = {"robot_1": room_cell, "robot_2": body}
    book.partition(positions)
    book.robot_lost("robot_2", positions, body_cells=body)
    behind = world.cell_of(*occ.pixel_to_world(np.array(row), np.array(110.0)))
    assert book.blocked[behind] and book.blocked[corridor[2]]
    assert not book.blocked[room_cell]
    todo = ~book.covered & ~book.blocked
    assert todo.sum() > 50 and set(np.nonzero(todo)[0]) == set(book.cells_of("robot_1"))


def test_completion_points_are_shared_evenly(small_world):
    """Points bunched on one side of the floor still go to every robot in even shares
    (the nearest robot would get them all)."""
    _, world = small_world
    anchors = world.to_xy(world.grid.anchors)
    left = anchors[anchors[:, 0] < np.median(anchors[:, 0])]
    points = np.column_stack([left, np.zeros((len(left), 2))])
    poses = spread_start_poses(world, 3)
    here = {f"robot_{i + 1}": np.array(p[:2]) for i, p in enumerate(poses)}
    owners = share_points(world, points, here)
    counts = [owners.count(r) for r in sorted(here)]
    assert sum(counts) == len(points)
    assert max(counts) <= 1.1 * min(counts), counts
    nearest = [min(here, key=lambda r: float(np.hypot(*(here[r] - p[:2])))) for p in points]
    assert max(nearest.count(r) for r in here) > 1.3 * max(counts)  # what it fixes


class ForgerInProcess(BrainsInProcess):
    """The agents of this process, and a stranger who, at ``at_s``, publishes an intent
    in robot_1's name claiming every cell of the floor from a far corner."""

    def __init__(self, brains, policy, sim, at_s: float) -> None:
        super().__init__(brains, policy)
        self.sim, self.at_s, self.sent = sim, at_s, False

    def ask(self, event) -> None:
        super().ask(event)
        if not self.sent and self.sim.t >= self.at_s:
            self.sent = True
            world = self.policy.world
            forged = IntentMsg(robot="robot_1", seq=event.seq, tick=event.tick, cell=0,
                               mode="idle", x=-50.0, y=-50.0,
                               covered=list(range(world.n_cells)))
            near = IntentMsg(robot="robot_1", seq=event.seq, tick=event.tick, cell=0,
                             mode="idle", x=float(world.anchor_xy(0)[0]),
                             y=float(world.anchor_xy(0)[1]), covered=list(range(500)))
            for msg in (forged, near):
                for r, brain in self.brains.items():
                    if r != "robot_1":
                        assert not apply_intent(brain, msg, 0)  # refused by every peer
                self.policy.on_intent(msg)


def test_a_forged_intent_marks_nothing_clean(small_world):
    """A stranger's intent in a robot's name claiming the whole floor (from afar, and
    from where the robot stood) is refused by the peers and the coordinator, logged,
    and the run goes on exactly as without it."""
    occ, world = small_world
    clean_end, _, clean = run_in_process(occ, world, 2, lambda b, p, s: BrainsInProcess(b, p))
    end, _, forged = run_in_process(occ, world, 2,
                                    lambda b, p, s: ForgerInProcess(b, p, s, 30.0))
    assert end == clean_end == "complete"
    assert forged.refused == {"robot_1": 2, "robot_2": 0} and clean.refused["robot_1"] == 0
    assert sum("refused an intent of robot_1" in line for line in forged.log) == 2
    assert forged.t == clean.t and forged.rows == clean.rows  # nothing changed
    assert forged.book.coverage_pct == clean.book.coverage_pct


def test_claims_lie_within_reach_of_the_claimer(small_world):
    _, world = small_world
    x, y = world.anchor_xy(10)
    assert world.claims_near([10], (x, y)) and world.claims_near([], (x, y))
    assert world.claims_near([10], (x + 1.4 * world.cell_m, y))
    assert not world.claims_near([10], (x + 1.6 * world.cell_m, y))
    assert not world.claims_near([10, world.n_cells], (x, y))  # off the grid
    assert not world.claims_near([-1], (x, y))


def test_a_claim_sent_again_after_a_cut_link_is_checked_where_its_robot_was_then(
        small_world):
    """robot_1 stood at cell a for 60 s, then at cell b for 60 s (1,200 rows, more than
    RECENT_ROWS); its agent, cut off meanwhile, sends the claim of cell a it made at tick
    100: taken, as the robot stood there then; a claim at tick 100 from a cell it never
    came near is refused, as is one naming cell a at a tick still to come (what is
    checked then is where the robot is now: b)."""
    _, world = small_world
    starts = {f"robot_{i + 1}": p for i, p in enumerate(spread_start_poses(world, 2))}
    policy = CoordinatorPolicy(world, sorted(starts), starts)
    xy = world.anchors_xy
    a = 0
    b, never = (int(c) for c in np.argsort(np.hypot(*(xy - xy[a]).T))[[-1, world.n_cells // 2]])
    assert min(np.hypot(*(world.anchor_xy(a) - world.anchor_xy(b))),
               np.hypot(*(world.anchor_xy(never) - world.anchor_xy(b))),
               np.hypot(*(world.anchor_xy(never) - world.anchor_xy(a)))) > 1.0
    for k in range(1, 61):  # 20 rows a batch, one a tick from tick 0
        x, y = world.anchor_xy(a if k <= 30 else b)
        rows = {"robot_1": [[0.05 * t, x, y, 0.0] for t in range(20 * (k - 1), 20 * k)]}
        policy.on_batch(TrajectoryMsg(tick=20 * k, rows=rows))

    def claim(seq: int, tick: int, cell: int) -> IntentMsg:
        x, y = world.anchor_xy(cell)
        return IntentMsg(robot="robot_1", seq=seq, tick=tick, cell=cell, x=float(x),
                         y=float(y), covered=[cell])

    assert not policy.book.covered[a]
    for msg in (claim(1, 100, a), claim(2, 100, never), claim(3, 10**6, a)):
        policy.on_intent(msg)
    policy.on_batch(TrajectoryMsg(tick=1220, rows={"robot_1": [[61.0, *world.anchor_xy(b),
                                                                0.0]]}))
    assert policy.book.covered[a] and not policy.book.covered[never]
    assert policy.refused["robot_1"] == 2


def policy_with_robot_2_lost(world) -> tuple[CoordinatorPolicy, dict, dict, AckMsg]:
    """A 3-robot policy whose robots stand at their starts, robot_2 lost at tick 20:
    (policy, starts, the rows of each batch, the loss's ack)."""
    starts = {f"robot_{i + 1}": p for i, p in enumerate(spread_start_poses(world, 3))}
    robots = sorted(starts)
    policy = CoordinatorPolicy(world, robots, starts)
    rows = {r: [[0.05, *starts[r][:2], 0.0]] for r in robots}
    policy.on_batch(TrajectoryMsg(tick=1, rows=rows))
    ack = policy.on_batch(TrajectoryMsg(tick=20, rows=rows, lost=["robot_2"]))
    return policy, starts, rows, ack


def test_a_lost_robot_that_comes_back_gets_work_again(small_world):
    """robot_2 is lost (its agent froze), then its agent is back: its body stops
    blocking cells, the remaining cells are split among all three again, and its peers
    hear that it rejoined."""
    world = small_world[1]
    policy, starts, rows, ack = policy_with_robot_2_lost(world)
    assert "robot_2" in ack.lost and "robot_2" not in ack.assignments
    assert policy.book.blocked.any()  # under its body
    ack = policy.on_batch(TrajectoryMsg(tick=40, rows=rows, rejoined=["robot_2"]))
    assert ack.rejoined == ["robot_2"] and len(ack.assignments["robot_2"]) > 0
    assert not policy.book.blocked.any() and "robot_2" in policy.book.alive
    assert policy.lost == [] and "robot_2" not in policy.bodies
    assert any("robot_2 rejoined" in line for line in policy.log)
    brain = AgentBrain(world, "robot_1", rank=0)
    brain.lost_peer("robot_2", *starts["robot_2"][:2])
    assert not np.array_equal(brain.lattice[1], world.floor.reachable)  # routes go round it
    apply_ack(brain, ack)
    assert "robot_2" not in brain.bodies and "robot_2" not in brain.body_xy
    assert np.array_equal(brain.lattice[1], world.floor.reachable)  # and no longer do


def test_what_a_lost_robot_swept_counts_but_its_stale_intent_does_not(small_world):
    """An intent of a lost robot (an agent back from a cut link sends its claims just
    before the batch that says it is back) adds the cells it swept, which its peers
    heard too, but not its pose or mode; a forged claim from it is refused as any other.
    The claim was once dropped, and every robot waited for that cell until the run
    stalled (turtlebot3_world, a partitioned agent, 1 cell left)."""
    world = small_world[1]
    policy, starts, rows, _ = policy_with_robot_2_lost(world)
    x, y = starts["robot_2"][:2]
    here = world.cell_of(x, y)
    far = int(np.argmax(np.hypot(*(world.anchors_xy - [x, y]).T)))
    assert not policy.book.covered[here]
    policy.on_intent(IntentMsg(robot="robot_2", seq=5, tick=25, cell=here, mode="moving",
                               x=x, y=y, covered=[here]))
    policy.on_intent(IntentMsg(robot="robot_2", seq=6, tick=26, cell=here, mode="idle",
                               x=x, y=y, covered=[far]))  # not near it: refused
    ack = policy.on_batch(TrajectoryMsg(tick=40, rows=rows, rejoined=["robot_2"]))
    assert policy.book.covered[here] and not policy.book.covered[far]
    assert policy.refused["robot_2"] == 1
    assert "robot_2" not in policy.intents and ack.rejoined == ["robot_2"]
    assert here not in ack.assignments["robot_2"]


def test_a_robot_killed_before_it_heard_of_its_points_keeps_them_until_it_is_lost(small_world):
    """robot_3's agent dies just after the cells are covered, before it has heard of its
    completion points: its last intent says idle with none.  That stale intent must not
    count as a robot that ran out of points (the points were once dropped as given up,
    and the run ended "complete" with a third of the wall band unswept, 92.9 % on the
    bundled map through the bus); when robot_3 is lost its points go to the others."""
    _occ, world = small_world
    starts = {f"robot_{i + 1}": p for i, p in enumerate(spread_start_poses(world, 3))}
    robots = sorted(starts)
    policy = CoordinatorPolicy(world, robots, starts)
    tick = 0

    def batch(t: float, **kw) -> AckMsg:
        nonlocal tick
        tick += 20
        rows = {r: [[t, *starts[r][:2], 0.0]] for r in robots}
        return policy.on_batch(TrajectoryMsg(tick=tick, rows=rows, **kw))

    def intent(r: str, mode: str, visits: int) -> None:
        policy.on_intent(IntentMsg(robot=r, seq=tick + 1, tick=tick + 1, cell=-1, mode=mode,
                                   x=starts[r][0], y=starts[r][1], visits=visits))

    batch(1.0)
    for r in robots:
        intent(r, "idle", 0)  # robot_3's last word
    policy.book.merge(list(range(world.n_cells)))  # every cell covered
    ack = batch(2.0)
    assert ack.visits and policy.visits.pending("robot_3") > 0
    # The robots stand still at their starts: robot_3's points within reach of one of
    # them count as reached; the rest it keeps.
    book = policy.visits
    mine = book.points[(book.owner == robots.index("robot_3")) & ~book.done, :2]
    at = np.array([starts[r][:2] for r in robots])
    reached = (np.hypot(*(mine[:, None, :] - at[None]).transpose(2, 0, 1)) <= REACH_M).any(1)
    held = len(mine) - int(reached.sum())
    for k in range(1, 12):  # well past the re-share cooldown; robot_3 says nothing more
        for r in ("robot_1", "robot_2"):
            intent(r, "completing", 5)
        ack = batch(2.0 + k)
        assert ack.end == ""
    assert policy.visits.pending("robot_3") == held
    ack = batch(14.0, lost=["robot_3"])
    assert ack.end == "" and policy.visits.pending("robot_3") == 0
    handed = sum(len(ack.visits.get(r, [])) for r in ("robot_1", "robot_2"))
    assert handed >= held


def test_the_cells_of_a_robot_out_of_touch_are_not_shared_out(small_world):
    """robot_1 has swept its region and is idle; robot_2, cut off from the fleet and
    driving on (``cut_off``), may be sweeping its cells unheard: they stay its own, and
    robot_1 gets none until robot_2 is heard again."""
    _occ, world = small_world
    starts = {f"robot_{i + 1}": p for i, p in enumerate(spread_start_poses(world, 2))}
    robots = sorted(starts)
    policy = CoordinatorPolicy(world, robots, starts)
    policy.book.merge(policy.book.cells_of("robot_1"))
    theirs = policy.book.cells_of("robot_2")
    assert theirs and not policy.book.cells_of("robot_1")
    acks = []
    for k in range(1, 40):
        rows = {r: [[float(k), *starts[r][:2], 0.0]] for r in robots}
        for r in robots:
            policy.on_intent(IntentMsg(robot=r, seq=k, tick=20 * k, cell=-1,
                                       mode="idle" if r == "robot_1" else "moving",
                                       x=starts[r][0], y=starts[r][1]))
        cut = ["robot_2"] if k < 20 else []
        acks.append(policy.on_batch(TrajectoryMsg(tick=20 * k, rows=rows, cut_off=cut)))
    assert all(not a.assignments for a in acks[:19])  # nothing shared while out of touch
    shared = next(a for a in acks[19:] if a.assignments).assignments
    assert shared["robot_1"] and sorted(shared["robot_1"] + shared["robot_2"]) == theirs


def test_no_stall_while_a_robot_sweeps_on_out_of_touch(small_world):
    """Nothing new heard for twice STALL_S with both robots waiting, but robot_2 cut off
    from the fleet and still driving (``cut_off`` in the simulator's batches): what it
    sweeps is not heard of yet, so the run goes on; once it is back and nothing comes,
    it ends "stalled" STALL_S later."""
    _occ, world = small_world
    starts = {f"robot_{i + 1}": p for i, p in enumerate(spread_start_poses(world, 2))}
    robots = sorted(starts)
    policy = CoordinatorPolicy(world, robots, starts)
    ends = []
    for k in range(1, int(3.5 * STALL_S)):
        rows = {r: [[float(k), *starts[r][:2], 0.0]] for r in robots}
        for r in robots:
            policy.on_intent(IntentMsg(robot=r, seq=k, tick=20 * k, cell=-1, mode="waiting",
                                       x=starts[r][0], y=starts[r][1]))
        cut = ["robot_2"] if k <= 2 * STALL_S else []
        end = policy.on_batch(TrajectoryMsg(tick=20 * k, rows=rows, seen={}, cut_off=cut)).end
        ends.append((float(k), end))
        if end:
            break
    t, end = ends[-1]
    assert end == "stalled" and 3 * STALL_S <= t <= 3 * STALL_S + 2
    assert all(not e for _, e in ends[:-1])


def test_a_completion_that_no_longer_moves_on_ends_stalled(small_world):
    """In the completion, robots that drive about without reaching or setting out for a
    point (two that keep holding each other up) end the run "stalled" after STALL_S,
    not never (a run with edge-pass pieces joined within 2 m had not ended after 33
    min of wall time); while points are reached it goes on."""
    _occ, world = small_world
    starts = {f"robot_{i + 1}": p for i, p in enumerate(spread_start_poses(world, 2))}
    robots = sorted(starts)
    policy = CoordinatorPolicy(world, robots, starts)
    policy.on_batch(TrajectoryMsg(tick=1, rows={r: [[0.05, *starts[r][:2], 0.0]]
                                                for r in robots}))
    policy.book.merge(list(range(world.n_cells)))
    policy.on_batch(TrajectoryMsg(tick=20, rows={r: [[1.0, *starts[r][:2], 0.0]]
                                                 for r in robots}))
    book = policy.visits
    assert book is not None and (~book.done).sum() > 10
    todo = list(np.flatnonzero(~book.done))
    t, tick, ends = 1.0, 20, []
    while t < 1.0 + 3 * STALL_S:
        t, tick = t + 1.0, tick + 20
        rows = {}
        for k, r in enumerate(robots):  # they drive to and fro, reaching nothing
            x, y = starts[r][:2]
            rows[r] = [[t, x + 0.05 * (tick % 2), y, 0.0]]
            policy.on_intent(IntentMsg(robot=r, seq=tick + k, tick=tick, cell=-1,
                                       mode="completing", visits=7, x=x, y=y,
                                       points_seen=policy.points_handed))
        if t < 1.0 + STALL_S / 2:  # a point reached now and then, for a while
            rows[robots[0]].append([t + 0.01, *book.points[todo.pop(), :2], 0.0])
        ends.append((t, policy.on_batch(TrajectoryMsg(tick=tick, rows=rows)).end))
        if ends[-1][1]:
            break
    last_reached = 1.0 + STALL_S / 2
    assert all(end == "" for at, end in ends if at < last_reached + STALL_S), ends[-3:]
    assert ends[-1][1] == "stalled" and ends[-1][0] <= last_reached + STALL_S + 2.0
    assert any("no completion point reached" in line for line in policy.log)


def test_the_edge_pass_sweeps_the_wall_band_the_lanes_leave(small_world):
    """Three robots on turtlebot3_world, through the completion: with the edge pass they
    sweep 98 % of the floor on the 1 cm grid (95.4 % with lone points only), without
    touching a wall."""
    occ, world = small_world
    figures = {}
    for edge in (True, False):
        starts = {f"robot_{i + 1}": p for i, p in enumerate(spread_start_poses(world, 3))}
        sim = Simulator(occ, {r: SimRobot() for r in starts}, SimConfig())
        result = run_fleet(world, sim, starts, max_sim_s=5000, edge_pass=edge)
        assert result.completed
        assert_never_touching(occ, result)
        fine = fine_coverage(occ, 0.15, 0.3, list(result.trajectories.values()))
        figures[edge] = (fine.coverage_pct, len(sim.collisions))
    assert figures[True][0] >= 97.5 and figures[True][1] == 0, figures
    assert figures[True][0] >= figures[False][0] + 2.0, figures


def test_idle_intents_end_the_run_only_once_they_know_of_the_points(small_world):
    """An agent whose clock runs ahead of the simulator's (ROS 2 robots on the wall
    clock) sends idle intents stamped after the hand-out of the completion points but
    written before it heard of them: they end nothing (they once ended a real-robot run
    "complete" a second after the points went out, at 92 % of the floor); the same
    intents that echo the hand-out do."""
    _occ, world = small_world
    starts = {f"robot_{i + 1}": p for i, p in enumerate(spread_start_poses(world, 2))}
    robots = sorted(starts)
    policy = CoordinatorPolicy(world, robots, starts)
    rows = {r: [[1.0, *starts[r][:2], 0.0]] for r in robots}
    policy.on_batch(TrajectoryMsg(tick=20, rows=rows))
    policy.book.merge(list(range(world.n_cells)))
    ack = policy.on_batch(TrajectoryMsg(tick=40, rows=rows))
    assert ack.points == 1 and ack.visits and ack.end == ""
    for seen in (0, ack.points):
        for r in robots:
            policy.on_intent(IntentMsg(robot=r, seq=seen + 2, tick=10_000 + seen, cell=-1,
                                       mode="idle", x=starts[r][0], y=starts[r][1],
                                       visits=0, points_seen=seen))
        policy.visits.done[:] = True  # say every point was reached
        end = policy.on_batch(TrajectoryMsg(tick=60 + 20 * seen, rows=rows)).end
        assert end == ("complete" if seen else ""), (seen, end)


def test_the_final_batch_and_the_record_say_every_contact(small_world):
    """Two robots driven straight on until they touch something: one a standing person
    put in its way, the other a wall.  Only the simulator's final batch carries the
    contacts, all counted, listed by what was touched."""
    occ, _ = small_world
    # Between the pillars: robot_1 faces a person up the gap, robot_2 the bottom wall.
    starts = {"robot_1": (-0.55, 0.55, np.pi / 2), "robot_2": (0.55, -0.55, -np.pi / 2)}
    person = MovingObstacle(0.2, ((-0.55, 1.2),))
    sim = Simulator(occ, {r: SimRobot() for r in starts}, SimConfig(obstacles=(person,)))
    stepper = FleetStepper(sim, starts)
    assert stepper.take_batch().contacts is None  # not final: nothing said
    for _ in range(700):  # pushing on: a contact every tick, more than a batch lists
        sim.step({r: (0.3, 0.0) for r in starts})
    kinds = {(c.robot, c.with_what) for c in sim.collisions}
    assert ("robot_1", "obstacle 0") in kinds and ("robot_2", "wall") in kinds
    assert len(sim.collisions) > MAX_CONTACTS
    final = stepper.take_batch(final=True)
    assert final.contacts_total == len(sim.collisions) and len(final.contacts) == MAX_CONTACTS
    assert [(c.t, c.robot, c.with_what) for c in final.contacts] == [
        (c.t, c.robot, c.with_what) for c in sim.collisions[:MAX_CONTACTS]]
    record = contact_record(final)
    assert record["total"] == len(sim.collisions)
    assert record["listed"]["obstacle"] >= 1 and record["listed"]["wall"] >= 1
    assert sum(record["listed"].values()) == len(record["first"]) == MAX_CONTACTS
    assert contact_record(None) is None
    assert contact_record(TrajectoryMsg(tick=1, final=True)) is None  # real robots: unknown
