"""End to end: the HTTP gateway, its own process on a real uvicorn server, with the real router,
pinn, sim_robot, perception and orchestrator behind it (one embedded stack for the module).

The gateway's contract (statuses, headers, bodies, the event stream's format) is checked on raw
HTTP (`api`); what a test only sets up or waits for goes through the Python client (`client`).

The fault tests (restarts of the gateway, pinn and the orchestrator, a service gone for /readyz)
come last, in file order, so that the others see a quiet stack.
"""

from __future__ import annotations

import http.client
import json
import math
import signal
import threading
import time
from contextlib import contextmanager

import httpx
import pytest
import uvicorn
from pinnbot_client import Client, Job
from prometheus_client.parser import text_string_to_metric_families

from services.common.bus import open_session
from services.gateway.api import begin_shutdown, create_app
from services.gateway.config import GatewaySettings
from tests.bus_helpers import fault_stack
from tests.conftest import free_port, wait_until

pytestmark = pytest.mark.e2e

STACK_ENV = {
    # A quick first-start model; the gateway polls pinn about unfinished jobs twice a second.
    "PINNBOT_PINN_BOOTSTRAP_EPOCHS": "5",
    "PINNBOT_PINN_BOOTSTRAP_N_TRAIN": "100",
    # Not niced: on a busy 2-core machine a niced worker starves and the stack's first model takes minutes.
    "PINNBOT_PINN_TRAIN_NICE": "0",
    "PINNBOT_GATEWAY_JOB_POLL_S": "0.5",
    # Longer than a restart of pinn takes, so that the restart test sees pinn's own answer.
    "PINNBOT_GATEWAY_JOB_GRACE_S": "30",
    "PINNBOT_GATEWAY_READY_DEBOUNCE_S": "1",
}
TINY_JOB = {
    "dataset": {"kind": "line", "n_train": 30, "n_eval": 40, "n_collocation": 64},
    "epochs": 40,
    "hidden": 16,
    "layers": 2,
}
LONG_JOB = {
    "dataset": {"kind": "line", "n_train": 30, "n_eval": 40, "n_collocation": 64},
    "epochs": 100_000,
}


def module_stack(tmp_path_factory, name: str, env: dict[str, str]):
    """An embedded stack on free ports with a fresh data dir, seeded from (or seeding) the session's
    registry of pinn's default model (`tests.bus_helpers.fault_stack`), given a slow first start."""
    return fault_stack(tmp_path_factory, name, env, ready_timeout=240)


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    with module_stack(tmp_path_factory, "api_stack", STACK_ENV) as st:
        yield st


@pytest.fixture(scope="module")
def api(stack):
    with httpx.Client(base_url=stack.base_url, timeout=30) as client:
        wait_until(
            lambda: _status(client, "/readyz") == 200, timeout=60, interval=0.2, what="/readyz 200"
        )
        yield client


@pytest.fixture(scope="module")
def client(stack, api):
    """The Python client on the same gateway (ready: `api` waited for it)."""
    with Client(stack.base_url, timeout=30) as c:
        yield c


def _status(client: httpx.Client, path: str) -> int:
    try:
        return client.get(path).status_code
    except httpx.HTTPError:
        return 0


def _wait_job(client: Client, job_id: str, done, timeout: float = 60, what: str = "job state"):
    return wait_until(
        lambda: (j := client.job(job_id)) and done(j) and j,
        timeout=timeout,
        interval=0.1,
        what=what,
    )


def _terminal(job: Job) -> bool:
    return job.done


@pytest.fixture(scope="module")
def trained(api):
    """A small job trained to the end, not deployed: (its final record, the SSE stream's events)."""
    created = api.post("/train", json=TINY_JOB)
    assert created.status_code == 202, created.text
    job_id = created.json()["job_id"]
    assert created.headers["location"] == f"/train/{job_id}"
    events = []
    with api.stream("GET", f"/train/{job_id}/events", timeout=120) as stream:
        assert stream.headers["content-type"].startswith("text/event-stream")
        event = {}
        for line in stream.iter_lines():
            if line.startswith("id: "):
                event["id"] = int(line[4:])
            elif line.startswith("event: "):
                event["event"] = line[7:]
            elif line.startswith("data: "):
                event["data"] = json.loads(line[6:])
            elif not line and event:
                events.append(event)
                event = {}
    job = api.get(f"/train/{job_id}").json()
    return job, events


