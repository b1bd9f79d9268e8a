"""The stack in containers, for real: `make test-compose` (deploy/engine.sh starts an engine if none).

One compose project of its own (`-p pbtest-<pid>`, free host ports, a random token): the image is
built by `deploy/compose.sh` (offline when no registry answers), the bus's certificates made by
`deploy/compose.sh pki` in out/compose/pki, `up --wait` brings every service to healthy on mutual
TLS, then against the containers: the RPA pipeline with the token, mutating routes without it, the
port bindings, each container's certificate mounts, a plain TCP client refused by the router's
published port while a client with a certificate reads the bus, a killed pinn container brought
back by its restart policy, and the trained model surviving `down` + `up`. The teardown removes the project's containers, network and volume
(the image stays, as the build cache of the next run). Timings go to out/compose/timings.json.
"""

from __future__ import annotations

import json
import os
import secrets
import subprocess
import sys
import time

import httpx
import pytest

from tests.conftest import ROOT, free_port

pytestmark = [pytest.mark.compose, pytest.mark.e2e]

OUT = ROOT / "out" / "compose"
TLS_DIR = OUT / "pki"
"""The tier's own `pki --compose` folder (deploy/compose.sh pki), shared by its projects: one CA."""
CONTAINER_TLS_DIR = "/run/secrets/pinnbot-tls"
SERVICES = ("zenoh", "pinn", "sim_robot", "perception", "orchestrator", "gateway")
PLACEMENTS = 3
EPOCHS = 300


class Stack:
    """One compose project: `extra_env` picks what deploy/compose.sh puts in it (a host side)."""

    def __init__(
        self,
        project: str = "pbtest",
        token: str | None = None,
        extra_env: dict[str, str] | None = None,
    ) -> None:
        self.project = f"{project}-{os.getpid()}"
        self.token = token or secrets.token_urlsafe(16)
        self.gateway_port, self.router_port, self.rest_port = free_port(), free_port(), free_port()
        self.env = {
            **os.environ,
            "COMPOSE_PROJECT_NAME": self.project,
            "PINNBOT_API_TOKEN": self.token,
            "PINNBOT_HOST_GATEWAY_PORT": str(self.gateway_port),
            "PINNBOT_HOST_ROUTER_PORT": str(self.router_port),
            "PINNBOT_HOST_REST_PORT": str(self.rest_port),
            "BUILD_LOG": str(OUT / "build.log"),
            "PINNBOT_TLS_DIR": str(TLS_DIR),
            **(extra_env or {}),
        }
        self.base_url = f"http://127.0.0.1:{self.gateway_port}"
        self.files = self.run(["deploy/compose.sh", "files"]).stdout.split()
        self.timings: dict[str, float] = {}
        self.shared: dict[str, object] = {}

    def run(
        self, args: list[str], timeout: float = 600, check: bool = True
    ) -> subprocess.CompletedProcess:
        done = subprocess.run(
            args,
            cwd=ROOT,
            env=self.env,
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )
        if check and done.returncode != 0:
            raise AssertionError(
                f"{args} exited {done.returncode}:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
            )
        return done

    def compose(
        self, *args: str, timeout: float = 600, check: bool = True
    ) -> subprocess.CompletedProcess:
        return self.run(["docker", "compose", *self.files, *args], timeout=timeout, check=check)

    def container(self, service: str) -> dict:
        cid = self.compose("ps", "-a", "-q", service).stdout.strip()
        assert cid, f"no container for {service}"
        return json.loads(self.run(["docker", "inspect", cid]).stdout)[0]

    def up_until_ready(self) -> float:
        """`up -d --wait`, then seconds from `up` until /readyz answers 200 (a first start includes
        pinn's training of the bootstrap model, which takes minutes on a box as busy as CI's)."""
        started = time.monotonic()
        self.compose("up", "-d", "--no-build", "--wait", "--wait-timeout", "240", timeout=300)
        wait_ready(self.base_url, 240)
        return time.monotonic() - started

    def get(self, path: str, **kw) -> httpx.Response:
        return httpx.get(self.base_url + path, timeout=10, **kw)

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}


def wait_ready(base_url: str, timeout_s: float) -> None:
    deadline, last = time.monotonic() + timeout_s, None
    while time.monotonic() < deadline:
        try:
            last = httpx.get(base_url + "/readyz", timeout=3)
            if last.status_code == 200:
                return
        except httpx.HTTPError as exc:
            last = exc
        time.sleep(0.5)
    raise AssertionError(f"/readyz not 200 within {timeout_s} s: {getattr(last, 'text', last)}")


