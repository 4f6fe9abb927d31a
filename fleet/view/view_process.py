"""The viewer feed: a bus client that turns fleet messages into the Rerun recording.

It only listens, so it works the same wherever the agents run: the simulator's
trajectory batches (robots, trails, swept floor, metrics), the coordinator's
assignments (regions) and the agents' intents (next cells).  Callbacks decode and
queue; the main loop logs.  Grid layers (regions, swept floor) go out through a
``GridPacer``, the metrics every METRICS_EVERY_S sim seconds, the robots once per
trajectory batch (1 sim s).  The loop ends when the
simulator's final batch has arrived (the simulator sends it once the run is over), or
on ``stop``.
"""

from __future__ import annotations

import logging
import queue
import threading

import numpy as np

from fleet import bus
from fleet.core.fleet_scenario import FleetScenario
from fleet.core.fleet_world import build_world
from fleet.core.maps import load_map
from fleet.view.rerun_view import FleetView, GridPacer, open_recording
from fleet.view.view_layers import SweepTracker

log = logging.getLogger("fleet.view")
METRICS_EVERY_S = 2.0  # time-series points per sim second: enough for runs of minutes


def rows_of(msg: bus.TrajectoryMsg, robots: list[str]) -> dict[str, np.ndarray]:
    """The well-formed (t, x, y, theta) rows of a trajectory batch, per known robot."""
    return {r: np.array(good, dtype=float) for r, good in msg.rows.items()
            if r in robots and good}


def run_viewer(scenario: FleetScenario, connect: list[str], stop: threading.Event,
               save: str | None = None, grpc_url: str | None = None,
               pacer: GridPacer | None = None, tls: bus.Tls | None = None) -> int:
    """Record the fleet's run from the bus until it is over; 0 when it saw the end.
    ``tls``: the viewer's certificate (a fleet on mutual TLS)."""
    f = scenario.fleet
    occ = load_map(scenario.map)
    first = scenario.start(scenario.robot_ids[0])
    world = build_world(occ, scenario.robot, (first[0], first[1]))
    robots = scenario.robot_ids
    rec = open_recording(f, save, grpc_url)
    view = FleetView(rec, world, robots)
    tracker = SweepTracker(world, robots)
    pacer = pacer or GridPacer()
    metrics_pacer = GridPacer(wall_s=0.0, sim_s=METRICS_EVERY_S)
    view.log_static()
    inbox: queue.Queue = queue.Queue()
    ctx = bus.FleetContext(frozenset(robots), world.n_cells)

    def queued(kind: type[bus.Message]):
        def on_sample(sample) -> None:
            msg = bus.decode_sample(sample, kind, log, ctx)
            if msg is not None:
                inbox.put(msg)
        return on_sample

    session = bus.open_client(connect, stop, log, tls=tls)
    if session is None:
        return 130  # stopped before the coordinator was there
    with session:
        subs = [session.declare_subscriber(bus.key(f, "sim", "trajectory"),
                                           queued(bus.TrajectoryMsg)),
                session.declare_subscriber(bus.key(f, "assign", "*"), queued(bus.AssignmentMsg)),
                session.declare_subscriber(bus.key(f, "robot", "*", "intent"),
                                           queued(bus.IntentMsg)),
                session.declare_subscriber(bus.key(f, "done"), queued(bus.DoneMsg))]
        token = session.liveliness().declare_token(bus.alive_key(f, "viewer"))
        if not bus.wait_for_token(session, bus.alive_key(f, "coordinator"), 60.0):
            log.error("no coordinator on %s after 60 s", connect)
            return 2
        for r in robots:  # the first regions, in case their publication came before us
            for reply in session.get(bus.assign_key(f, r), timeout=5.0):
                if reply.ok is not None:
                    inbox.put(bus.decode_sample(reply.ok, bus.AssignmentMsg, log, ctx))
        # The rows so far, in case the run started before we did (live batches that
        # overlap them are trimmed by time below).
        first = [bus.decode_sample(reply.ok, bus.TrajectoryMsg, log, ctx)
                 for reply in session.get(bus.key(f, "sim", "history"), timeout=10.0)
                 if reply.ok is not None]
        log.info("viewer recording %s", save or grpc_url)
        regions_changed = True
        seen_t: dict[str, float] = {}  # the last row time logged per robot
        code = 1
        while not stop.is_set():
            try:
                msg = first.pop(0) if first else inbox.get(timeout=0.5)
            except queue.Empty:
                continue
            if msg is None:
                continue
            if isinstance(msg, bus.AssignmentMsg):
                view.log_assignment(msg.robot, msg.cells)
                regions_changed = True
            elif isinstance(msg, bus.IntentMsg):
                view.set_time(tracker.t)
                view.log_intent(msg.robot, msg.next)
            elif isinstance(msg, bus.DoneMsg):
                log.info("t=%.1f the coordinator says the run is over: %s", msg.t, msg.reason)
            elif isinstance(msg, bus.TrajectoryMsg):
                batch = {r: rows[rows[:, 0] > seen_t.get(r, -np.inf)]
                         for r, rows in rows_of(msg, robots).items()}
                batch = {r: rows for r, rows in batch.items() if len(rows)}
                seen_t.update({r: float(rows[-1, 0]) for r, rows in batch.items()})
                for r, rows in batch.items():
                    tracker.add(r, rows)
                view.set_time(tracker.t)
                view.log_robots(batch, tracker.t)
                if msg.final or metrics_pacer.due(tracker.t):
                    view.log_metrics(tracker)
                if msg.final or pacer.due(tracker.t):
                    if regions_changed:
                        view.log_regions()
                        regions_changed = False
                    view.log_coverage(tracker)
                if msg.final:
                    code = 0
                    break
        log.info("viewer done at t=%.1f: coverage %.2f %%", tracker.t, tracker.coverage_pct)
        token.undeclare()
        for s in subs:
            s.undeclare()
    rec.flush()
    return code