# ---------------------------------------------------------------- health, docs


def test_health_ready_and_docs(api):
    assert api.get("/healthz").json() == {"status": "ok"}
    ready = api.get("/readyz")
    assert ready.status_code == 200 and ready.json()["missing"] == []
    assert api.get("/docs").status_code == 200
    paths = api.get("/openapi.json").json()["paths"]
    for path in (
        "/train",
        "/train/{job_id}",
        "/train/{job_id}/events",
        "/infer",
        "/models",
        "/models/{model_id}/deploy",
        "/robots/{robot_id}/state",
        "/robots/{robot_id}/objects",
        "/robots/{robot_id}/objects/{object_id}",
        "/robots/{robot_id}/obstacles",
        "/robots/{robot_id}/obstacles/{obstacle_id}",
        "/robots/{robot_id}/latency",
        "/metrics",
        "/readyz",
    ):
        assert path in paths


# ---------------------------------------------------------------- training


def test_job_runs_to_success_with_metrics_model_and_plots(api, trained):
    job, _ = trained
    assert job["status"] == "succeeded", job
    assert job["progress"] == 1.0 and job["epoch"] >= 40 and job["error"] is None
    assert job["model_id"] and math.isfinite(job["loss"])
    assert job["metrics"], "metrics (RMSE, accuracy, position errors) of the trained model"
    assert job["config"]["epochs"] == 40 and job["config"]["dataset"]["kind"] == "line"
    assert job["plots"], "plot URLs"
    for url in job["plots"]:
        plot = api.get(url)
        assert plot.status_code == 200 and plot.headers["content-type"] == "image/png"
        assert plot.content.startswith(b"\x89PNG")


def test_event_stream_delivers_progress_in_order_and_ends_with_the_job(trained):
    job, events = trained
    progress = [e for e in events if e["event"] == "progress"]
    assert events[-1]["event"] == "end" and events[-1]["data"]["status"] == "succeeded"
    assert len(progress) >= 3
    ids = [e["id"] for e in progress]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    epochs = [e["data"]["epoch"] for e in progress]
    fractions = [e["data"]["progress"] for e in progress]
    assert epochs == sorted(epochs) and fractions == sorted(fractions)
    assert progress[0]["data"]["status"] == "queued"
    assert "running" in {e["data"]["status"] for e in progress}
    assert (
        progress[-1]["data"]["status"] == "succeeded"
        and progress[-1]["data"]["model_id"] == job["model_id"]
    )


def test_stream_of_a_finished_job_replays_and_ends(api, trained):
    job, events = trained
    text = api.get(f"/train/{job['job_id']}/events").text
    assert text.count("event: progress") == len(events) - 1
    assert text.rstrip().endswith('"status": "succeeded"}')


def test_jobs_are_listed_newest_first(api, client, trained):
    second = client.train(**TINY_JOB).job_id
    jobs = api.get("/train").json()["jobs"]
    ids = [j["job_id"] for j in jobs]
    assert ids[0] == second and trained[0]["job_id"] in ids
    created = [j["created"] for j in jobs]
    assert created == sorted(created, reverse=True)
    assert api.delete(f"/train/{second}").status_code in (200, 409)
    _wait_job(client, second, _terminal, what="second job to end")


def test_cancel_stops_a_running_job(api, client):
    job_id = client.train(**LONG_JOB).job_id
    _wait_job(client, job_id, lambda j: j.status == "running", what="running")
    cancelled = api.delete(f"/train/{job_id}")
    assert cancelled.status_code == 200
    final = _wait_job(client, job_id, _terminal, timeout=20, what="cancelled")
    assert final.status == "cancelled"
    again = api.delete(f"/train/{job_id}")
    assert again.status_code == 409 and again.json()["field"] == "job_id"