@pytest.fixture(scope="module")
def stack():
    OUT.mkdir(parents=True, exist_ok=True)
    s = Stack()
    try:
        started = time.monotonic()
        s.run(["deploy/compose.sh", "build"], timeout=900)
        s.timings["build_s"] = time.monotonic() - started
        s.run(["deploy/compose.sh", "pki"], timeout=120)
        s.timings["up_to_ready_s"] = s.up_until_ready()
        yield s
    finally:
        logs = s.compose("logs", "--no-color", "--tail", "200", check=False, timeout=60)
        (OUT / "stack.log").write_text(logs.stdout + logs.stderr)
        s.compose(
            "down", "--volumes", "--remove-orphans", "--timeout", "20", check=False, timeout=120
        )
        (OUT / "timings.json").write_text(json.dumps(s.timings, indent=2) + "\n")
        print(
            f"\ncompose tier timings: {json.dumps({k: round(v, 2) for k, v in s.timings.items()})}"
        )


# ---------------------------------------------------------------- in order: one stack for all


def test_every_service_is_healthy_and_runs_from_the_one_image(stack):
    images = set()
    for service in SERVICES:
        info = stack.container(service)
        assert info["State"]["Status"] == "running", (service, info["State"])
        assert info["State"]["Health"]["Status"] == "healthy", (
            service,
            info["State"]["Health"]["Log"][-1:],
        )
        images.add(info["Image"])
    expected = json.loads(stack.run(["docker", "image", "inspect", "pinnbot:latest"]).stdout)[0][
        "Id"
    ]
    offline = "docker-compose.offline.yml" in stack.files
    project_images = {stack.container(s)["Image"] for s in SERVICES if offline or s != "zenoh"}
    assert project_images == {expected}, "every project service runs the pinnbot:latest image"
    # The target is 60 s; recorded (timings.json), not asserted: it moves with the box's load.
    assert stack.timings["up_to_ready_s"] <= 480, stack.timings


def test_the_pipeline_passes_against_the_containers(stack, tmp_path):
    variables = [
        f"BASE_URL:{stack.base_url}",
        f"API_TOKEN:{stack.token}",
        f"EPOCHS:{EPOCHS}",
        f"PLACEMENTS:{PLACEMENTS}",
        "X_MIN:0.3",
        "X_MAX:0.5",
        "REACH_TIMEOUT:20 s",
        "READY_TIMEOUT:60 s",
        "TRAIN_TIMEOUT:120 s",
        f"DEMO_DIR:{tmp_path / 'demo'}",
        f"SUMMARY_PATH:{tmp_path / 'demo' / 'summary.json'}",
    ]
    args = [
        sys.executable,
        "-m",
        "robot",
        "--rpa",
        "--outputdir",
        str(OUT / "rpa"),
        "--console",
        "dotted",
    ]
    for variable in variables:
        args += ["--variable", variable]
    started = time.monotonic()
    done = stack.run([*args, "rpa/pipeline.robot"], timeout=400, check=False)
    stack.timings["pipeline_s"] = time.monotonic() - started
    assert done.returncode == 0, f"{done.stdout[-4000:]}\n{done.stderr[-2000:]}"
    summary = json.loads((tmp_path / "demo" / "summary.json").read_text())
    assert summary["job_status"] == "succeeded" and summary["reached"] >= PLACEMENTS
    assert summary["deployed_model"] == summary["model_id"]
    stack.shared["model_id"] = summary["model_id"]
    stages = stack.get("/robots/arm0/latency").json()["stages"]
    # Every stage's numbers beside the timings: where the containers add time to the loop.
    (OUT / "latency.json").write_text(json.dumps(stages, indent=2) + "\n")
    latency = stages["end_to_end"]
    assert latency["count"] > 0
    stack.timings["end_to_end_p50_ms"] = latency["p50"]
    stack.timings["end_to_end_p99_ms"] = latency["p99"]


