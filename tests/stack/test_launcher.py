"""Real processes: `make up` (the launcher in the foreground) comes up with no manual step and
stops everything on Ctrl-C with exit code 0; the embedded stack comes up whatever the start order.
"""

from __future__ import annotations

import json
import shutil
import signal
import urllib.request
from pathlib import Path

import pytest

from services.common import keys
from services.common.bus import open_session
from services.common.settings import ServiceSettings
from services.stack.stack import EmbeddedStack
from tests.conftest import free_port, wait_until

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(150)]

TINY_BOOTSTRAP = {"PINNBOT_PINN_BOOTSTRAP_EPOCHS": "10", "PINNBOT_PINN_BOOTSTRAP_N_TRAIN": "200"}


def _descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                kids = [int(c) for c in (task / "children").read_text().split()]
            except OSError:
                continue
            out.extend(kids)
            todo.extend(kids)
    return out


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return True
    return state == "Z"


def _ready(session, base_url: str) -> bool:
    alive = {
        str(r.ok.key_expr).split("/")[2]
        for r in session.liveliness().get(keys.alive(), timeout=1.0)
        if r.ok
    }
    if not alive >= set(keys.SERVICES):
        return False
    models = [r.ok for r in session.get(keys.pinn_models("list"), timeout=2.0) if r.ok]
    if not models or "arm0" not in json.loads(models[0].payload.to_bytes())["deployed"]:
        return False
    try:
        with urllib.request.urlopen(f"{base_url}/healthz", timeout=1.0) as response:
            return response.status == 200
    except OSError:
        return False


@pytest.fixture(scope="module")
def bootstrapped(tmp_path_factory) -> dict:
    return {"root": tmp_path_factory.mktemp("launcher")}


def test_make_up_runs_the_stack_until_ctrl_c_and_exits_0(processes, bootstrapped):
    root = bootstrapped["root"]
    router_port, http_port = free_port(), free_port()
    launcher = processes(
        "services.stack",
        env=TINY_BOOTSTRAP,
        args=[
            "--router-port",
            str(router_port),
            "--http-port",
            str(http_port),
            "--data-dir",
            str(root / "data"),
            "--log-dir",
            str(root / "logs"),
        ],
    )
    settings = ServiceSettings(zenoh_mode="client", zenoh_connect=[f"tcp/127.0.0.1:{router_port}"])
    with open_session(settings) as session:
        wait_until(
            lambda: not launcher.alive() or _ready(session, f"http://127.0.0.1:{http_port}"),
            timeout=120,
            interval=0.5,
            what="the stack",
        )
        assert launcher.alive(), launcher.log()
        children = _descendants(launcher.pid)
        assert len(children) >= 6  # the router and the five services
        wait_until(
            lambda: f"web console http://127.0.0.1:{http_port}/" in launcher.log(),
            timeout=10,
            interval=0.2,
            what="the console's address printed",
        )
    launcher.signal(signal.SIGINT)  # what Ctrl-C sends to the foreground process
    assert launcher.proc.wait(30) == 0, launcher.log()
    wait_until(
        lambda: all(_gone(pid) for pid in children),
        timeout=10,
        what="every process of the stack to end",
    )
    bootstrapped["data"] = root / "data"


def test_the_stack_comes_up_when_the_router_starts_last(tmp_path, bootstrapped):
    if "data" not in bootstrapped:
        pytest.skip("needs the data dir (with its default model) of the launcher test")
    shutil.copytree(bootstrapped["data"], tmp_path / "data")
    stack = EmbeddedStack(
        router_port=free_port(),
        http_port=free_port(),
        data_dir=tmp_path / "data",
        log_dir=tmp_path / "logs",
    )
    try:
        stack.start(router_last=True)
        stack.wait_ready(timeout=60)
        pids = dict(stack.pids)
        # The model trained by the first start is served: no second bootstrap.
        assert "training the default one" not in stack.log("pinn")
    finally:
        stack.stop()
    assert all(_gone(pid) for pid in pids.values())
