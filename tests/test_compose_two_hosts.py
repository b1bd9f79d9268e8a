"""deploy/compose.robot-host.yml and deploy/compose.compute-host.yml, the two-host pattern over
docker-compose.yml: each side starts its half of the services, its router from its
deploy/zenoh configuration (which Zenoh loads), the robot router published on the address the
compute host reaches, the compute router linked to it by name. Checked without a Docker engine
(and with `docker compose config` where the Compose plugin is installed)."""

from __future__ import annotations

import json
import os
import subprocess

import pytest
import yaml

from tests.conftest import ROOT
from tests.test_compose_robots import _compose_plugin

DEPLOY = ROOT / "deploy"
SIDES = {
    "robot": {"zenoh", "sim_robot", "perception"},
    "compute": {"zenoh", "pinn", "orchestrator", "gateway"},
}
BASE = yaml.safe_load((ROOT / "docker-compose.yml").read_text())["services"]


def _side(side: str) -> dict:
    return yaml.safe_load((DEPLOY / f"compose.{side}-host.yml").read_text())["services"]


@pytest.mark.parametrize("side", SIDES)
def test_each_side_leaves_the_other_sides_services_to_a_profile(side):
    services = _side(side)
    other = set(BASE) - SIDES[side]
    assert {name for name, s in services.items() if s.get("profiles")} == other
    config = services["zenoh"]["volumes"][0].split(":")
    assert config[0] == f"./deploy/zenoh/{side}-host.json5" and (ROOT / config[0]).exists()
    assert services["zenoh"]["command"][:2] == ["-c", config[1]]


@pytest.mark.parametrize("side", SIDES)
def test_the_router_configs_load_in_zenoh_as_routers_without_multicast(side):
    import zenoh

    conf = zenoh.Config.from_file(str(DEPLOY / "zenoh" / f"{side}-host.json5"))
    assert json.loads(conf.get_json("mode")) == "router"
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/0.0.0.0:7447"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    connect = json.loads(conf.get_json("connect/endpoints"))
    assert connect == ([] if side == "robot" else ["tcp/robot-host:7447"])


def test_the_robot_router_is_published_on_the_given_address_and_the_compute_router_finds_it_by_name():
    robot, compute = _side("robot"), _side("compute")
    assert robot["zenoh"]["ports"] == [
        "${PINNBOT_ROBOT_HOST_ADDR:?set PINNBOT_ROBOT_HOST_ADDR, the address the compute host connects to}:7447:7447"
    ]
    assert compute["zenoh"]["extra_hosts"][0].startswith("robot-host:${PINNBOT_ROBOT_HOST_ADDR:?")
    # The gateway no longer waits for the robot side's containers, which are not on its host.
    deps = compute["gateway"]["depends_on"]
    assert all(deps[name]["required"] is False for name in ("sim_robot", "perception"))


@pytest.mark.skipif(
    not _compose_plugin(), reason="no docker compose plugin (the container tier installs it)"
)
@pytest.mark.parametrize("side", SIDES)
def test_docker_compose_merges_each_side_with_the_base_file(side):
    env = {
        **os.environ,
        "PINNBOT_API_TOKEN": "test-token-not-a-secret",
        "PINNBOT_ROBOT_HOST_ADDR": "192.0.2.10",
    }
    result = subprocess.run(
        [
            "docker",
            "compose",
            "-f",
            "docker-compose.yml",
            "-f",
            str(DEPLOY / f"compose.{side}-host.yml"),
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
    merged = json.loads(result.stdout)["services"]
    assert set(merged) == SIDES[side]
    zenoh = merged["zenoh"]
    assert zenoh["volumes"][0]["source"] == str(DEPLOY / "zenoh" / f"{side}-host.json5")
    if side == "robot":
        assert {(p["host_ip"], p["target"]) for p in zenoh["ports"]} >= {
            ("127.0.0.1", 7447),
            ("192.0.2.10", 7447),
        }
    else:
        assert zenoh["extra_hosts"] == ["robot-host=192.0.2.10"]
        assert merged["gateway"]["environment"]["PINNBOT_ZENOH_CONNECT"] == "tcp/zenoh:7447"


@pytest.mark.parametrize("side", SIDES)
def test_compose_sh_adds_the_sides_file_and_without_a_registry_the_router_that_loads_its_config(
    side,
):
    env = {**os.environ, "PINNBOT_HOST_SIDE": side}
    files = subprocess.run(
        ["deploy/compose.sh", "files"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert files.returncode == 0, files.stderr
    args = files.stdout.split()
    assert args[:2] == ["-f", "docker-compose.yml"] and f"deploy/compose.{side}-host.yml" in args
    if "docker-compose.offline.yml" in args:
        # After the offline override and the side's file: its router command is the last word.
        assert args[-1] == "deploy/compose.host-router.offline.yml"
        assert args.index("docker-compose.offline.yml") < args.index(
            f"deploy/compose.{side}-host.yml"
        )
        router = yaml.safe_load((DEPLOY / "compose.host-router.offline.yml").read_text())[
            "services"
        ]["zenoh"]
        assert router["command"][-2:] == [
            "--config",
            _side(side)["zenoh"]["volumes"][0].split(":")[1],
        ]


def test_compose_sh_refuses_an_unknown_side_naming_the_variable():
    env = {**os.environ, "PINNBOT_HOST_SIDE": "both"}
    done = subprocess.run(
        ["deploy/compose.sh", "files"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 2
    assert "PINNBOT_HOST_SIDE" in done.stderr and "both" in done.stderr
