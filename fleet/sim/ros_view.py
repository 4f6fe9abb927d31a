"""The simulator's ROS 2 view (``fleet sim`` with ``ros2`` in the scenario): each
simulated robot is a ROS 2 robot under ``/<robot id>``, publishing ``odom``
(nav_msgs/msg/Odometry, its odom frame being its start pose) and ``scan``
(sensor_msgs/msg/LaserScan) every tick and taking ``cmd_vel`` (geometry_msgs/msg/Twist
or TwistStamped).  The robots' bases then run in their agents (``fleet.ros2.ros_base``),
as on real robots; the simulator only moves bodies.

The loop, one tick as a recipe:

1. record every robot's row;
2. at a batch boundary apply the coordinator's ack (lost robots stop) and hand it the
   batch (which counts no answers: ``seen`` is empty);
3. publish every moving robot's scan, then its odometry;
4. wait for one ``cmd_vel`` from each of them whose agent is alive, answering that
   odometry: in lockstep as long as it takes, paced up to PACED_REPLY_WAIT_S (at 10x
   real time a millisecond of latency is ten of a real robot's), then take the newest
   command each robot has sent (none for CMD_TIMEOUT_S of wall time: stand still);
5. step the simulator with those commands (a robot without one stands still).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

from fleet.core.fleet_scenario import Ros2Settings
from fleet.ros2.messages import Odom, RosCodec, RosType, Scan, decoded
from fleet.ros2.ros_base import Frame2D
from fleet.ros2.ros_bus import RosTopics
from fleet.sim.lidar import LidarSpec
from fleet.sim.lockstep import CoordinatorPort, FleetStepper, batch_boundary
from fleet.sim.simulator import RobotState

log = logging.getLogger("fleet")
# What a ROS 2 robot's scan looks like when the scenario sets no lidar: a TurtleBot 3's
# LDS-01 (360 beams, 3.5 m).
ROS_LIDAR = LidarSpec(beams=360, fov_rad=2 * math.pi, range_m=3.5)
SCAN_RANGE_MIN_M = 0.05
# Paced runs: a robot whose last command is older than this [wall s] stops, as a real
# base's cmd_vel timeout stops it when its driver falls silent.
CMD_TIMEOUT_S = 0.5
# Paced runs wait this long [wall s] for a command answering the last odometry (or a
# tick's wall time, if longer): a real robot's control loop answers within a fraction
# of its 50 ms period, which at 10x real time is 5 ms of wall time, less than a busy
# machine's scheduling delays.
PACED_REPLY_WAIT_S = 0.05
SILENT_AFTER = 3  # paced: readings in a row unanswered, then the robot is not waited for


def robot_readings(codec: RosCodec, st: RobotState, odom_from_map: Frame2D, lidar: LidarSpec
                   ) -> tuple[bytes | None, bytes]:
    """A simulated robot's LaserScan (None without a scan) and Odometry payloads; its
    odom frame is ``odom_from_map`` (the inverse of its start pose)."""
    scan = None
    if st.scan is not None:
        angles = lidar.angles()
        increment = float(angles[1] - angles[0]) if len(angles) > 1 else 0.0
        scan = codec.encode_scan(Scan(st.t, float(angles[0]), increment, SCAN_RANGE_MIN_M,
                                      lidar.range_m, st.scan))
    x, y, yaw = odom_from_map.apply(*st.odom)
    return scan, codec.encode_odometry(Odom(st.t, x, y, yaw, st.v, st.omega))


class RobotsOnRos:
    """The simulated robots' ROS 2 topics: odometry and scans out, commands in."""

    def __init__(self, session, settings: Ros2Settings, robots: list[str],
                 starts: dict[str, tuple[float, float, float]], lidar: LidarSpec,
                 reply_timeout_s: float, stop: threading.Event) -> None:
        self.codec = RosCodec()
        self.settings = settings
        self.lidar = lidar
        self.reply_timeout_s = reply_timeout_s
        self.stop = stop
        self.odom_from_map = {r: Frame2D(*starts[r]).inverse() for r in robots}
        self.lock = threading.Condition()
        self.sent = dict.fromkeys(robots, 0)  # odometry readings published
        self.got = dict.fromkeys(robots, 0)  # commands heard
        self.command = {r: (0.0, 0.0) for r in robots}
        self.command_at = dict.fromkeys(robots, -math.inf)  # wall time of the last one
        self.silent = dict.fromkeys(robots, 0)  # readings in a row not answered in time
        self.fresh = dict.fromkeys(robots, False)  # a command came since the last reading
        self.waited_s = 0.0
        self.topics = {r: RosTopics(session, settings, "/" + r) for r in robots}
        twist = RosType.TWIST_STAMPED if settings.cmd_vel_stamped else RosType.TWIST
        self.odom_pubs = {r: t.publisher("odom", RosType.ODOMETRY) for r, t in self.topics.items()}
        self.scan_pubs = {r: t.publisher("scan", RosType.LASER_SCAN)
                          for r, t in self.topics.items()}
        self.subs = [t.subscribe("cmd_vel", twist, self._on_command(r))
                     for r, t in self.topics.items()]

    def _on_command(self, robot: str) -> Callable[[bytes], None]:
        def on_payload(payload: bytes) -> None:
            command = decoded(lambda raw: self.codec.decode_twist(
                raw, self.settings.cmd_vel_stamped), payload, f"{robot}/cmd_vel", log)
            if command is None:
                return
            with self.lock:
                self.command[robot] = command
                self.command_at[robot] = time.monotonic()
                self.got[robot] += 1
                self.fresh[robot] = True
                self.lock.notify_all()
        return on_payload

    def publish(self, robot: str, st: RobotState) -> None:
        """(3) The robot's scan, then its odometry."""
        scan, odom = robot_readings(self.codec, st, self.odom_from_map[robot], self.lidar)
        if scan is not None:
            self.scan_pubs[robot].put(scan)
        with self.lock:
            self.sent[robot] += 1
            self.fresh[robot] = False
        self.odom_pubs[robot].put(odom)

    def commands(self, robots: list[str], alive: Callable[[str], bool],
                 tick_wall_s: float | None) -> dict[str, tuple[float, float]]:
        """(4) Each robot's command once it answers its last odometry: lockstep
        (``tick_wall_s`` None) waits up to the reply timeout, a paced run up to
        PACED_REPLY_WAIT_S or one tick's wall time, then takes the newest command there
        is."""
        lockstep = tick_wall_s is None
        t0 = time.perf_counter()
        with self.lock:
            # Lockstep: every reading is answered (the driver cannot skip one), so count.
            # Paced: a driver skips readings it is late for; wait for a command newer
            # than the last reading; a robot whose commands stopped coming is not waited
            # for until they come again (its driver is gone or frozen).
            waited = [r for r in robots if lockstep or self.silent[r] < SILENT_AFTER]

            def has_answer(r: str) -> bool:
                return self.got[r] >= self.sent[r] if lockstep else self.fresh[r]

            def answered() -> bool:
                return self.stop.is_set() or all(has_answer(r) or not alive(r) for r in waited)

            wait_s = self.reply_timeout_s if lockstep else max(tick_wall_s, PACED_REPLY_WAIT_S)
            ok = self.lock.wait_for(answered, wait_s)
            self.waited_s += time.perf_counter() - t0
            if lockstep:
                if not ok:
                    late = [r for r in robots if self.got[r] < self.sent[r]]
                    log.warning("no cmd_vel from %s in %.0f s; they stand still",
                                ", ".join(late), self.reply_timeout_s)
                    for r in late:
                        self.got[r] = self.sent[r]
                        self.command[r] = (0.0, 0.0)
                return {r: self.command[r] for r in robots}
            for r in robots:
                self.silent[r] = 0 if self.fresh[r] else self.silent[r] + 1
            now = time.monotonic()
            return {r: self.command[r] if now - self.command_at[r] <= CMD_TIMEOUT_S
                    else (0.0, 0.0) for r in robots}

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


def run_ros_loop(stepper: FleetStepper, robots: RobotsOnRos, agents, coordinator:
                 CoordinatorPort, tick_wall_s: float | None, stopped: Callable[[], bool],
                 after_tick: Callable[[FleetStepper], None] | None = None) -> str:
    """Run the loop until the coordinator ends the run (its reason) or ``stopped()``.
    ``agents`` tells which agents are alive and which have gone (``AgentsOnBus``);
    ``tick_wall_s``: a paced run's wall time per tick (None: lockstep)."""
    while not stopped():
        stepper.record()  # (1)
        end = batch_boundary(stepper, coordinator)  # (2)
        if end:
            return end
        for r in agents.gone():
            stepper.mark_lost(r)
        moving = [r for r in stepper.robots
                  if r not in stepper.lost and stepper.states[r].alive]
        for r in moving:  # (3)
            robots.publish(r, stepper.states[r])
        commands = robots.commands(moving, agents.is_alive, tick_wall_s)  # (4)
        stepper.commands = {r: commands.get(r, (0.0, 0.0)) for r in stepper.robots}
        stepper.step()  # (5)
        if after_tick is not None:
            after_tick(stepper)
    return "stopped"

