"""Two routers of the router-only launcher linked router to router (`--connect`, and from the
deploy/zenoh configuration files with `--config`): a query from a client of one is answered by a
queryable behind the other, whichever router starts first."""

from __future__ import annotations

import pytest

from services.common.bus import open_session
from services.common.settings import ServiceSettings
from services.stack.stack import PROJECT_ROOT
from tests.conftest import free_port, wait_until

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(60)]

DEPLOY = PROJECT_ROOT / "deploy" / "zenoh"


def _answered(client, key: str) -> bool:
    return any(
        r.ok is not None and r.ok.payload.to_bytes() == b"from the robot side"
        for r in client.get(key, timeout=1.0)
    )


def _linked(processes, robot_args: list[str], compute_args: list[str], compute_first: bool) -> None:
    robot_port, compute_port = free_port(), free_port()
    robot = ["--router-only", "--listen", f"tcp/127.0.0.1:{robot_port}", *robot_args]
    compute = [
        "--router-only",
        "--listen",
        f"tcp/127.0.0.1:{compute_port}",
        "--connect",
        f"tcp/127.0.0.1:{robot_port}",
        *compute_args,
    ]
    for args in (compute, robot) if compute_first else (robot, compute):
        processes("services.stack", args=args)
    key = "pinnbot/test/router_link"
    robot_side = ServiceSettings(zenoh_mode="client", zenoh_connect=[f"tcp/127.0.0.1:{robot_port}"])
    compute_side = ServiceSettings(
        zenoh_mode="client", zenoh_connect=[f"tcp/127.0.0.1:{compute_port}"]
    )
    # The sessions wait for their router (`connect/timeout_ms: -1`); the test's timeout bounds that.
    with open_session(robot_side) as server:
        server.declare_queryable(key, lambda q: q.reply(key, b"from the robot side"))
        with open_session(compute_side) as client:
            wait_until(
                lambda: _answered(client, key), timeout=20, what="an answer across the router link"
            )


def test_a_router_started_with_connect_links_to_the_other(processes):
    _linked(processes, [], [], compute_first=False)


def test_the_compute_router_links_first_and_retries_until_the_robot_router_is_up(processes):
    _linked(processes, [], [], compute_first=True)


def test_the_deploy_configs_link_the_two_routers(processes):
    _linked(
        processes,
        ["--config", str(DEPLOY / "robot-host.json5")],
        ["--config", str(DEPLOY / "compute-host.json5")],
        compute_first=False,
    )


def test_connect_without_router_only_is_refused():
    from services.stack.launcher import main

    with pytest.raises(SystemExit) as exc:
        main(["--connect", "tcp/127.0.0.1:7447"])
    assert exc.value.code == 2
