"""`StallWatch`: a process that was stopped longer than the limit closes and starts over in place.

The decision is tested with a clock the test moves; the restart with a real process that the
test stops (SIGSTOP) and resumes: it comes back as a fresh run under the same pid. What it is for,
the loop resuming after a service was frozen past its Zenoh lease, is in tests/test_faults_freeze.py.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from services.common.stall import StallWatch
from tests.conftest import wait_until

ROOT = Path(__file__).resolve().parents[2]


class FakeClock:
    def __init__(self, now: float = 100.0) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now


def test_a_tick_that_comes_late_by_the_limit_stops_the_service_once():
    clock, cpu, stop = (
        FakeClock(),
        FakeClock(1.0),
        threading.Event(),
    )  # cpu: the process's CPU time, not advancing
    watch = StallWatch(5.0, stop, clock=clock, cpu_clock=cpu)
    for _ in range(20):  # ordinary ticks, and a long but sub-limit pause
        clock.now += 0.25
        assert not watch.observe()
    clock.now += 4.9
    assert not watch.observe() and not stop.is_set() and watch.stalled_s is None
    clock.now += 6.0
    assert watch.observe()
    assert stop.is_set() and watch.stalled_s == 6.0
    clock.now += 7.0  # one stall, one restart
    assert not watch.observe() and watch.stalled_s == 6.0


def test_a_long_busy_spell_is_not_a_stall():
    # A C call that keeps the GIL (loading a URDF, say) delays the tick as much, but the process
    # ran the whole time: its CPU time moved with the clock.
    clock, cpu, stop = FakeClock(), FakeClock(1.0), threading.Event()
    watch = StallWatch(5.0, stop, clock=clock, cpu_clock=cpu)
    clock.now += 8.0
    cpu.now += 7.5
    assert not watch.observe() and not stop.is_set()
    clock.now += 8.0
    cpu.now += 1.0  # mostly stopped
    assert watch.observe() and stop.is_set()


def test_a_limit_of_zero_never_fires_and_starts_no_thread():
    clock, stop = FakeClock(), threading.Event()
    watch = StallWatch(0.0, stop, clock=clock).start()
    clock.now += 3600
    assert not watch.observe() and not stop.is_set()
    assert watch._thread is None
    watch.restart_if_stalled()  # no stall: returns


# The child, shaped like a service's main: one line per run with its pid, then it waits for its
# stop event; the watch sets it after a stall, and leaving the block restarts the process.
CHILD = """
import os, threading
from services.common.stall import StallWatch
stop = threading.Event()
with StallWatch(1.0, stop, tick_s=0.05, grace_s=5.0, name="child"):
    print("run", os.getpid(), flush=True)
    stop.wait()
    print("closed", os.getpid(), flush=True)
"""


def test_a_stopped_process_restarts_in_place_after_it_is_resumed(tmp_path):
    out = tmp_path / "child.log"
    with open(out, "wb") as log:
        child = subprocess.Popen(
            [sys.executable, "-c", CHILD],
            cwd=ROOT,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        lines = lambda: out.read_text().split("\n")
        wait_until(lambda: f"run {child.pid}" in lines(), timeout=30, what="the child's first run")
        time.sleep(0.3)
        assert lines().count(f"run {child.pid}") == 1  # no restart while it runs
        os.kill(child.pid, signal.SIGSTOP)
        time.sleep(1.5)
        os.kill(child.pid, signal.SIGCONT)
        wait_until(
            lambda: lines().count(f"run {child.pid}") == 2,
            timeout=30,
            what="a second run under the same pid",
        )
        text = out.read_text()
        assert f"closed {child.pid}" in text  # it closed in order first
        assert "child did not run for" in text and "restarting" in text
        assert child.poll() is None
    finally:
        os.killpg(child.pid, signal.SIGKILL)
        child.wait(10)
