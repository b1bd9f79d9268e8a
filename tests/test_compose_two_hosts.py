"""deploy/compose.robot-host.yml and deploy/compose.compute-host.yml, the two-host pattern over
docker-compose.yml: each side starts its half of the services, its router on mutual TLS from the
configuration `pki --compose` writes (the compute side's linked to tls/robot-host:7447), the robot
router published on the address the compute host reaches, the compute router finding it by name,
which the router's certificate carries. deploy/zenoh/<side>-host.json5 stay the bare hosts'
(`python -m services.stack --router-only --config`, bench.two_hosts). Checked without a Docker
engine (and with `docker compose config` where the Compose plugin is installed)."""

from __future__ import annotations

import json
import os
import subprocess

import pytest
import yaml

from tests.conftest import ROOT
from tests.test_compose import _ComposeLoader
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
    # The router: the base file's (zenohd.json5, mutual TLS); the compute side's links on.
    target = BASE["zenoh"]["configs"][0]["target"]
    assert BASE["zenoh"]["command"][:2] == ["-c", target]
    if side == "compute":
        assert services["zenoh"]["configs"] == [{"source": "zenohd_compute", "target": target}]
        file = yaml.safe_load((DEPLOY / "compose.compute-host.yml").read_text())["configs"]
        assert (
            file["zenohd_compute"]["file"] == "${PINNBOT_TLS_DIR:-./out/pki}/zenohd-compute.json5"
        )
    else:
        assert "configs" not in services["zenoh"] and "command" not in services["zenoh"]


def test_the_compute_routers_certificate_names_are_what_the_other_side_dials():
    from services.stack.pki import COMPOSE_NAMES, router_configs

    compute = router_configs()["zenohd-compute.json5"]
    dialled = [e.split("/", 1)[1].rsplit(":", 1)[0] for e in compute["connect"]["endpoints"]]
    assert dialled == ["robot-host"] and "robot-host" in COMPOSE_NAMES["router"]
    assert _side("compute")["zenoh"]["extra_hosts"][0].startswith("robot-host:")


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
    config = "zenohd-compute.json5" if side == "compute" else "zenohd.json5"
    assert [c["target"] for c in zenoh["configs"]] == ["/etc/zenoh/pinnbot.json5"]
    source = json.loads(result.stdout)["configs"][zenoh["configs"][0]["source"]]
    assert source["file"] == str(ROOT / "out" / "pki" / config)
    assert {s["target"] for s in zenoh["secrets"]} == {
        f"/run/secrets/pinnbot-tls/{f}" for f in ("ca.pem", "router.pem", "router.key")
    }
    if side == "robot":
        assert {(p["host_ip"], p["target"]) for p in zenoh["ports"]} >= {
            ("127.0.0.1", 7447),
            ("192.0.2.10", 7447),
        }
    else:
        assert zenoh["extra_hosts"] == ["robot-host=192.0.2.10"]
        assert merged["gateway"]["environment"]["PINNBOT_ZENOH_CONNECT"] == "tls/zenoh:7447"


@pytest.mark.parametrize("side", SIDES)
def test_compose_sh_adds_the_sides_file_last(side):
    env = {**os.environ, "PINNBOT_HOST_SIDE": side}
    env.pop("PINNBOT_BUS_PLAIN_TCP", None)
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
    assert (
        args[:2] == ["-f", "docker-compose.yml"] and args[-1] == f"deploy/compose.{side}-host.yml"
    )
    # The offline router (if any) loads the mounted configuration, whichever side's it is.
    if "docker-compose.offline.yml" in args:
        offline = yaml.load(
            (ROOT / "docker-compose.offline.yml").read_text(), Loader=_ComposeLoader
        )
        command = offline["services"]["zenoh"]["command"]
        assert command[command.index("--config") + 1] == BASE["zenoh"]["configs"][0]["target"]


def test_the_plain_tcp_opt_out_is_refused_across_two_hosts():
    env = {**os.environ, "PINNBOT_HOST_SIDE": "robot", "PINNBOT_BUS_PLAIN_TCP": "1"}
    done = subprocess.run(
        ["deploy/compose.sh", "files"], cwd=ROOT, env=env, capture_output=True, text=True,
        timeout=60, check=False,
    )  # fmt: skip
    assert done.returncode == 2 and "PINNBOT_BUS_PLAIN_TCP" in done.stderr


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