# ---------------------------------------------------------------- inference and models


def test_infer_single_relative_and_batch(api):
    single = api.post("/infer", json={"target": [0.5, 0.3]})
    assert single.status_code == 200, single.text
    body = single.json()
    assert len(body["joint_positions"]) == 2 and body["reachable"] is True
    assert body["position_error_m"] < 1e-3 and body["raw_position_error_m"] is not None
    assert body["model_id"] and body["elapsed_ms"] > 0
    relative = api.post(
        "/infer", json={"relative_target": [0.05, 0.0], "joint_positions": [0.3, 0.6]}
    ).json()
    assert len(relative["joint_positions"]) == 2 and relative["world_target"] is not None
    far = api.post("/infer", json={"target": [3.0, 0.0]}).json()
    assert far["reachable"] is False
    walls = []
    for _ in range(50):
        started = time.perf_counter()
        api.post("/infer", json={"target": [0.5, 0.3]})
        walls.append((time.perf_counter() - started) * 1e3)
    walls.sort()
    print(f"single /infer over HTTP: p50 {walls[25]:.1f} ms, max {walls[-1]:.1f} ms")

    targets = [
        [0.3 + 0.4 * math.cos(a), 0.4 * math.sin(a)]
        for a in (i * 2 * math.pi / 65_536 for i in range(65_536))
    ]
    started = time.perf_counter()
    batch = api.post("/infer", json={"targets": targets}, timeout=60)
    wall_ms = (time.perf_counter() - started) * 1e3
    assert batch.status_code == 200, batch.text[:300]
    out = batch.json()
    assert (
        out["count"] == 65_536
        and len(out["joint_positions"]) == 65_536
        and len(out["reachable"]) == 65_536
    )
    print(
        f"batch of 65,536 targets: {wall_ms:.0f} ms over HTTP, gateway round trip {out['elapsed_ms']:.0f} ms"
    )


def test_hot_deploy_changes_the_model_serving_infer(client, trained):
    new_model = trained[0]["model_id"]
    before = client.models()
    old_model = before.deployed["arm0"]
    assert new_model != old_model and new_model in {m.model_id for m in before.models}
    target = [0.5, 0.3]
    assert client.infer(target).model_id == old_model
    assert client.deploy(new_model).deployed["arm0"] == new_model
    assert client.infer(target).model_id == new_model
    assert client.infer(target, model_id=old_model).model_id == old_model
    assert client.deploy(old_model).deployed["arm0"] == old_model


# ---------------------------------------------------------------- robots


def test_obstacles_are_declared_listed_and_removed_and_bad_ones_name_the_field(api):
    box = {"shape": "box", "position": [0.9, -0.6, 0.1], "size": [0.1, 0.1, 0.2]}
    added = api.post("/robots/arm0/obstacles", json=box)
    assert added.status_code == 201, added.text
    obstacle_id = added.json()["obstacle_id"]
    assert added.headers["location"] == f"/robots/arm0/obstacles/{obstacle_id}"
    listed = api.get("/robots/arm0/obstacles").json()
    assert [o["obstacle_id"] for o in listed["obstacles"]] == [obstacle_id]
    assert listed["obstacles"][0]["size"] == [0.1, 0.1, 0.2] and listed["revision"] >= 1
    state = api.get("/robots/arm0/state").json()  # cached up to read_cache_s: the removal below
    assert state["arm_contacts"] == 0
    for bad, field in (
        ({"shape": "box", "position": [0.9, -0.6, 0.1]}, "size"),
        ({"shape": "sphere", "position": [0.9, -0.6, 0.1], "radius": 0}, "radius"),
        ({"shape": "sphere", "position": [0.9, -0.6], "radius": 0.1}, "position"),
        ({"shape": "cylinder", "position": [0.9, -0.6, 0.1], "radius": 0.1}, "height"),
        ({"shape": "torus", "position": [0.9, -0.6, 0.1], "radius": 0.1}, "shape"),
        ({**box, "orientation": [0, 0, 0, 0]}, "orientation"),
        ({**box, "color": [1, 0, 0]}, "color"),
        ({**box, "position": [9.0, 0.0, 0.1]}, "position"),
    ):
        refused = api.post("/robots/arm0/obstacles", json=bad)
        assert refused.status_code == 422, (bad, refused.text)
        assert refused.json()["field"].split(".")[0] == field, (bad, refused.json())
    taken = api.post("/robots/arm0/obstacles", json={**box, "obstacle_id": obstacle_id})
    assert taken.status_code == 409 and taken.json()["field"] == "obstacle_id"
    removed = api.delete(f"/robots/arm0/obstacles/{obstacle_id}")
    assert removed.status_code == 200 and removed.json()["obstacle_id"] == obstacle_id
    assert api.get("/robots/arm0/obstacles").json()["obstacles"] == []
    gone = api.delete(f"/robots/arm0/obstacles/{obstacle_id}")
    assert gone.status_code == 404 and gone.json()["field"] == "obstacle_id"


