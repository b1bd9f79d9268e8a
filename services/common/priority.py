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


def realtime(priority: int) -> bool:
    """Run this thread, and every thread it starts from now on (Zenoh's runtime, torch's pool:
    call this before opening the session), under SCHED_FIFO at `priority` (1..99; 0: leave it).

    This is what a robot's control loop gets in ros2_control and the like: measured here, nice
    levels and autogroups do not keep 50 HTTP clients on two cores from delaying every stage of
    the loop by tens of milliseconds at p99, because the load's processes still win the CPU in
    turn. A FIFO thread runs as soon as it is runnable. Threads and child processes inherit the
    policy (SCHED_RESET_ON_FORK would reset threads too, Zenoh's among them): a child that must
    run normal says so itself (pinn's training worker calls `normal_thread`). The kernel's RT
    throttling (`/proc/sys/kernel/sched_rt_runtime_us`, 95 % by default) keeps a runaway from
    locking the machine. False, with a warning, where it is not permitted (no root or
    CAP_SYS_NICE)."""
    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        log.warning("real-time priority %d not set (%s): running at normal priority", priority, exc)
        return False
    log.info("running under SCHED_FIFO priority %d", priority)
    return True


def normal_scheduler() -> None:
    """The calling thread back on the normal scheduler, its nice unchanged (OSError when refused)."""
    if os.sched_getscheduler(0) != os.SCHED_OTHER:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def normal_thread(nice: int = 0) -> None:
    """Back to the normal scheduler for the calling thread, at `nice` (a worker thread of a
    real-time process that serves work which must not preempt the loop: pinn's API thread)."""
    try:
        normal_scheduler()
        import threading

        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)
    except OSError as exc:
        log.debug("thread priority not changed: %s", exc)
