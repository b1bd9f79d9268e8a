"""`python -m services.sim_robot`: the simulated arm on the bus until SIGINT/SIGTERM."""

from __future__ import annotations

import logging
import sys

from pydantic import ValidationError

from services.common.bus import open_session
from services.common.codec import validation_summary
from services.common.runtime import configure_logging, stop_event_on_signals
from services.sim_robot.config import SimRobotSettings
from services.sim_robot.node import run

log = logging.getLogger("services.sim_robot")


def main() -> int:
    try:
        settings = SimRobotSettings()
    except ValidationError as exc:
        print(f"sim_robot: bad settings (PINNBOT_SIM_*): {validation_summary(exc, limit=10)}", file=sys.stderr)
        return 2
    configure_logging(settings.log_level)
    stop = stop_event_on_signals()
    with open_session(settings) as session:
        run(settings, session, stop)
    log.info("sim_robot stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
