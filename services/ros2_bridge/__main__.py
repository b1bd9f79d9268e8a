"""`python -m services.ros2_bridge`: pinnbot's topics on rmw_zenoh's wire until SIGINT/SIGTERM."""

from __future__ import annotations

import logging
import sys

from services.common.bus import open_session
from services.common.heap import freeze_when_started
from services.common.runtime import configure_logging, load_settings, stop_event_on_signals
from services.common.stall import StallWatch
from services.ros2_bridge.config import Ros2BridgeSettings
from services.ros2_bridge.node import run

log = logging.getLogger("services.ros2_bridge")


def main() -> int:
    settings = load_settings(Ros2BridgeSettings, "ros2_bridge")
    configure_logging(settings.log_level)
    freeze_when_started()  # the node freezes its start-up heap once set up (services.common.heap)
    stop = stop_event_on_signals()
    with (
        StallWatch(settings.stall_restart_s, stop, name="ros2_bridge"),
        open_session(settings) as session,
    ):
        run(settings, session, stop)
    log.info("ros2_bridge stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
