"""`PINNBOT_ROS2_BRIDGE=true make up` adds the bridge to the embedded stack; off by default."""

from __future__ import annotations

import signal

import pytest

from services.common import keys
from services.common.bus import open_session
from services.common.settings import ServiceSettings
from services.stack.stack import SERVICES, StackError, services_from_env
from tests.conftest import free_port, wait_until


@pytest.mark.parametrize(
    "value, bridged",
    [
        (None, False),
        ("", False),
        ("false", False),
        ("0", False),
        ("true", True),
        ("TRUE", True),
        ("1", True),
        (" yes ", True),
    ],
)
def test_the_switch(value: str | None, bridged: bool) -> None:
    env = {} if value is None else {"PINNBOT_ROS2_BRIDGE": value}
    assert (
        services_from_env(env) == (*SERVICES, "ros2_bridge")
        if bridged
        else services_from_env(env) == SERVICES
    )


def test_a_bad_switch_names_the_variable() -> None:
    with pytest.raises(StackError, match="PINNBOT_ROS2_BRIDGE"):
        services_from_env({"PINNBOT_ROS2_BRIDGE": "maybe"})


@pytest.mark.e2e
@pytest.mark.timeout(120)
def test_make_up_starts_the_bridge_when_switched_on(processes, tmp_path) -> None:
    router_port = free_port()
    launcher = processes(
        "services.stack",
        env={
            "PINNBOT_ROS2_BRIDGE": "true",
            "PINNBOT_PINN_BOOTSTRAP_EPOCHS": "10",
            "PINNBOT_PINN_BOOTSTRAP_N_TRAIN": "200",
        },
        args=[
            "--router-port",
            str(router_port),
            "--http-port",
            str(free_port()),
            "--data-dir",
            str(tmp_path / "data"),
            "--log-dir",
            str(tmp_path / "logs"),
        ],
    )
    settings = ServiceSettings(zenoh_mode="client", zenoh_connect=[f"tcp/127.0.0.1:{router_port}"])
    with open_session(settings) as session:

        def bridged() -> bool:
            assert launcher.alive(), launcher.log()
            alive = [
                r
                for r in session.liveliness().get(keys.alive("ros2_bridge"), timeout=1.0)
                if r.ok is not None
            ]
            ros = [
                r
                for r in session.liveliness().get("@ros2_lv/0/**", timeout=1.0)
                if r.ok is not None
            ]
            return bool(alive and ros)

        wait_until(
            bridged,
            timeout=60,
            interval=0.5,
            what="the bridge's tokens (pinnbot's and the ROS graph's)",
        )
    launcher.signal(signal.SIGINT)
    assert launcher.proc.wait(40) == 0, launcher.log()