def test_robot_state_objects_and_latency(api):
    state = api.get("/robots/arm0/state")
    assert state.status_code == 200, state.text
    body = state.json()
    assert len(body["joint_positions"]) == 2 and len(body["end_effector"]) == 2
    placed = api.post("/robots/arm0/objects", json={"position": [0.5, 0.2]})
    assert placed.status_code == 201, placed.text
    object_id = placed.json()["object_id"]
    assert placed.headers["location"] == f"/robots/arm0/objects/{object_id}"
    objects = {
        o["object_id"]: o["position"] for o in api.get("/robots/arm0/state").json()["objects"]
    }
    assert objects[object_id] == pytest.approx([0.5, 0.2])
    detection = wait_until(
        lambda: api.get("/robots/arm0/state").json()["last_detection"],
        timeout=20,
        what="a detection",
    )
    assert detection["robot"] == "arm0"
    removed = api.delete(f"/robots/arm0/objects/{object_id}")
    assert removed.status_code == 200 and removed.json()["object_id"] == object_id
    assert object_id not in {
        o["object_id"] for o in api.get("/robots/arm0/state").json()["objects"]
    }
    gone = api.delete(f"/robots/arm0/objects/{object_id}")
    assert gone.status_code == 404 and gone.json()["field"] == "object_id"
    cube = api.post(
        "/robots/arm0/objects", json={"position": [0.9, 0.5], "shape": "cube", "color": [0, 0, 1]}
    )
    assert (
        cube.status_code == 201
        and cube.json()["shape"] == "cube"
        and cube.json()["color"] == [0, 0, 1]
    )
    listed = {o["object_id"]: o for o in api.get("/robots/arm0/state").json()["objects"]}
    assert listed[cube.json()["object_id"]]["shape"] == "cube"
    assert api.delete(f"/robots/arm0/objects/{cube.json()['object_id']}").json()["color"] == [
        0,
        0,
        1,
    ]
    latency = api.get("/robots/arm0/latency").json()["stages"]
    assert latency and all(s["count"] > 0 for s in latency.values())
    assert latency["render"]["p50"] > 0 and latency["render"]["p99"] >= latency["render"]["p50"]
    windowed = api.get("/robots/arm0/latency", params={"window_s": 2}).json()
    assert (
        windowed["window_s"] == 2
        and 0 < windowed["stages"]["render"]["count"] < latency["render"]["count"]
    )
    refused = api.get("/robots/arm0/latency", params={"window_s": -1})
    assert refused.status_code == 422 and refused.json()["field"] == "window_s"
    assert body["loop_available"] is True and body["outcomes"].get("no_object", 0) >= 0