def test_a_locator_job_trains_in_the_pinn_container_and_perception_reads_it_from_the_volume(stack):
    """`POST /train` with `locator` in the containers: pinn's worker renders, trains, exports (onnx
    is in the image) and stores on the data volume; perception's container, which mounts the
    volume read only, finds it current and checks both files' sha256 on load."""
    body = {
        "locator": {
            "kind": "cnn",
            "scenario": "objects",
            "n_images": 200,
            "seconds": 8,
            "n_calibration": 30,
            "n_check": 40,
        }
    }
    created = httpx.post(stack.base_url + "/train", json=body, headers=stack.auth, timeout=30)
    assert created.status_code == 202, created.text
    job, started = created.json(), time.monotonic()
    while (
        job["status"] not in ("succeeded", "failed", "cancelled")
        and time.monotonic() - started < 300
    ):
        time.sleep(1.0)
        job = stack.get(f"/train/{job['job_id']}").json()
    assert job["status"] == "succeeded", job
    stack.timings["locator_job_s"] = time.monotonic() - started
    script = (
        "from pathlib import Path; from services.perception import store; from services.perception.config import PerceptionSettings; "
        "root = Path(PerceptionSettings().data_dir) / 'locators'; meta, _, _ = store.verified(root); print(store.current(root))"
    )
    cid = stack.container("perception")["Id"]
    seen = (
        stack.run(["docker", "exec", cid, "python", "-c", script]).stdout.strip().splitlines()[-1]
    )
    assert seen == job["model_id"]


@pytest.mark.parametrize(
    ("method", "path", "body"),
    [
        ("POST", "/train", {"epochs": 5}),
        ("POST", "/models/any/deploy?robot_id=arm0", None),
        ("POST", "/robots/arm0/objects", {"position": [0.4, 0.4]}),
        ("DELETE", "/robots/arm0/objects/any", None),
        ("DELETE", "/train/any", None),
    ],
)
def test_mutating_routes_without_the_token_get_401(stack, method, path, body):
    r = httpx.request(method, stack.base_url + path, json=body, timeout=10)
    assert r.status_code == 401, (method, path, r.status_code, r.text)
    wrong = httpx.request(
        method,
        stack.base_url + path,
        json=body,
        timeout=10,
        headers={"Authorization": "Bearer not-the-token"},
    )
    assert wrong.status_code == 401, (method, path, wrong.status_code)


def test_only_the_gateway_and_the_router_are_published_and_on_loopback_only(stack):
    published = {}
    for service in SERVICES:
        ports = stack.container(service)["NetworkSettings"]["Ports"] or {}
        bindings = [b for spec in ports.values() if spec for b in spec]
        if bindings:
            published[service] = bindings
        for binding in bindings:
            assert binding["HostIp"] == "127.0.0.1", (service, binding)
    assert set(published) == {"gateway", "zenoh"}, published
    assert {b["HostPort"] for b in published["gateway"]} == {str(stack.gateway_port)}
    assert str(stack.router_port) in {b["HostPort"] for b in published["zenoh"]}


def test_the_bus_is_mutual_tls_with_each_containers_own_identity_mounted_read_only(stack):
    """Each container holds ca.pem, its own identity's pair and (the liveliness checks) the
    observer's, read only; never another service's key nor the CA's; none is in the image."""
    offline = "docker-compose.offline.yml" in stack.files
    for service in SERVICES:
        info = stack.container(service)
        mounts = {
            m["Destination"]: m
            for m in info["Mounts"]
            if m["Destination"].startswith(CONTAINER_TLS_DIR)
        }
        identity = "router" if service == "zenoh" else service
        expected = {"ca.pem", f"{identity}.pem", f"{identity}.key"}
        if service not in ("zenoh", "gateway"):
            expected |= {"observer.pem", "observer.key"}
        assert {d.rsplit("/", 1)[1] for d in mounts} == expected, (service, sorted(mounts))
        assert all(not m["RW"] for m in mounts.values()), service
        env = dict(e.split("=", 1) for e in info["Config"]["Env"])
        if service != "zenoh" or offline:
            assert env["PINNBOT_ZENOH_TLS_DIR"] == CONTAINER_TLS_DIR, service
            assert "PINNBOT_ZENOH_INSECURE" not in env, service
        if service != "zenoh":
            assert env["PINNBOT_ZENOH_CONNECT"] == "tls/zenoh:7447"
            assert env["PINNBOT_ZENOH_LISTEN"] == f"tls/{service}:0"
    # The key the container presents: readable by its user (uid 1000), by nobody else.
    cid = stack.container("pinn")["Id"]
    script = (
        f"id -u; stat -c '%u %a' {CONTAINER_TLS_DIR}/pinn.key; "
        "find / -xdev \\( -name ca.key -o -name '*.key' -path '*pki*' \\) 2>/dev/null | head -1"
    )
    seen = stack.run(["docker", "exec", cid, "sh", "-c", script]).stdout.split("\n")
    assert seen[0] == "1000" and seen[1] == "1000 600", seen
    assert not seen[2].strip(), f"a key in the image: {seen[2]}"


