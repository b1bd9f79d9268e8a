"""Transport tier: the gateway and the robots' descriptions — /readyz per robot (a robot lacking a
fitting model is named), `GET /robots`. Real sim_robot nodes describe themselves; pinn is the
stand-in of `test_bus_client` (the far side of the boundary under test)."""

from __future__ import annotations

import threading
from contextlib import ExitStack

import httpx
import pytest
import uvicorn

from services.common import keys
from services.common.bus import open_session
from services.common.messages import ModelInfo, Planar2RSpec
from services.common.runtime import ServiceRuntime
from services.gateway.api import create_app
from services.gateway.config import GatewaySettings
from tests.conftest import free_port, wait_until
from tests.gateway.test_bus_client import StandInPinn, _gateway, _reachable, pinn_session, store  # noqa: F401 (fixtures)
from tests.sim_robot.test_node import node_running

pytestmark = pytest.mark.transport


@pytest.fixture
def robots(client_settings):
    """arm0 (0.5 + 0.4 m) and arm1 (0.3 + 0.25 m) describing themselves, camera off."""
    with ExitStack() as stack:
        stack.enter_context(
            node_running(client_settings, robot_id="arm0", camera_rate_hz=0.0, instance="r0")
        )
        stack.enter_context(
            node_running(
                client_settings,
                robot_id="arm1",
                link_lengths=[0.3, 0.25],
                camera_rate_hz=0.0,
                instance="r1",
            )
        )
        yield


def test_readiness_names_each_robot_that_lacks_a_fitting_model(
    session,
    client_settings,
    pinn_session,  # noqa: F811 - a fixture from test_bus_client
    store,  # noqa: F811 - a fixture from test_bus_client
    robots,
):
    with (
        _gateway(session, store, robots=["arm0"]) as gw,
        StandInPinn(pinn_session) as pinn,
        open_session(client_settings) as others,
    ):
        runtimes = [
            ServiceRuntime(others, name, "x").__enter__()
            for name in keys.SERVICES
            if name != "sim_robot"
        ]
        _reachable(gw)
        wait_until(lambda: set(gw.descriptions()) == {"arm0", "arm1"}, what="both descriptions")
        wait_until(lambda: all(gw.services_alive().values()), what="every service's token")
        # arm1 is not in the gateway's robots, but it describes itself: it needs a model too.
        assert gw.readiness() == ["model: none deployed for robot arm1"]
        pinn.models.deployed["arm1"] = "m0"  # a model for 0.5 + 0.4 m
        (problem,) = gw.readiness()
        assert problem.startswith(
            "model: m0 deployed for robot arm1 does not fit it: link_lengths[0]"
        )
        pinn.models.models.append(
            ModelInfo(model_id="m1", robot=Planar2RSpec(link_lengths=[0.3, 0.25]))
        )
        pinn.models.deployed["arm1"] = "m1"
        assert gw.readiness() == []
        pinn.models.deployed["arm0"] = "m1"
        assert gw.readiness() == [
            (
                "model: m1 deployed for robot arm0 does not fit it: "
                "link_lengths[0]: the model is for [0.3, 0.25] m, robot arm0 has [0.5, 0.4] m"
            )
        ]
        for rt in runtimes:
            rt.__exit__()


def test_get_robots_lists_descriptions_and_models(tmp_path, client_settings, pinn_session, robots):  # noqa: F811 - fixtures from test_bus_client
    settings = GatewaySettings(
        zenoh_mode="client",
        zenoh_connect=client_settings.zenoh_connect,
        http_port=free_port(),
        data_dir=tmp_path / "data",
        robots=["arm0", "arm5"],
    )
    with StandInPinn(pinn_session), open_session(settings) as session:
        app = create_app(settings, session)
        server = uvicorn.Server(
            uvicorn.Config(app, host="127.0.0.1", port=settings.http_port, log_level="warning")
        )
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        try:
            with httpx.Client(
                base_url=f"http://127.0.0.1:{settings.http_port}", timeout=10
            ) as client:

                def listing():
                    try:
                        r = client.get("/robots")
                    except httpx.ConnectError:  # the server thread is not listening yet
                        return False
                    return (
                        r.status_code == 200
                        and len([x for x in r.json()["robots"] if x["description"]]) == 2
                        and r.json()
                    )

                body = wait_until(listing, timeout=15, what="GET /robots with both descriptions")
                # A described robot beyond the gateway's own is served; one nobody describes is not.
                state = client.get("/robots/arm1/state")
                assert state.status_code == 200 and state.json()["link_lengths"] == [0.3, 0.25], (
                    state.text
                )
                assert client.get("/robots/arm9/state").status_code == 404
        finally:
            server.should_exit = True
            thread.join(10)
    by = {r["robot_id"]: r for r in body["robots"]}
    assert list(by) == ["arm0", "arm5", "arm1"]  # the gateway's own first, then the described ones
    assert (
        by["arm0"]["description"]["link_lengths"] == [0.5, 0.4] and by["arm0"]["model_id"] == "m0"
    )
    assert by["arm0"]["model_fits"] is True and by["arm0"]["problem"] is None
    assert (
        by["arm1"]["description"]["link_lengths"] == [0.3, 0.25] and by["arm1"]["model_id"] is None
    )
    assert by["arm1"]["problem"] == "none deployed for robot arm1"
    assert by["arm5"]["description"] is None and by["arm5"]["model_fits"] is None
