"""A service process that is still running a while after its stop signal writes every thread's
stack to its log (services.common.runtime.stop_event_on_signals): a hung shutdown names the line
it hangs on. One that exits in time writes nothing."""

from __future__ import annotations

import signal
import subprocess
import sys

from tests.conftest import ROOT

SCRIPT = r"""
import sys, time
from services.common import runtime
runtime.SHUTDOWN_STACKS_AFTER_S = 0.5
stop = runtime.stop_event_on_signals()
print("ready", flush=True)
stop.wait()
if sys.argv[1] == "hang":
    def stuck_in_shutdown():
        time.sleep(3)
    stuck_in_shutdown()
"""


def _run(mode: str) -> str:
    proc = subprocess.Popen(
        [sys.executable, "-c", SCRIPT, mode],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout.readline().strip() == "ready"
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    return err


def test_a_shutdown_that_hangs_writes_the_threads_stacks():
    err = _run("hang")
    assert "stuck_in_shutdown" in err and "Thread" in err, err


def test_a_shutdown_in_time_writes_none():
    err = _run("exit")
    assert "stuck_in_shutdown" not in err and "Thread 0x" not in err, err
