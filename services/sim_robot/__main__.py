"""`python -m services.sim_robot`: the simulated arm on the bus until SIGINT/SIGTERM."""

from __future__ import annotations

import logging
import sys

from services.common.bus import session_unless_stopped
from services.common.heap import freeze_when_started
from services.common.priority import realtime
from services.common.runtime import configure_logging, load_settings, stop_event_on_signals
from services.common.stall import StallWatch
from services.sim_robot.config import SimRobotSettings
from services.sim_robot.node import run

log = logging.getLogger("services.sim_robot")


def main() -> int:
    settings = load_settings(SimRobotSettings, "sim_robot")
    configure_logging(settings.log_level)
    freeze_when_started()  # the node freezes its start-up heap once set up (services.common.heap)
    # Before the session: its threads inherit it. Only a sim paced to the wall clock: an unpaced
    # one steps as fast as it can and would hold a core at real-time priority.
    realtime(settings.realtime_priority if settings.realtime else 0)
    stop = stop_event_on_signals()
    with (
        StallWatch(settings.stall_restart_s, stop, name="sim_robot"),
        session_unless_stopped(settings, stop) as session,
    ):
        if session is not None:
            run(settings, session, stop)
    log.info("sim_robot stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
