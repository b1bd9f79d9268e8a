"""The two-host pattern in containers, for real: deploy/compose.robot-host.yml and
deploy/compose.compute-host.yml started as two compose projects on this engine, as the README's
"Two hosts" says to on two machines (`PINNBOT_HOST_SIDE=<side> deploy/compose.sh up`).

Each project has its own network, so the two sides reach each other only as two hosts would: the
robot side publishes its router on an address of the host (the engine's bridge gateway here, a
LAN address on real hosts), and the compute side's router links to it by the name `robot-host`,
on mutual TLS with the certificates of one `pki --compose` folder.
Then the compute side's gateway sees the robot side's services and the loop reaches objects across
the router link. The teardown removes both projects' containers, networks and volumes.
"""

from __future__ import annotations

import ipaddress
import json
import secrets
import socket
import subprocess
import time

import httpx
import pytest

from tests.compose.test_containers import OUT, Stack, wait_ready

pytestmark = [pytest.mark.compose, pytest.mark.e2e]

LINK_PORT = 7447
"""The router link's port, as zenohd-compute.json5 (`pki --compose`) connects to it."""
REACH_TOLERANCE_M = 0.002


def bridge_host_address() -> str:
    """This host's address on the engine's default bridge: reachable from every project's
    containers, as a robot host's LAN address is from the compute host.

    Read off the bridge's interface (docker0), not the network's IPAM gateway: on an engine's
    first boot (no docker0 yet, no network store) the default bridge's `IPAM.Config` carries the
    subnet and no `Gateway` until the daemon restarts (moby/moby#26799), so a fresh CI machine
    read it empty. The interface has its address from the moment the engine creates it."""
    inspect = subprocess.run(
        ["docker", "network", "inspect", "bridge"],
        capture_output=True,
        text=True,
        timeout=30,
        check=True,
    )
    bridge = json.loads(inspect.stdout)[0]
    interface = (bridge.get("Options") or {}).get("com.docker.network.bridge.name", "docker0")
    shown = subprocess.run(
        ["ip", "-j", "-4", "addr", "show", "dev", interface],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )  # a missing interface is judged below
    candidates = [
        info["local"]
        for link in (json.loads(shown.stdout or "[]") if shown.returncode == 0 else [])
        for info in link.get("addr_info", [])
        if info.get("family") == "inet"
    ]
    candidates += [
        config["Gateway"]
        for config in (bridge.get("IPAM") or {}).get("Config") or []
        if config.get("Gateway")
    ]
    for candidate in candidates:
        address = ipaddress.ip_address(candidate.split("/")[0])
        if address.version == 4 and not address.is_unspecified and not address.is_loopback:
            return str(address)
    pytest.fail(
        f"the engine's default bridge has no IPv4 host address: interface {interface!r} shows none "
        f"({shown.stderr.strip() or 'no inet address'}) and the network's IPAM config names no gateway "
        f"({(bridge.get('IPAM') or {}).get('Config')}); the robot side's router needs one to publish on"
    )


class Side(Stack):
    """One host's compose project (`PINNBOT_HOST_SIDE`), on this engine."""

    def __init__(self, side: str, robot_host_addr: str, token: str) -> None:
        super().__init__(
            f"pbtest-{side}",
            token,
            {"PINNBOT_HOST_SIDE": side, "PINNBOT_ROBOT_HOST_ADDR": robot_host_addr},
        )
        self.side = side

    def services(self) -> set[str]:
        return set(self.compose("ps", "--services", "--status", "running").stdout.split())

    def down(self) -> None:
        logs = self.compose("logs", "--no-color", "--tail", "200", check=False, timeout=60)
        (OUT / f"two-hosts-{self.side}.log").write_text(logs.stdout + logs.stderr)
        self.compose(
            "down", "--volumes", "--remove-orphans", "--timeout", "20", check=False, timeout=120
        )


