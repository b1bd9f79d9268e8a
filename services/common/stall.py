"""A service that was stopped for longer than its peers wait for it restarts itself in place.

Zenoh peers drop a peer they have not heard from for the session lease (10 s, with a keep-alive
every 2.5 s, so after 7.5–10 s of silence). A process that comes back after that (SIGSTOP, a VM
or container pause, a swap storm) finds every peer gone and reconnects; but the peer links are
redialled once, on the router's gossip, and that gossip reaches the thawed process while it still
holds its own stale links, so it skips the redial and the link is never made again. Measured
here: after pinn was frozen 12 s, the orchestrator's IK queries found no queryable (or timed out)
for as long as we watched, while a new session reached pinn at once (eclipse-zenoh/zenoh#2806 is
the same family). A restart heals it: a new session that every peer meets afresh
(`python -m bench.rejoin`: 12 of 12 freezes, against 7 of 8 without the restart).

So each service runs inside a `StallWatch` (`with StallWatch(limit_s, stop): ...`): a thread
that ticks every `tick_s` and, when one tick comes `limit_s` or more after the one before while
the process used almost no CPU in between (stopped, not merely busy: a C call that keeps the GIL,
loading a URDF, also delays the tick, but its CPU time runs with the clock), sets the service's
stop event (the service closes as on SIGTERM) and, on leaving the `with` block, replaces the
process with a fresh run of the same command line (`os.execv`: same pid, same process group,
same environment). If the orderly close has not finished within `grace_s`, the thread execs on
its own. The limit sits under the 7.5 s at which peers may start dropping this process and far
above any pause a working process has (tens of milliseconds).
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import time
from collections.abc import Callable
from typing import Self

log = logging.getLogger(__name__)


class StallWatch:
    def __init__(
        self,
        limit_s: float,
        stop: threading.Event,
        tick_s: float = 0.25,
        grace_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
        cpu_clock: Callable[[], float] = time.process_time,
        name: str = "service",
    ) -> None:
        """`limit_s` 0 turns the watch off."""
        self.limit_s = limit_s
        self.stop = stop
        self.tick_s = tick_s
        self.grace_s = grace_s
        self.clock = clock
        self.cpu_clock = cpu_clock
        self.name = name
        self.stalled_s: float | None = None
        """How long the process was stopped, once a stall was seen."""
        self._last, self._last_cpu = clock(), cpu_clock()
        self._exec_lock = threading.Lock()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------ the decision (no threads)

    def observe(self) -> bool:
        """One tick: True (and the stop event set) when this tick came `limit_s` after the last
        and the process ran for less than half of that time."""
        now, cpu = self.clock(), self.cpu_clock()
        gap, cpu_gap = now - self._last, cpu - self._last_cpu
        self._last, self._last_cpu = now, cpu
        if (
            self.limit_s > 0
            and self.stalled_s is None
            and gap >= self.limit_s
            and cpu_gap < gap / 2
        ):
            self.stalled_s = gap
            log.warning(
                "%s did not run for %.1f s (limit %.1f s): its Zenoh peers may have dropped it; restarting in place",
                self.name,
                gap,
                self.limit_s,
            )
            self.stop.set()
            return True
        return False

    # ------------------------------------------------------------ the thread and the restart

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        # Also when the service's close raised: a stalled process restarts rather than exits.
        self.restart_if_stalled()

    def start(self) -> Self:
        if self.limit_s > 0:
            self._last, self._last_cpu = self.clock(), self.cpu_clock()
            self._thread = threading.Thread(target=self._run, name="stall-watch", daemon=True)
            self._thread.start()
        return self

    def _run(self) -> None:
        while self.stalled_s is None:
            time.sleep(self.tick_s)
            if self.observe():
                break
            if self.stop.is_set():  # an ordinary stop (a signal): nothing to watch any more
                return
        time.sleep(self.grace_s)
        log.warning(
            "%s did not close within %.1f s of the stall: restarting anyway",
            self.name,
            self.grace_s,
        )
        self._exec()

    def restart_if_stalled(self) -> None:
        """Call when the service has closed: after a stall, the process starts over (no return)."""
        if self.stalled_s is not None:
            self._exec()

    def _exec(self) -> None:
        with self._exec_lock:
            argv = [sys.executable, *sys.orig_argv[1:]]
            log.warning("%s restarting: %s", self.name, " ".join(argv))
            for handler in logging.getLogger().handlers:
                handler.flush()
            sys.stdout.flush()
            sys.stderr.flush()
            os.execv(sys.executable, argv)
