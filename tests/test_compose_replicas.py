"""deploy/compose.pinn-replicas.example.yml, the documented pattern for a second pinn replica: it
parses, its env names set the settings they are meant to (a replica of its own instance on the
same data volume; the gateway expecting two), and `docker compose config` merges it with the base
file where the Compose plugin is installed (the container tier)."""

from __future__ import annotations

import pytest
import yaml

from services.gateway.config import GatewaySettings
from services.pinn.config import PinnSettings
from tests.conftest import ROOT
from tests.test_compose_robots import _compose_plugin, _load, merged_services

EXAMPLE = ROOT / "deploy" / "compose.pinn-replicas.example.yml"


@pytest.fixture
def example() -> dict:
    return yaml.safe_load(EXAMPLE.read_text())


def test_the_replica_has_an_instance_of_its_own_and_the_gateway_expects_two(example, monkeypatch):
    services = example["services"]
    assert services["pinn_1"]["extends"]["service"] == "pinn"
    replica = _load(PinnSettings, services["pinn_1"]["environment"], monkeypatch)
    assert replica.instance == "1"
    # It listens on its own service name, which pinn's certificate carries (`pki --compose`).
    from services.stack.pki import COMPOSE_NAMES

    assert replica.zenoh_listen == ["tls/pinn_1:0"] and "pinn_1" in COMPOSE_NAMES["pinn"]
    assert "keys.alive('pinn', '1')" in " ".join(services["pinn_1"]["healthcheck"]["test"])
    assert (
        _load(GatewaySettings, services["gateway"]["environment"], monkeypatch).pinn_replicas == 2
    )


@pytest.mark.skipif(
    not _compose_plugin(), reason="no docker compose plugin (the container tier installs it)"
)
def test_docker_compose_merges_it_with_the_base_file():
    merged = merged_services(EXAMPLE)
    assert merged["pinn_1"]["command"] == ["python", "-m", "services.pinn"]
    assert merged["pinn_1"]["environment"]["PINNBOT_INSTANCE"] == "1"
    assert (
        merged["pinn_1"]["environment"]["PINNBOT_DATA_DIR"]
        == merged["pinn"]["environment"]["PINNBOT_DATA_DIR"]
    )
    assert [v["target"] for v in merged["pinn_1"]["volumes"]] == [
        v["target"] for v in merged["pinn"]["volumes"]
    ]
    assert merged["gateway"]["environment"]["PINNBOT_GATEWAY_PINN_REPLICAS"] == "2"
    assert merged["pinn_1"]["secrets"] == merged["pinn"]["secrets"]