def test_a_chosen_goal_is_taken_by_the_loop_and_shown_in_the_state(api):
    placed = api.post("/robots/arm0/objects", json={"position": [0.45, 0.35]}).json()
    try:
        chosen = api.post("/robots/arm0/goal", json={"object_id": placed["object_id"]})
        assert chosen.status_code == 200, chosen.text
        goal = chosen.json()["goal"]
        assert goal["requested"] and goal["object_id"] == placed["object_id"]
        assert goal["position"] == pytest.approx(placed["position"])
        missing = api.post("/robots/arm0/goal", json={"object_id": "no-such-object"})
        assert missing.status_code == 404 and missing.json()["field"] == "object_id"
        bad = api.post("/robots/arm0/goal", json={"object_id": "a b"})
        assert bad.status_code == 422 and bad.json()["field"] == "object_id"
        cleared = api.delete("/robots/arm0/goal")
        assert cleared.status_code == 200 and not (cleared.json()["goal"] or {}).get("requested")
    finally:
        api.delete(f"/robots/arm0/objects/{placed['object_id']}")


def test_metrics_are_prometheus_text(api, client):
    client.infer([0.5, 0.3])
    answer = api.get("/metrics")
    assert answer.status_code == 200 and answer.headers["content-type"].startswith("text/plain")
    samples = {}
    for family in text_string_to_metric_families(answer.text):  # parses, so the format is valid
        for sample in family.samples:
            samples[(sample.name, tuple(sorted(sample.labels.items())))] = sample.value

    def value(name: str, **labels: str) -> float | None:
        return samples.get((name, tuple(sorted(labels.items()))))

    assert value("pinnbot_jobs", status="succeeded") >= 1
    assert value("pinnbot_ik_calls_total", service="pinn", instance="0") >= 1
    assert value("pinnbot_gateway_ik_calls_total") >= 1
    render_count = value(
        "pinnbot_stage_latency_seconds_count", service="orchestrator", stage="render"
    )
    assert render_count > 0
    assert (
        value(
            "pinnbot_stage_latency_seconds_bucket",
            service="orchestrator",
            stage="render",
            le="+Inf",
        )
        == render_count
    )
    assert value("pinnbot_service_up", service="perception") == 1.0
    dropped = [k for k in samples if k[0] == "pinnbot_dropped_messages_total"]
    assert all(dict(labels).keys() == {"service", "instance", "kind"} for _, labels in dropped)


# ---------------------------------------------------------------- rejections


