"""The coordinator's journal: a policy rebuilt from it is the policy that wrote it."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from conftest import SMALL_MAP

from fleet.bus import AckMsg, EventMsg, IntentMsg, TrajectoryMsg
from fleet.coordinator.batch_barrier import BatchBarrier
from fleet.coordinator.coordinator_policy import CoordinatorPolicy
from fleet.coordinator.journal import Journal, JournalError, read_journal, replay
from fleet.core.fleet_world import build_world, spread_start_poses
from fleet.core.footprint import RobotSpec
from fleet.core.maps import load_map
from fleet.run.fleet_loop import BrainsInProcess, PolicyInProcess
from fleet.sim.lockstep import FleetStepper, run_lockstep
from fleet.sim.simulator import Fault, SimConfig, SimRobot, Simulator
from robot_agent.agent_process import Inbox
from robot_agent.brain import AgentBrain


class JournalingCoordinator(PolicyInProcess):
    """The in-process coordinator, journaling as the coordinator process does: the
    policy takes the intents heard, then the batch; the journal gets both before the
    ack is out."""

    def __init__(self, policy: CoordinatorPolicy, brains: dict[str, AgentBrain],
                 journal: Journal) -> None:
        super().__init__(policy, brains)
        self.journal = journal
        self.sent: list[AckMsg] = []

    def send(self, msg: TrajectoryMsg) -> None:
        taken = list(self.policy.pending)
        ack = self.policy.on_batch(msg)
        self.journal.append(msg, taken)
        self.acks[msg.tick] = ack
        self.sent.append(ack)


@pytest.fixture(scope="module")
def journaled_run(tmp_path_factory):
    """A 3-robot run on the small map, robot_2's body dying at 40 s, journaled."""
    occ = load_map(SMALL_MAP)
    world = build_world(occ, RobotSpec(0.15), "center")
    starts = {f"robot_{i + 1}": p for i, p in enumerate(spread_start_poses(world, 3))}
    robots = sorted(starts)
    sim = Simulator(occ, {r: SimRobot() for r in robots},
                    SimConfig(faults=(Fault("robot_2", 40.0, "die"),)))
    policy = CoordinatorPolicy(world, robots, starts, max_sim_s=5000)
    brains = {r: AgentBrain(world, r, rank=i) for i, r in enumerate(robots)}
    for r, brain in brains.items():
        brain.assign(policy.book.cells_of(r), policy.book.revision)
    path = tmp_path_factory.mktemp("journal") / "journal.jsonl"
    journal = Journal(path, fresh=True)
    port = JournalingCoordinator(policy, brains, journal)
    end = run_lockstep(FleetStepper(sim, starts), BrainsInProcess(brains, policy), port,
                       lockstep=True, stopped=lambda: False)
    journal.close()
    assert end == "complete"
    return world, robots, starts, policy, port.sent, path


def fresh_policy(world, robots, starts) -> CoordinatorPolicy:
    return CoordinatorPolicy(world, robots, starts, max_sim_s=5000)


def test_a_policy_resumed_mid_run_decides_as_the_one_that_wrote_the_journal(journaled_run):
    """Replay the first half, then go on with the rest: every ack after the restart is
    the uninterrupted run's, and so is the end state (coverage, regions, rows, log)."""
    world, robots, starts, live, acks, path = journaled_run
    entries = read_journal(path)
    assert len(entries) == len(acks) > 100
    assert any(a.lost for a in acks) and any(a.visits for a in acks)  # losses, completion
    half = len(entries) // 2
    resumed = fresh_policy(world, robots, starts)
    replayed = replay(resumed, entries[:half])
    assert replayed.last_batch == entries[half - 1].batch
    assert replayed.last_ack == acks[half - 1]
    assert replayed.intents == [i for e in entries[:half] for i in e.intents]
    for entry, expected in zip(entries[half:], acks[half:], strict=True):
        for msg in entry.intents:
            resumed.on_intent(msg)
        assert resumed.on_batch(entry.batch) == expected
    assert np.array_equal(resumed.book.covered, live.book.covered)
    assert np.array_equal(resumed.book.owner, live.book.owner)
    assert resumed.rows == live.rows
    assert resumed.log == live.log and resumed.t == live.t


