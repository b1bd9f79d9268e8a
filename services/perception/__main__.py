"""`python -m services.perception`: camera images → detections until SIGINT/SIGTERM.

`python -m services.perception train`: render a training set (or take `--dataset`), train the
CNN locator and store it where perception finds it (`<data_dir>/locators/`, current).
"""

from __future__ import annotations

import logging
import sys

import cv2

from services.common.bus import session_unless_stopped
from services.common.heap import freeze_when_started
from services.common.priority import realtime
from services.common.runtime import configure_logging, load_settings, stop_event_on_signals
from services.common.stall import StallWatch
from services.perception.config import PerceptionSettings
from services.perception.node import locator_for, run

log = logging.getLogger("services.perception")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    settings = load_settings(PerceptionSettings, "perception")
    configure_logging(settings.log_level)
    freeze_when_started()  # the node freezes its start-up heap once set up (services.common.heap)
    if argv[:1] == ["train"]:
        from services.perception.train_cli import main as train_main

        return train_main(argv[1:], settings)
    realtime(settings.realtime_priority)  # before the session: its threads inherit it
    # One small image at a time: OpenCV's thread pool would only contend for the shared cores.
    cv2.setNumThreads(1)
    try:
        locator = locator_for(settings)
    except LookupError as exc:  # no stored CNN: say which command makes one
        print(f"perception: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"perception: the stored CNN locator is unusable: {exc}", file=sys.stderr)
        return 2
    stop = stop_event_on_signals()
    with (
        StallWatch(settings.stall_restart_s, stop, name="perception"),
        session_unless_stopped(settings, stop) as session,
    ):
        if session is not None:
            run(settings, session, stop, locator)
    log.info("perception stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
