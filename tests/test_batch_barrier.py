"""The coordinator's lockstep barrier: a batch waits for the intents it counts, and the
policy gets exactly those."""

from __future__ import annotations

from fleet.bus import IntentMsg, TrajectoryMsg
from fleet.coordinator.batch_barrier import BatchBarrier


def intent(robot: str, seq: int) -> IntentMsg:
    return IntentMsg(robot=robot, seq=seq, tick=seq, cell=0)


def test_a_batch_waits_for_what_it_counts_and_releases_nothing_newer():
    barrier = BatchBarrier(["robot_1", "robot_2"], timeout_s=10.0)
    batch = TrajectoryMsg(tick=20, seen={"robot_1": 2, "robot_2": 1})
    barrier.add_batch(batch, arrived_s=0.0)
    barrier.add_intent(intent("robot_1", 1))
    barrier.add_intent(intent("robot_2", 2))  # counted by no batch yet... and seq 1 missing
    assert barrier.release(now_s=1.0) is None  # robot_1's second intent has not come
    barrier.add_intent(intent("robot_1", 2))
    barrier.add_intent(intent("robot_1", 3))
    released = barrier.release(now_s=2.0)
    assert released is not None
    got, due = released
    assert got is batch
    assert [(m.robot, m.seq) for m in due] == [("robot_1", 1), ("robot_1", 2)]
    assert [(m.robot, m.seq) for m in barrier.held] == [("robot_2", 2), ("robot_1", 3)]
    assert barrier.release(now_s=3.0) is None  # no batch left


def test_a_late_batch_goes_with_what_came_and_lost_robots_are_not_waited_for():
    barrier = BatchBarrier(["robot_1", "robot_2"], timeout_s=10.0)
    barrier.add_batch(TrajectoryMsg(tick=20, seen={"robot_1": 5, "robot_2": 1},
                                    lost=["robot_1"]), arrived_s=0.0)
    assert barrier.release(now_s=1.0) is None  # robot_2's intent 1 is still to come
    assert not barrier.late(5.0) and barrier.late(10.5)
    got, due = barrier.release(now_s=10.5)
    assert got.tick == 20 and due == []
    barrier.add_batch(TrajectoryMsg(tick=40, seen={"robot_1": 9}, lost=["robot_1"]), 11.0)
    assert barrier.release(now_s=11.0)[0].tick == 40  # nothing to wait for
    barrier.add_intent(intent("robot_9", 1))  # a stranger is not held
    assert barrier.held == []


def test_a_batch_that_counts_no_answers_releases_everything_heard():
    """ROS 2 robots' answers never pass the simulator: a batch without them in ``seen``
    waits for none of their intents and takes every one heard so far."""
    barrier = BatchBarrier(["robot_1", "robot_2"], timeout_s=10.0)
    barrier.add_intent(intent("robot_1", 4))
    barrier.add_intent(intent("robot_2", 7))
    barrier.add_batch(TrajectoryMsg(tick=20, seen={}), arrived_s=0.0)
    got, due = barrier.release(now_s=0.0)
    assert got.tick == 20 and [(m.robot, m.seq) for m in due] == [("robot_1", 4), ("robot_2", 7)]
    assert barrier.held == []
