"""`python -m services.orchestrator`: the control loop.

Settings → Zenoh session → `ServiceRuntime("orchestrator")` → `LoopNode`, until SIGINT/SIGTERM;
then the loop, the runtime and the session are closed in that order. The HTTP gateway is a
process of its own (`python -m services.gateway`) that asks the loop over the bus.
"""

from __future__ import annotations

import logging
import sys
import threading

from services.common.bus import session_unless_stopped
from services.common.heap import freeze_when_started
from services.common.priority import realtime
from services.common.runtime import (
    ServiceRuntime,
    configure_logging,
    load_settings,
    stop_event_on_signals,
)
from services.common.stall import StallWatch
from services.orchestrator.config import OrchestratorSettings
from services.orchestrator.node import LoopNode

log = logging.getLogger("services.orchestrator")


def run(settings: OrchestratorSettings, stop: threading.Event) -> int:
    with session_unless_stopped(settings, stop) as session:
        if session is None:
            return 0
        with (
            ServiceRuntime(session, "orchestrator", settings.instance) as runtime,
            LoopNode(session, runtime, settings),
        ):
            runtime.freeze_startup_heap()
            stop.wait()
    return 0


def main() -> int:
    settings = load_settings(OrchestratorSettings, "orchestrator")
    configure_logging(settings.log_level)
    freeze_when_started()  # the node freezes its start-up heap once set up (services.common.heap)
    realtime(settings.realtime_priority)  # before the session: its threads inherit it
    stop = stop_event_on_signals()
    with StallWatch(settings.stall_restart_s, stop, name="orchestrator"):
        return run(settings, stop)


if __name__ == "__main__":
    sys.exit(main())