@pytest.mark.parametrize(
    ("path", "body", "field"),
    [
        ("/train", {"epochs": 0}, "epochs"),
        ("/train", {"epochs": 10**6}, "epochs"),
        ("/train", {"epochs": "many"}, "epochs"),
        ("/train", {"epochz": 10}, "epochz"),
        ("/train", {"learning_rate": -1}, "learning_rate"),
        (
            "/train",
            {"robot": {"kind": "planar2r", "link_lengths": [-0.5, 0.4]}},
            "robot.link_lengths.0",
        ),
        (
            "/train",
            {"robot": {"kind": "planar2r", "link_lengths": [50.0, 0.4]}},
            "robot.link_lengths.0",
        ),
        ("/train", {"robot": {"kind": "planar2r", "link_lengths": [0.5]}}, "robot.link_lengths"),
        ("/train", {"dataset": {"kind": "line", "n_train": 10**7}}, "dataset.line.n_train"),
        ("/train", {"dataset": {"kind": "line", "x_min": 0.5, "x_max": 0.1}}, "dataset.line"),
        ("/train", {"dataset": {"kind": "cube"}}, "dataset"),
        ("/train", {"robot_id": "arm9"}, "robot_id"),
        ("/train", {"robot_id": "../etc"}, "robot_id"),
        ("/train", {"locator": {"kind": "blob"}}, "locator.kind"),
        ("/train", {"locator": {"n_images": 10}}, "locator.n_images"),
        ("/train", {"locator": {"seconds": 0}}, "locator.seconds"),
        ("/train", {"locator": {"target_shape": "cone"}}, "locator.target_shape"),
        ("/train", {"locator": {"kind": "cnn", "size": 3}}, "locator.size"),
        ("/train", {"locator": {"kind": "cnn"}, "epochs": 10}, "epochs"),
        ("/train", {"locator": "cnn"}, "locator"),
        ("/infer", {"target": [0.5]}, "target"),
        ("/infer", {"target": [0.5, "x"]}, "target.1"),
        ("/infer", {"target": [0.5, 0.3], "targets": [[0.5, 0.3]]}, "body"),
        ("/infer", {"relative_target": [0.1, 0.0]}, "body"),
        ("/infer", {"targets": []}, "targets"),
        ("/infer", {"target": [0.5, 0.3], "robot_id": "arm9"}, "robot_id"),
        ("/infer", {"target": [0.5, 0.3], "colour": "red"}, "colour"),
        ("/infer", {"target": [0.5, 0.3], "aim": True}, "aim"),
        (
            "/robots/arm0/objects",
            b'{"position": [0.5, 1e400]}',
            "position.1",
        ),  # 1e400 parses as inf
        ("/infer", b'{"target": [0.5,', "body"),  # not JSON
        ("/robots/arm0/objects", {"position": [0.5, 0.2], "object_id": "../x"}, "object_id"),
        ("/robots/arm0/objects", {"position": [0.5, 0.2], "shape": "cone"}, "shape"),
        ("/robots/arm0/objects", {"position": [0.5, 0.2], "color": [0, 1.5, 0]}, "color.1"),
    ],
)
def test_invalid_bodies_get_422_naming_the_field(api, path, body, field):
    if isinstance(body, bytes):
        answer = api.post(path, content=body, headers={"content-type": "application/json"})
    else:
        answer = api.post(path, json=body)
    assert answer.status_code == 422, answer.text
    assert answer.json()["field"] == field, answer.json()
    assert all("input" not in error for error in answer.json()["detail"]), (
        "the input is never echoed"
    )


@pytest.mark.parametrize("literal", [b"NaN", b"Infinity", b"-Infinity"])
def test_non_finite_numbers_get_422_not_500(api, literal):
    infer = api.post(
        "/infer",
        content=b'{"target": [0.5, ' + literal + b"]}",
        headers={"content-type": "application/json"},
    )
    assert infer.status_code == 422 and infer.json()["field"] == "target.1", infer.text
    train = api.post(
        "/train",
        content=b'{"physics_weight": ' + literal + b"}",
        headers={"content-type": "application/json"},
    )
    assert train.status_code == 422 and train.json()["field"] == "physics_weight", train.text


def test_oversized_batch_and_body_are_refused(api):
    too_many = api.post("/infer", json={"targets": [[0.5, 0.3]] * 65_537}, timeout=60)
    assert too_many.status_code == 422 and too_many.json()["field"] == "targets"
    huge = b'{"targets": [' + b"[0.5, 0.3]," * 500_000 + b"[0.5, 0.3]]}"
    assert len(huge) > 4 * 1024 * 1024
    announced = api.post("/infer", content=huge, headers={"content-type": "application/json"})
    assert announced.status_code == 413 and "limit" in announced.json()["detail"]

    def chunks():
        for i in range(0, len(huge), 65_536):
            yield huge[i : i + 65_536]

    streamed = api.post("/infer", content=chunks(), headers={"content-type": "application/json"})
    assert streamed.status_code == 413
    assert api.get("/healthz").status_code == 200


@pytest.mark.parametrize(
    ("method", "path", "field"),
    [
        ("GET", "/train/job-doesnotexist", "job_id"),
        ("DELETE", "/train/job-doesnotexist", "job_id"),
        ("GET", "/train/job-doesnotexist/events", "job_id"),
        ("POST", "/models/no-such-model/deploy", "model_id"),
        ("GET", "/models/no-such-model/plots/loss.png", "name"),
        ("GET", "/robots/arm9/state", "robot_id"),
        ("GET", "/robots/arm9/latency", "robot_id"),
        ("POST", "/robots/arm9/objects", "robot_id"),
        ("DELETE", "/robots/arm0/objects/no-such-object", "object_id"),
    ],
)
def test_unknown_ids_get_404_naming_the_id(api, method, path, field):
    answer = api.request(method, path, json={"position": [0.5, 0.2]} if method == "POST" else None)
    assert answer.status_code == 404, answer.text
    assert answer.json()["field"] == field