@pytest.fixture(scope="module")
def two_hosts():
    OUT.mkdir(parents=True, exist_ok=True)
    addr = bridge_host_address()  # never empty: an empty address would bind every interface below
    with (
        socket.socket() as probe
    ):  # the robot side publishes its router here: fail clearly if taken
        try:
            probe.bind((addr, LINK_PORT))
        except OSError as exc:
            pytest.fail(
                f"{addr}:{LINK_PORT} is taken on this host ({exc}): the robot side's router link needs it"
            )
    token = secrets.token_urlsafe(16)
    robot, compute = Side("robot", addr, token), Side("compute", addr, token)
    timings: dict[str, float] = {}
    try:
        robot.run(
            ["deploy/compose.sh", "build"], timeout=900
        )  # the tier's image, from the build cache
        # One `pki --compose` folder for both sides, as the two hosts share one (one CA); the
        # robot router's certificate carries `robot-host`, the name the compute router dials.
        robot.run(["deploy/compose.sh", "pki"], timeout=120)
        started = time.monotonic()
        robot.compose("up", "-d", "--no-build", "--wait", "--wait-timeout", "180", timeout=240)
        compute.compose("up", "-d", "--no-build", "--wait", "--wait-timeout", "240", timeout=300)
        wait_ready(compute.base_url, 180)
        timings["two_hosts_up_to_ready_s"] = time.monotonic() - started
        yield robot, compute, timings
    finally:
        compute.down()
        robot.down()
        (OUT / "two_hosts_timings.json").write_text(json.dumps(timings, indent=2) + "\n")


def test_each_side_runs_only_its_own_services(two_hosts):
    robot, compute, _ = two_hosts
    assert robot.services() == {"zenoh", "sim_robot", "perception"}
    assert compute.services() == {"zenoh", "pinn", "orchestrator", "gateway"}
    # The robot side's router is published on the host address the compute side links to.
    cid = robot.compose("ps", "-q", "zenoh").stdout.strip()
    ports = json.loads(robot.run(["docker", "inspect", cid]).stdout)[0]["NetworkSettings"]["Ports"][
        f"{LINK_PORT}/tcp"
    ]
    assert {(b["HostIp"], b["HostPort"]) for b in ports} >= {
        (robot.env["PINNBOT_ROBOT_HOST_ADDR"], str(LINK_PORT))
    }


def test_the_compute_sides_gateway_sees_the_robot_side_across_the_link(two_hosts):
    _, compute, _ = two_hosts
    ready = compute.get("/readyz").json()
    assert ready["ready"] is True, ready
    assert ready["services"].get("sim_robot") and ready["services"].get("perception"), ready
    robots = compute.get("/robots").json()
    assert "arm0" in json.dumps(robots), (
        robots
    )  # sim_robot's description, from the other project's network


@pytest.mark.parametrize("offset", [(-0.08, 0.05), (0.03, -0.09)])
def test_the_loop_reaches_an_object_across_the_router_link(two_hosts, offset):
    """An object placed in the camera's view (a few cm from the end effector): the images, the
    detections and the joint targets all cross the router link."""
    _, compute, timings = two_hosts
    base, auth = compute.base_url, compute.auth
    ee = compute.get("/robots/arm0/state").json()["end_effector"]
    position = (round(ee[0] + offset[0], 4), round(ee[1] + offset[1], 4))
    placed = httpx.post(
        base + "/robots/arm0/objects", json={"position": list(position)}, headers=auth, timeout=10
    )
    assert placed.status_code in (200, 201), placed.text
    started, error = time.monotonic(), None
    try:
        while time.monotonic() - started < 30:
            state = httpx.get(base + "/robots/arm0/state", timeout=10).json()
            ee = state.get("end_effector") or []
            if len(ee) == 2:
                error = ((ee[0] - position[0]) ** 2 + (ee[1] - position[1]) ** 2) ** 0.5
                if error <= REACH_TOLERANCE_M:
                    timings[f"reach_{offset[0]:+.2f}_{offset[1]:+.2f}_s"] = (
                        time.monotonic() - started
                    )
                    return
            time.sleep(0.2)
        pytest.fail(
            f"object at {position} not reached within 30 s across the link: last error {error} m, "
            f"the loop's outcomes {state.get('outcomes')}, last detection {json.dumps(state.get('last_detection'))[:300]}"
        )
    finally:
        object_id = placed.json().get("object_id")
        if object_id:
            httpx.delete(base + f"/robots/arm0/objects/{object_id}", headers=auth, timeout=10)