def test_a_plain_tcp_client_from_the_host_is_refused_while_a_certified_one_reads_the_bus(stack):
    """The router's published port (127.0.0.1 on the host) speaks mutual TLS only: a plain TCP
    Zenoh session does not open and raw bytes get no Zenoh answer; a session with the observer's
    certificate of the tier's CA sees every service's liveliness token."""
    import socket

    import zenoh

    from services.common import bus, keys
    from services.common.settings import ServiceSettings

    plain = zenoh.Config()
    for key, value in (
        ("mode", '"client"'),
        ("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{stack.router_port}"])),
        ("connect/timeout_ms", "3000"),
        ("connect/exit_on_failure", "true"),
        ("scouting/multicast/enabled", "false"),
    ):
        plain.insert_json5(key, value)
    with pytest.raises(zenoh.ZError):
        zenoh.open(plain).close()
    # Below Zenoh: the listener answers a plain byte stream with a TLS alert (or nothing) and
    # closes; a Zenoh InitAck would start with its frame length, then 0x01 / 0x21.
    with socket.create_connection(("127.0.0.1", stack.router_port), timeout=5) as raw:
        raw.sendall(b"\x10\x00\x01\x00" + b"\x00" * 16)
        answer = b""
        try:
            while chunk := raw.recv(4096):
                answer += chunk
        except (TimeoutError, ConnectionResetError):
            pass
    assert not answer or answer[0] == 0x15, f"the router answered plain TCP: {answer[:32]!r}"
    certified = ServiceSettings(
        zenoh_mode="client",
        zenoh_connect=[f"tls/127.0.0.1:{stack.router_port}"],
        zenoh_tls_dir=TLS_DIR,
        zenoh_tls_identity="observer",
    )
    session = bus.open_session(certified)
    try:
        deadline, alive = time.monotonic() + 15, set()
        while time.monotonic() < deadline:
            alive = {
                str(r.ok.key_expr).split("/")[2]
                for r in session.liveliness().get(keys.alive(), timeout=3.0)
                if r.ok is not None
            }
            if alive >= {"pinn", "sim_robot", "perception", "orchestrator", "gateway"}:
                break
            time.sleep(0.5)
        assert alive >= {"pinn", "sim_robot", "perception", "orchestrator", "gateway"}, alive
    finally:
        session.close()
    assert stack.get("/readyz").status_code == 200  # the stack went on meanwhile


def test_a_crashed_pinn_container_is_restarted_and_ready_within_30_s(stack):
    """SIGKILL to every process of the container but its init, as a crash or the OOM killer does.

    Not `docker kill`: the engine counts that as a manual stop, after which no restart policy
    applies (Debian's Docker 20.10 here, with `always` and `on-failure` alike)."""
    before = stack.container("pinn")
    killed = time.monotonic()
    stack.run(["docker", "exec", before["Id"], "sh", "-c", "kill -KILL -1"], check=False)
    deadline = killed + 30
    while time.monotonic() < deadline:
        now = stack.container("pinn")
        if now["RestartCount"] > before["RestartCount"] and now["State"]["Running"]:
            break
        time.sleep(0.5)
    else:
        pytest.fail(f"pinn not restarted within 30 s: {stack.container('pinn')['State']}")
    assert now["State"]["Pid"] != before["State"]["Pid"]
    wait_ready(stack.base_url, deadline - time.monotonic())
    stack.timings["crash_to_ready_s"] = time.monotonic() - killed
    r = httpx.post(
        stack.base_url + "/infer", json={"target": [0.4, 0.35]}, headers=stack.auth, timeout=10
    )
    assert r.status_code == 200, r.text


def test_the_trained_model_survives_down_and_up(stack):
    model_id = stack.shared.get("model_id")
    assert model_id, "the pipeline test did not record its model"
    stack.compose("down", "--timeout", "20", timeout=120)
    assert not stack.compose("ps", "-q").stdout.strip()
    stack.timings["restart_up_to_ready_s"] = stack.up_until_ready()
    models = stack.get("/models").json()
    assert model_id in {m["model_id"] for m in models["models"]}, models
    assert models["deployed"].get("arm0") == model_id, models["deployed"]