@pytest.mark.parametrize(
    "path",
    [
        "/train/..",
        "/train/.hidden",
        "/models/..%2F..%2Fetc/plots/loss.png",
        "/models/m/plots/..%2Fmodel.json",
        "/models/m/plots/model.safetensors",
    ],
)
def test_ids_that_look_like_paths_are_refused(api, path):
    # As sent, unresolved: httpx would resolve "/train/.." to "/" (RFC 3986), the web console.
    host, port = api.base_url.host, api.base_url.port
    connection = http.client.HTTPConnection(host, port, timeout=10)
    try:
        connection.request("GET", path)
        answer = connection.getresponse()
        body = answer.read().decode(errors="replace")
    finally:
        connection.close()
    assert answer.status in (404, 422), body


# ---------------------------------------------------------------- security


@contextmanager
def inprocess_gateway(stack, tmp_path, **fields):
    """A second gateway app on its own uvicorn server (a thread here) and job store, in front of
    the same stack: (client, app, server thread)."""
    settings = GatewaySettings(
        zenoh_mode="client",
        zenoh_connect=[stack.router_endpoint],
        http_port=free_port(),
        data_dir=tmp_path / "data",
        **fields,
    )
    with open_session(settings) as session:
        app = create_app(settings, session)
        server = uvicorn.Server(
            uvicorn.Config(
                app, host="127.0.0.1", port=settings.http_port, log_level="warning", lifespan="on"
            )
        )
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        try:
            with httpx.Client(
                base_url=f"http://127.0.0.1:{settings.http_port}", timeout=30
            ) as client:
                wait_until(lambda: _status(client, "/healthz") == 200, what="in-process gateway up")
                yield client, app, server, thread
        finally:
            server.should_exit = True
            thread.join(10)


@pytest.fixture
def token_gateway(stack, tmp_path):
    with inprocess_gateway(stack, tmp_path, api_token="s3cret-token") as (client, *_):
        yield client


def test_open_event_streams_do_not_hold_up_shutdown(stack, tmp_path):
    # The reconciler is slowed down so that the job (known to this store only) stays queued.
    with inprocess_gateway(stack, tmp_path, job_poll_s=600) as (client, app, server, thread):
        app.state.store.create("job-local", "arm0", {})
        lines: list[str] = []

        def follow() -> None:
            with client.stream("GET", "/train/job-local/events") as stream:
                for line in stream.iter_lines():
                    lines.append(line)  # noqa: PERF402 - read by the main thread as they arrive

        reader = threading.Thread(target=follow)
        reader.start()
        wait_until(
            lambda: any(line.startswith("event: progress") for line in lines), what="first event"
        )
        begin_shutdown(app)
        server.should_exit = True
        reader.join(5)
        thread.join(5)
        assert not reader.is_alive() and not thread.is_alive(), (
            "uvicorn stopped despite the open stream"
        )
        assert "event: shutdown" in lines


def test_mutating_routes_need_the_bearer_token(token_gateway):
    api = token_gateway
    mutating = [
        ("POST", "/train", TINY_JOB),
        ("POST", "/infer", {"target": [0.5, 0.3]}),
        ("POST", "/models/x/deploy", None),
        ("DELETE", "/train/job-x", None),
        ("POST", "/robots/arm0/objects", {"position": [0.5, 0.2]}),
        ("DELETE", "/robots/arm0/objects/x", None),
    ]
    for method, path, body in mutating:
        for headers in (
            {},
            {"Authorization": "Bearer wrong"},
            {"Authorization": "Basic czNjcmV0LXRva2Vu"},
        ):
            answer = api.request(method, path, json=body, headers=headers)
            assert answer.status_code == 401, (method, path, headers, answer.text)
            assert answer.headers["www-authenticate"] == "Bearer"
    good = {"Authorization": "Bearer s3cret-token"}
    assert api.post("/infer", json={"target": [0.5, 0.3]}, headers=good).status_code == 200
    assert api.delete("/train/job-x", headers=good).status_code == 404
    assert api.get("/train").status_code == 200 and api.get("/models").status_code == 200


