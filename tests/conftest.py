"""Shared fixtures: free loopback ports, an in-process Zenoh router, process groups that stop.

Every Zenoh session here listens or connects on tcp/127.0.0.1:<free port> with multicast
scouting off; every process a test starts runs in its own process group and is stopped by the
test through that group.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from services.common.bus import open_session
from services.common.settings import ServiceSettings

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def router_endpoint() -> Iterator[str]:
    """A Zenoh router inside this test process, on a free loopback port."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(
        ServiceSettings(zenoh_mode="router", zenoh_listen=[endpoint], zenoh_connect=[])
    )
    try:
        yield endpoint
    finally:
        router.close()


@pytest.fixture(scope="session")
def pki_dir(tmp_path_factory) -> Path:
    """A CA and every identity's key and certificate (`services.stack.pki`), made once a session
    (read only: a test that damages files works on a copy)."""
    from services.stack.pki import make_pki

    tls_dir = tmp_path_factory.mktemp("pki") / "bus"
    make_pki(tls_dir)
    return tls_dir


@pytest.fixture
def client_settings(router_endpoint: str) -> ServiceSettings:
    return ServiceSettings(zenoh_mode="client", zenoh_connect=[router_endpoint])


@pytest.fixture
def session(client_settings: ServiceSettings):
    s = open_session(client_settings)
    try:
        yield s
    finally:
        s.close()


def wait_until(predicate, timeout: float = 10.0, interval: float = 0.02, what: str = "condition"):
    """Poll `predicate` until it returns a truthy value; that value, or AssertionError on timeout."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(interval)


class ServiceProcess:
    """`python -m <module>` in its own process group; stopped with SIGTERM then SIGKILL of that group."""

    def __init__(
        self, module: str, env: dict[str, str], log_path: Path, args: list[str] | None = None
    ) -> None:
        self.module = module
        self.log_path = log_path
        full_env = {**os.environ, "PYTHONPATH": str(ROOT), **env}
        self._log = open(log_path, "wb")  # noqa: SIM115 - the service writes it until stop()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", module, *(args or [])],
            cwd=ROOT,
            env=full_env,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def signal(self, sig: int) -> None:
        if self.alive():
            os.killpg(self.proc.pid, sig)

    def stop(self, timeout: float = 10.0) -> int | None:
        if self.alive():
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
            except ProcessLookupError:
                pass
        self._log.close()
        return self.proc.returncode

    def log(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-5000:]
        except OSError:
            return ""


@pytest.fixture
def processes(tmp_path: Path) -> Iterator[callable]:
    """Start service processes; all are stopped when the test ends, whatever happened."""
    started: list[ServiceProcess] = []

    def start(
        module: str, env: dict[str, str] | None = None, args: list[str] | None = None
    ) -> ServiceProcess:
        name = module.replace(".", "_") + f"_{len(started)}"
        p = ServiceProcess(module, env or {}, tmp_path / f"{name}.log", args)
        started.append(p)
        return p

    try:
        yield start
    finally:
        for p in reversed(started):
            p.stop()


# ---------------------------------------------------------------- a module's embedded stack
# Module-scoped fixtures on the module's `stack` fixture (an EmbeddedStack). A module tunes them
# with optional constants: BUS_MODE ("client", the default, or "peer": see
# `tests.bus_helpers.stack_session_settings`), JOINT_STATES_TIMEOUT_S (default 10) and
# HTTP_TIMEOUT_S (the `api` client's timeout, default 15).


@pytest.fixture(scope="module")
def bus(request, stack):
    """A session on the router of the module's `stack` (a client unless the module's BUS_MODE says)."""
    from tests.bus_helpers import stack_session_settings

    with open_session(
        stack_session_settings(stack, getattr(request.module, "BUS_MODE", "client"))
    ) as session:
        yield session


@pytest.fixture(scope="module")
def states(request, bus):
    """Every JointState the stack's sim publishes (`tests.bus_helpers.JointStates`)."""
    from tests.bus_helpers import JointStates

    js = JointStates(bus)
    wait_until(
        lambda: js.latest,
        timeout=getattr(request.module, "JOINT_STATES_TIMEOUT_S", 10),
        what="joint states",
    )
    yield js
    js.close()


@pytest.fixture(scope="module")
def api(request, stack):
    """An HTTP client on the stack's gateway, once /readyz answers 200."""
    import httpx

    from tests.bus_helpers import http_status

    with httpx.Client(
        base_url=stack.base_url, timeout=getattr(request.module, "HTTP_TIMEOUT_S", 15)
    ) as client:
        wait_until(
            lambda: http_status(client, "/readyz") == 200,
            timeout=60,
            interval=0.2,
            what="/readyz 200",
        )
        yield client
