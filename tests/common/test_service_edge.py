"""Every service's edge: settings read only `PINNBOT_`-prefixed names, and SIGTERM stops a service
at any moment, also while it is still waiting for an absent router."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from services.gateway.config import GatewaySettings
from services.orchestrator.config import OrchestratorSettings
from services.perception.config import PerceptionSettings
from services.pinn.config import PinnSettings
from services.sim_robot.config import SimRobotSettings
from tests.conftest import ROOT, free_port

SETTINGS = (
    SimRobotSettings,
    PerceptionSettings,
    PinnSettings,
    OrchestratorSettings,
    GatewaySettings,
)
SERVICES = ("sim_robot", "perception", "pinn", "orchestrator", "gateway")


@pytest.mark.parametrize("cls", SETTINGS, ids=lambda c: c.__name__)
def test_unprefixed_env_names_are_ignored(cls, monkeypatch):
    defaults = cls().model_dump()
    for name in cls.model_fields:
        monkeypatch.setenv(name.upper(), "-3x")  # HTTP_PORT, DATA_DIR, ROBOTS, LINK_LENGTHS, ...
    assert cls().model_dump() == defaults


def test_the_prefixed_name_wins_and_the_shared_one_still_works(monkeypatch):
    monkeypatch.setenv("HTTP_PORT", "9999")
    monkeypatch.setenv("PINNBOT_GATEWAY_HTTP_PORT", "8081")
    monkeypatch.setenv("PINNBOT_DATA_DIR", "/tmp/shared")
    settings = GatewaySettings()
    assert settings.http_port == 8081 and str(settings.data_dir) == "/tmp/shared"
    monkeypatch.setenv("PINNBOT_GATEWAY_DATA_DIR", "/tmp/own")
    assert str(GatewaySettings().data_dir) == "/tmp/own"


@pytest.mark.parametrize("token", [None, ""], ids=["no token", "empty token"])
def test_the_gateway_refuses_to_listen_beyond_loopback_without_a_token(token):
    env = {"PYTHONPATH": str(ROOT), "PINNBOT_GATEWAY_HTTP_HOST": "0.0.0.0"}
    if token is not None:
        env["PINNBOT_API_TOKEN"] = token
    result = subprocess.run(
        [sys.executable, "-m", "services.gateway"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "api_token" in lines[0] and "PINNBOT_API_TOKEN" in lines[0], (
        result.stderr
    )


@pytest.mark.e2e
@pytest.mark.parametrize("service", SERVICES)
def test_sigterm_stops_a_service_still_connecting_to_an_absent_router(service, tmp_path):
    log_path = tmp_path / f"{service}.log"
    env = {
        **os.environ,
        "PYTHONPATH": str(ROOT),
        "PINNBOT_ZENOH_MODE": "client",
        "PINNBOT_ZENOH_CONNECT": f"tcp/127.0.0.1:{free_port()}",  # nobody listens there
        "PINNBOT_DATA_DIR": str(tmp_path / "data"),
        "PINNBOT_GATEWAY_HTTP_PORT": str(free_port()),
    }
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", f"services.{service}"],
            cwd=ROOT,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        deadline = time.monotonic() + 60
        # `open_session` logs the endpoint before it waits for the router: the signal handler is in place.
        while b"zenoh client connect=" not in log_path.read_bytes():
            assert proc.poll() is None, log_path.read_text()
            assert time.monotonic() < deadline, (
                f"{service} never began to connect:\n{log_path.read_text()}"
            )
            time.sleep(0.05)
        time.sleep(0.5)  # well inside the wait for the router
        os.killpg(proc.pid, signal.SIGTERM)
        started = time.monotonic()
        code = proc.wait(10)
        took = time.monotonic() - started
        assert code == 0, log_path.read_text()
        # Promptly, not after its connect timeout: the bound leaves room for a loaded machine
        # (2.13 s seen with the suite on two workers; a service stuck in the wait takes the 10 s).
        assert took <= 5.0, f"{service} took {took:.2f} s to stop"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)


def _autogroup_nice(text: str) -> str:
    # "/autogroup-<id> nice <n>" for a process in an autogroup; empty for one in the root group
    # (a CI runner started outside any session of its own reads nothing here)
    return text.split()[-1] if text.strip() else "root"


@pytest.mark.parametrize("own_session", [True, False], ids=["own session", "shared session"])
def test_lower_priority_nices_the_process_and_only_its_own_autogroup(own_session):
    code = (
        "import os; from services.common.priority import lower_priority; lower_priority(7); "
        "print(os.nice(0)); print(open('/proc/self/autogroup').read() or '-')"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        env={"PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=30,
        start_new_session=own_session,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    nice, _, group = out.stdout.partition("\n")
    assert int(nice) == max(7, os.nice(0))  # at least 7; a suite run under `nice` starts higher
    if Path("/proc/self/autogroup").exists():
        group_nice = _autogroup_nice(group.strip().strip("-"))
        # a session leader gets an autogroup of its own and nices it; a child sharing the test's
        # session leaves the shared group (or the root group) as the test sees it
        expected = "7" if own_session else _autogroup_nice(Path("/proc/self/autogroup").read_text())
        assert group_nice == expected


def test_realtime_covers_later_threads_but_not_a_normal_thread():
    code = textwrap.dedent("""\
        import os, subprocess, sys, threading
        from services.common.priority import normal_thread, realtime
        print(realtime(5))
        seen = {}
        t = threading.Thread(target=lambda: seen.update(later=os.sched_getscheduler(0))); t.start(); t.join()
        def worker():
            normal_thread(5)
            seen.update(normal=os.sched_getscheduler(0), nice=os.getpriority(os.PRIO_PROCESS, threading.get_native_id()))
        t = threading.Thread(target=worker); t.start(); t.join()
        print(os.sched_getscheduler(0) == os.SCHED_FIFO, seen['later'] == os.SCHED_FIFO, seen['normal'] == os.SCHED_OTHER, seen['nice'])
    """)
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        env={"PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    permitted, checks = out.stdout.splitlines()
    if permitted == "False":
        pytest.skip("SCHED_FIFO not permitted here (no root or CAP_SYS_NICE)")
    assert checks.split() == ["True", "True", "True", "5"], out.stdout
