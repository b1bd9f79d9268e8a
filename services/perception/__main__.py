"""`python -m services.perception`: camera images → detections until SIGINT/SIGTERM."""

from __future__ import annotations

import logging
import sys

import cv2
from services.common.bus import session_unless_stopped
from services.common.runtime import configure_logging, load_settings, stop_event_on_signals
from services.common.stall import StallWatch
from services.perception.config import PerceptionSettings
from services.perception.node import run

log = logging.getLogger("services.perception")


def main() -> int:
    settings = load_settings(PerceptionSettings, "perception")
    configure_logging(settings.log_level)
    # One small image at a time: OpenCV's thread pool would only contend for the shared cores.
    cv2.setNumThreads(1)
    stop = stop_event_on_signals()
    with StallWatch(settings.stall_restart_s, stop, name="perception"), session_unless_stopped(settings, stop) as session:
        if session is not None:
            run(settings, session, stop)
    log.info("perception stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
