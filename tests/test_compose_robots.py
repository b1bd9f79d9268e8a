"""deploy/compose.robots.example.yml, the documented pattern for a second robot in compose: it
parses, its env names set the settings they are meant to, and the loop and the gateway serve
every robot the file adds. Checked without a Docker engine (and with `docker compose config`
where the CLI is installed)."""

from __future__ import annotations

import os
import shutil
import subprocess

import pytest
import yaml

from services.common.settings import ServiceSettings
from services.gateway.config import GatewaySettings
from services.orchestrator.config import OrchestratorSettings
from services.perception.config import PerceptionSettings
from services.sim_robot.config import SimRobotSettings
from tests.conftest import ROOT

EXAMPLE = ROOT / "deploy" / "compose.robots.example.yml"


@pytest.fixture
def example() -> dict:
    return yaml.safe_load(EXAMPLE.read_text())


def _load(cls: type[ServiceSettings], env: dict, monkeypatch) -> ServiceSettings:
    for key in [k for k in os.environ if k.startswith("PINNBOT_")]:
        monkeypatch.delenv(key)
    for key, value in env.items():
        monkeypatch.setenv(key, str(value))
    return cls()


def test_the_second_robot_gets_its_own_sim_and_perception(example, monkeypatch):
    services = example["services"]
    sim = _load(SimRobotSettings, services["sim_robot_arm1"]["environment"], monkeypatch)
    assert (sim.robot_id, sim.instance, sim.arm, sim.link_lengths) == (
        "arm1",
        "arm1",
        "planar2r",
        [0.3, 0.25],
    )
    perception = _load(PerceptionSettings, services["perception_arm1"]["environment"], monkeypatch)
    assert (perception.robot_id, perception.instance) == ("arm1", "arm1")
    assert services["sim_robot_arm1"]["extends"]["service"] == "sim_robot"
    assert "'sim_robot', 'arm1'" in " ".join(services["sim_robot_arm1"]["healthcheck"]["test"])


def test_each_added_peer_listens_on_its_service_name_which_its_certificate_carries(example):
    """Mutual TLS: the others dial a peer by the name it listens on and check it against its
    certificate, which `pki --compose` makes with these names (the identity is the kind)."""
    from services.stack.pki import COMPOSE_NAMES

    for name, identity in (("sim_robot_arm1", "sim_robot"), ("perception_arm1", "perception")):
        service = example["services"][name]
        assert service["environment"]["PINNBOT_ZENOH_LISTEN"] == f"tls/{name}:0"
        assert name in COMPOSE_NAMES[identity]
        assert "zenoh_tls_identity='observer'" in " ".join(service["healthcheck"]["test"])


def test_the_loop_and_the_gateway_serve_both_robots(example, monkeypatch):
    services = example["services"]
    assert _load(
        OrchestratorSettings, services["orchestrator"]["environment"], monkeypatch
    ).robots == ["arm0", "arm1"]
    assert _load(GatewaySettings, services["gateway"]["environment"], monkeypatch).robots == [
        "arm0",
        "arm1",
    ]


def _compose_plugin() -> bool:
    # a docker CLI without the Compose v2 plugin answers `docker compose -f` with "unknown
    # shorthand flag", not "not a docker command": ask the plugin for its version instead
    if shutil.which("docker") is None:
        return False
    return (
        subprocess.run(
            ["docker", "compose", "version"], capture_output=True, timeout=30, check=False
        ).returncode
        == 0
    )


def merged_services(override) -> dict:
    """`docker compose config` of docker-compose.yml with `override` on top: service → its config."""
    import json

    env = {**os.environ, "PINNBOT_API_TOKEN": "test-token-not-a-secret"}
    result = subprocess.run(
        [
            "docker",
            "compose",
            "-f",
            "docker-compose.yml",
            "-f",
            str(override),
            "config",
            "--format",
            "json",
        ],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)["services"]


@pytest.mark.skipif(
    not _compose_plugin(), reason="no docker compose plugin (the container tier installs it)"
)
def test_docker_compose_merges_it_with_the_base_file():
    merged = merged_services(EXAMPLE)
    assert merged["sim_robot_arm1"]["command"] == ["python", "-m", "services.sim_robot"]
    assert merged["sim_robot_arm1"]["environment"]["PINNBOT_ZENOH_CONNECT"] == "tls/zenoh:7447"
    # extends brings the base service's certificates: the kind's identity, the observer's.
    assert {s["source"] for s in merged["sim_robot_arm1"]["secrets"]} == {
        s["source"] for s in merged["sim_robot"]["secrets"]
    }
    assert merged["gateway"]["environment"]["PINNBOT_GATEWAY_ROBOTS"] == "arm0,arm1"
