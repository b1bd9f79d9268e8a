"""Lowering a process's CPU priority so that it really yields to the loop.

With the kernel's autogroup scheduling (`/proc/sys/kernel/sched_autogroup_enabled`, on in most
distributions), every session is a scheduling group of its own, and a process's nice value only
ranks it among the processes of its own session. The embedded stack starts each service in a
session of its own, so `nice` alone changed nothing between the gateway and the loop (measured:
the loop's end_to_end p99 under 50 HTTP clients was the same at gateway nice 0, 5 and 19). The
group's own nice (`/proc/self/autogroup`) is what ranks it against the others.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

log = logging.getLogger(__name__)

AUTOGROUP = Path("/proc/self/autogroup")


def lower_priority(nice: int) -> None:
    """Nice this process to at least `nice`, and its autogroup too where the kernel has them and
    the group is this process's own (it leads its session, as under the embedded stack): a group
    shared with a terminal's shell is left alone."""
    if nice <= 0:
        return
    current = os.nice(0)
    if nice > current:
        os.nice(nice - current)
    if os.getsid(0) != os.getpid():
        return
    try:
        if AUTOGROUP.exists():
            AUTOGROUP.write_text(str(nice))
    except OSError as exc:  # no autogroups, or not allowed: the process nice still holds
        log.debug("autogroup nice not set: %s", exc)
