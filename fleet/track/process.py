"""The tracker process (``fleet track``): with real ROS 2 robots, it takes the
simulator's place towards the coordinator.

Recipe: (1) load the scenario, declare the world's token (``alive/sim``: the coordinator
ends the run when it goes) (2) hear every robot's ``odom`` and ``amcl_pose`` on ROS 2
and place it in the map (``fleet.ros2.ros_base.OdomPose``: its odom frame's origin is
its scenario start) (3) wait for the coordinator and the agents (4) as readings come,
write rows and send each full batch (``fleet.track.odom_tracker``) with the robots
whose agents have gone, and each robot's state; act on nothing but the end of the run
(5) send the final batch.  Bad payloads are logged and dropped.
"""

from __future__ import annotations

import logging
import threading

from fleet import bus
from fleet.core.fleet_scenario import FleetScenario, Ros2Settings
from fleet.ros2.messages import RosCodec, RosType, decoded
from fleet.ros2.ros_base import OdomPose
from fleet.ros2.ros_bus import RosTopics
from fleet.sim.process import AgentsOnBus, CoordinatorOnBus
from fleet.track.odom_tracker import OdomTracker

log = logging.getLogger("fleet")


def run_track(scenario: FleetScenario, connect: list[str], stop: threading.Event) -> int:
    """Follow the fleet's real robots until the coordinator ends the run."""
    f = scenario.fleet
    robots = scenario.robot_ids  # (1)
    settings = scenario.ros2 or Ros2Settings()
    codec = RosCodec()
    placed = {r: OdomPose(scenario.start(r)) for r in robots}
    tracker = OdomTracker({r: scenario.start(r) for r in robots}, scenario.sim.dt_s)
    lock = threading.Condition()
    session = bus.open_client(connect, stop, log)
    if session is None:
        return 130
    with session:
        agents = AgentsOnBus(session, f, robots, stop, 30.0)
        coordinator = CoordinatorOnBus(session, f, stop, robots)

        def on_done(sample) -> None:
            if bus.decode_sample(sample, bus.DoneMsg, log) is not None:
                stop.set()
                with lock:
                    lock.notify_all()

        def on_odom(robot: str):
            def on_payload(payload: bytes) -> None:
                odom = decoded(codec.decode_odometry, payload, f"/{robot}/odom", log)
                if odom is None:
                    return
                with lock:
                    tracker.on_pose(robot, odom.stamp_s, placed[robot].on_odom(odom))
                    lock.notify_all()
            return on_payload

        def on_pose(robot: str):
            def on_payload(payload: bytes) -> None:
                estimate = decoded(codec.decode_pose, payload, f"/{robot}/amcl_pose", log)
                if estimate is None:
                    return
                with lock:
                    placed[robot].on_pose_estimate(estimate)
            return on_payload

        subs = [session.declare_subscriber(bus.key(f, "done"), on_done)]
        for r in robots:  # (2)
            topics = RosTopics(session, settings, "/" + r)
            subs.append(topics.subscribe("odom", RosType.ODOMETRY, on_odom(r)))
            subs.append(topics.subscribe("amcl_pose", RosType.POSE_WITH_COVARIANCE_STAMPED,
                                         on_pose(r)))
        state_pubs = {r: session.declare_publisher(bus.robot_key(f, r, "state")) for r in robots}
        token = session.liveliness().declare_token(bus.alive_key(f, "sim"))
        if not bus.wait_for_token(session, bus.alive_key(f, "coordinator"), 60.0):  # (3)
            log.error("no coordinator on %s after 60 s", connect)
            return 2
        missing = agents.wait_joined(scenario.sim.join_timeout_s)
        if missing:
            log.warning("agents %s did not join in %.0f s: their robots are lost",
                        ", ".join(sorted(missing)), scenario.sim.join_timeout_s)
        log.info("tracking %d ROS 2 robots (%s keys, domain %d): /<robot>/odom",
                 len(robots), settings.keys, settings.domain)
        lost: set[str] = set(missing)
        while not stop.is_set():  # (4)
            with lock:
                lock.wait(timeout=0.2)
                lost |= set(agents.gone())
                batches = tracker.advance(sorted(lost))
                poses = dict(tracker.latest)
            for batch in batches:
                coordinator.send(batch)
                for r, (x, y, theta) in poses.items():
                    state_pubs[r].put(bus.StateMsg(robot=r, t=batch.tick * tracker.dt_s, x=x,
                                                   y=y, theta=theta, alive=r not in lost
                                                   ).encode())
            coordinator.forget_acks()  # the tracker acts on nothing but the end
        with lock:
            final = tracker.take_batch(sorted(lost), final=True)
        coordinator.send(final)  # (5)
        log.info("run over at t=%.1f s (%d rows per robot)", tracker.newest_s, tracker.tick)
        token.undeclare()
        for s in [*subs, *agents.subs, coordinator.sub]:
            s.undeclare()
    return 0