def test_a_partial_last_line_is_dropped_and_a_damaged_one_refused(journaled_run, tmp_path):
    *_, path = journaled_run
    data = path.read_bytes()
    lines = data.split(b"\n")
    cut = tmp_path / "cut.jsonl"
    cut.write_bytes(data[:len(data) - len(lines[-2]) // 2 - 1])  # killed mid-write
    assert len(read_journal(cut)) == len(lines) - 2
    damaged = tmp_path / "damaged.jsonl"
    damaged.write_bytes(b"\n".join([lines[0], b'{"batch": 3}', *lines[1:]]))
    with pytest.raises(JournalError, match="line 2"):
        read_journal(damaged)
    with pytest.raises(JournalError, match="cannot read"):
        read_journal(tmp_path / "none.jsonl")


def intent(robot: str, seq: int, covered: list[int]) -> IntentMsg:
    return IntentMsg(robot=robot, seq=seq, tick=seq, cell=0, covered=covered)


def test_intents_sent_again_are_taken_once():
    """After a restart agents send their recent intents again: one the journal holds,
    or one heard already, is not released a second time; one forged with the seq of a
    real one does not shut the real one out."""
    taken = intent("robot_1", 1, [5])
    barrier = BatchBarrier(["robot_1", "robot_2"], timeout_s=10.0)
    barrier.taken_before([taken])
    assert barrier.heard == {"robot_1": 1, "robot_2": 0}
    forged = intent("robot_2", 1, list(range(100)))
    for msg in [taken, intent("robot_1", 2, [6]), intent("robot_1", 2, [6]), forged,
                intent("robot_2", 1, [7])]:
        barrier.add_intent(msg)
    barrier.add_batch(TrajectoryMsg(tick=20, seen={"robot_1": 2, "robot_2": 1}), 0.0)
    _batch, due = barrier.release(0.0)
    assert [(m.robot, m.seq, m.covered) for m in due] == [
        ("robot_1", 2, [6]), ("robot_2", 1, forged.covered), ("robot_2", 1, [7])]


def test_an_intent_that_comes_late_does_not_turn_the_robots_mode_back(journaled_run):
    """Its covered cells count; the robot's mode and cell stay the newer intent's."""
    world, robots, starts, *_ = journaled_run
    policy = fresh_policy(world, robots, starts)
    x, y = starts["robot_1"][:2]
    cells = [world.cell_of(x, y)]
    newer = IntentMsg(robot="robot_1", seq=5, tick=19, cell=cells[0], mode="idle", x=x, y=y)
    older = IntentMsg(robot="robot_1", seq=4, tick=10, cell=cells[0], mode="moving", x=x,
                      y=y, covered=cells)
    for tick, msg in [(20, newer), (40, older)]:
        policy.on_intent(msg)
        policy.on_batch(TrajectoryMsg(tick=tick, rows={"robot_1": [[tick / 20, x, y, 0.0]]}))
    assert policy.intents["robot_1"] is newer
    assert policy.book.covered[cells].all()


def test_an_agent_takes_each_intent_and_ack_once(journaled_run):
    """What comes again after a restart: a duplicate ack is dropped, an intent already
    applied gives only its covered cells (where that peer stood is old news)."""
    world, robots, starts, *_ = journaled_run
    brain = AgentBrain(world, "robot_1", rank=0)
    inbox = Inbox(brain, {r: i for i, r in enumerate(robots)})
    x, y = starts["robot_2"][:2]
    here = world.cell_of(x, y)
    step = dict(robot="robot_2", tick=1, x=x, y=y)
    inbox.add(IntentMsg(seq=1, cell=here, covered=[here], **step))
    inbox.add(AckMsg(tick=20))
    event = EventMsg(robot="robot_1", seq=1, tick=21, t=1.05, kind="wake", x=0.0, y=0.0,
                     theta=0.0, seen={"robot_2": 1}, acked=20)
    inbox.apply_until(event, threading.Event())
    assert brain.peers["robot_2"].cell == here
    neighbour = int(np.nonzero(world.grid.neighbours[here] >= 0)[0][0])
    cell = int(world.grid.neighbours[here][neighbour])
    inbox.add(AckMsg(tick=20))  # the restarted coordinator's last ack, again
    inbox.add(IntentMsg(seq=1, cell=cell, covered=[cell], **step))  # sent again, changed
    assert inbox.acks == [] and inbox.intents == []
    inbox.apply_until(event, threading.Event())
    assert brain.peers["robot_2"].cell == here  # not moved back to an old cell
    assert brain.known_covered[cell]  # but what it covered is known


def test_nobody_waits_for_what_a_dead_peer_did_not_send(journaled_run):
    """An agent killed between its route and its intent: the event and the batch that
    count the intent go on once its token is gone, instead of waiting 10 s for it."""
    world, robots, *_ = journaled_run
    inbox = Inbox(AgentBrain(world, "robot_1", rank=0), {r: i for i, r in enumerate(robots)})
    event = EventMsg(robot="robot_1", seq=1, tick=21, t=1.05, kind="wake", x=0.0, y=0.0,
                     theta=0.0, seen={"robot_2": 1})
    assert not inbox.ready(event)
    inbox.peer_alive("robot_2", there=False)
    assert inbox.ready(event)
    inbox.peer_alive("robot_2", there=True)
    assert not inbox.ready(event)
    barrier = BatchBarrier(["robot_1", "robot_2"], timeout_s=10.0)
    barrier.add_batch(TrajectoryMsg(tick=20, seen={"robot_1": 0, "robot_2": 1}), 0.0)
    assert barrier.release(0.0) is None
    barrier.gone.add("robot_2")
    assert barrier.release(0.0) is not None