# ---------------------------------------------------------------- faults (last)


def test_gateway_restart_mid_job_keeps_every_job_truthful(api, client, stack, trained):
    before = {j["job_id"]: j["status"] for j in api.get("/train").json()["jobs"]}
    job_id = client.train(**LONG_JOB).job_id
    running = _wait_job(
        client, job_id, lambda j: j.status == "running" and j.epoch > 0, what="running"
    )
    stack.restart("gateway", sig=signal.SIGKILL)  # no chance to say goodbye
    wait_until(
        lambda: _status(api, "/healthz") == 200, timeout=60, interval=0.2, what="gateway back"
    )
    after = {j["job_id"]: j["status"] for j in api.get("/train").json()["jobs"]}
    assert set(before) | {job_id} <= set(after)
    assert {k: after[k] for k in before if before[k] in ("succeeded", "failed", "cancelled")} == {
        k: v for k, v in before.items() if v in ("succeeded", "failed", "cancelled")
    }
    # The job pinn still runs is tracked again: still running, epochs moving on.
    tracked = _wait_job(
        client,
        job_id,
        lambda j: j.epoch > running.epoch and j.status == "running",
        what="tracked again",
    )
    assert tracked.error is None
    assert api.delete(f"/train/{job_id}").status_code == 200
    assert _wait_job(client, job_id, _terminal, timeout=20, what="cancelled").status == "cancelled"


def test_job_whose_worker_vanished_is_failed_with_the_reason(client, stack):
    job_id = client.train(**LONG_JOB).job_id
    _wait_job(client, job_id, lambda j: j.status == "running", what="running")
    stack.restart("pinn", sig=signal.SIGKILL)
    failed = _wait_job(client, job_id, _terminal, timeout=60, what="failed after pinn restart")
    assert failed.status == "failed" and "vanished" in failed.error
    stack.wait_ready(timeout=90)


def test_readyz_names_the_missing_service_then_recovers(api, stack):
    stack.kill("perception", signal.SIGKILL)
    missing = wait_until(
        lambda: (r := api.get("/readyz")).status_code == 503 and r.json()["missing"],
        timeout=20,
        what="503",
    )
    assert missing == ["service perception: no liveliness token"]
    stack.restart("perception")
    wait_until(lambda: _status(api, "/readyz") == 200, timeout=60, interval=0.2, what="ready again")


def test_orchestrator_killed_the_gateway_stays_up_names_it_and_recovers(api, stack):
    gateway_pid = stack.pids["gateway"]
    stack.kill("orchestrator", signal.SIGKILL)
    missing = wait_until(
        lambda: (r := api.get("/readyz")).status_code == 503 and r.json()["missing"],
        timeout=20,
        what="503",
    )
    assert missing == ["service orchestrator: no liveliness token"]
    state = api.get("/robots/arm0/state")
    assert (
        state.status_code == 200
        and state.json()["loop_available"] is False
        and state.json()["last_target"] is None
    )
    assert api.get("/robots/arm0/latency").status_code == 503
    assert api.get("/healthz").status_code == 200 and stack.pids["gateway"] == gateway_pid
    stack.restart("orchestrator")
    wait_until(lambda: _status(api, "/readyz") == 200, timeout=60, interval=0.2, what="ready again")
    wait_until(
        lambda: api.get("/robots/arm0/state").json()["loop_available"],
        timeout=20,
        what="the loop answers again",
    )
