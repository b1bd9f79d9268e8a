"""End to end: the Python client package (clients/python, `pinnbot_client`) against a real gateway
(its own uvicorn process) and the stack behind it, with a bearer token configured.

The stack is `tests.bus_helpers.fault_stack` (free ports, a fresh data dir seeded from the
session's registry of pinn's default model). Without a gateway, on a mock transport: a batch of
poses over the body limit, split; a job's event stream read through its keep-alives.
"""

from __future__ import annotations

import io
import json
from collections.abc import Iterator

import httpx
import numpy as np
import pytest
from pinnbot_client import (
    MAX_BATCH,
    ApiError,
    Client,
    Conflict,
    Job,
    NotFound,
    Obstacle,
    Unauthorized,
    ValidationError,
)

from services.kinematics.planar2r import Planar2R
from tests.bus_helpers import fault_stack

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(300)]

TOKEN = "client-test-token"
STACK_ENV = {
    "PINNBOT_PINN_BOOTSTRAP_EPOCHS": "5",
    "PINNBOT_PINN_BOOTSTRAP_N_TRAIN": "100",
    # Not niced: on a busy 2-core machine a niced worker starves and a job takes minutes.
    "PINNBOT_PINN_TRAIN_NICE": "0",
    "PINNBOT_GATEWAY_JOB_POLL_S": "0.5",
    "PINNBOT_API_TOKEN": TOKEN,
}
TINY_JOB = {
    "dataset": {"kind": "line", "n_train": 30, "n_eval": 40, "n_collocation": 64},
    "epochs": 40,
    "hidden": 16,
    "layers": 2,
}
LONG_JOB = {"dataset": {"kind": "line", "n_train": 30, "n_eval": 40}, "epochs": 100_000}
ARM = Planar2R()


def in_reach(n: int, seed: int) -> np.ndarray:
    """(n, 2) world targets spread over the planar arm's annulus of reach (0.1..0.9 m)."""
    rng = np.random.default_rng(seed)
    angle = rng.uniform(-np.pi, np.pi, n)
    radius = rng.uniform(ARM.r_min + 0.05, ARM.r_max - 0.05, n)
    return np.c_[radius * np.cos(angle), radius * np.sin(angle)]


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    with fault_stack(tmp_path_factory, "client_stack", STACK_ENV, ready_timeout=240) as st:
        yield st


@pytest.fixture(scope="module")
def client(stack) -> Iterator[Client]:
    with Client(stack.base_url, token=TOKEN, timeout=60) as c:
        c.wait_ready(timeout=60)
        yield c


def test_infer_planar_targets_returns_the_same_joints_as_the_raw_http_call(stack, client):
    targets = in_reach(300, seed=1)
    raw = httpx.post(
        f"{stack.base_url}/infer",
        json={"robot_id": "arm0", "targets": targets.tolist()},
        headers={"Authorization": f"Bearer {TOKEN}"},
        timeout=60,
    )
    assert raw.status_code == 200, raw.text
    expected = raw.json()

    result = client.infer(targets)

    assert result.joint_positions.shape == (300, 2) and result.dof == 2 and len(result) == 300
    assert np.array_equal(result.joint_positions, np.asarray(expected["joint_positions"]))
    assert np.array_equal(result.reachable, np.asarray(expected["reachable"], dtype=bool))
    assert np.array_equal(result.position_error_m, np.asarray(expected["position_error_m"]))
    assert result.model_id == expected["model_id"]
    assert result.requests == 1 and result.orientation_error_rad is None
    assert np.array_equal(np.asarray(result), result.joint_positions)


def test_a_bad_target_raises_the_clients_validation_error_naming_the_field(stack, client):
    targets = in_reach(10, seed=2)
    targets[3, 0] = np.nan
    with pytest.raises(ValidationError) as caught:
        client.infer(targets)
    assert isinstance(caught.value, ApiError)
    assert caught.value.status == 422
    assert caught.value.field == "targets.3.0"
    assert "finite" in caught.value.message

    # In a batch sent as several requests the field names the element of the whole batch.
    with Client(stack.base_url, token=TOKEN, max_batch=100) as split:
        targets = in_reach(400, seed=3)
        targets[250, 1] = np.inf
        with pytest.raises(ValidationError) as caught:
            split.infer(targets)
    assert caught.value.status == 422
    assert caught.value.field == "targets.250.1"
    assert caught.value.message.startswith("targets.250.1:")


def test_the_token_is_sent_as_a_bearer_header_and_without_it_the_gateway_refuses(stack):
    sent: list[str | None] = []
    with Client(stack.base_url, token=TOKEN) as with_token:
        with_token.http.event_hooks["request"].append(
            lambda request: sent.append(request.headers.get("authorization"))
        )
        result = with_token.infer(np.array([0.5, 0.3]))
    assert sent == [f"Bearer {TOKEN}"]
    assert result.reachable.tolist() == [True]

    with Client(stack.base_url) as without, pytest.raises(Unauthorized) as caught:
        without.infer(np.array([0.5, 0.3]))
    assert caught.value.status == 401
    assert caught.value.field == "authorization"


def test_a_batch_over_the_split_size_comes_back_whole_and_in_order(client):
    n = MAX_BATCH + 4_464  # 70,000: two JSON requests at the gateway's limit
    targets = in_reach(n, seed=4)

    with Client(client.url, token=TOKEN, timeout=60, arrow=False) as json_only:
        result = json_only.infer(targets)

    assert result.requests == 2
    assert result.joint_positions.shape == (n, 2)
    assert result.reachable.shape == (n,) and result.reachable.all()
    # Each row's joints reach that row's target: nothing shifted, dropped or swapped.
    reached = ARM.fk(result.joint_positions)
    assert np.abs(reached - targets).max() < 1e-6
    assert np.allclose(result.world_targets, targets)

    # The same targets in 7 requests of 10,000: the same joints, row for row.
    with Client(client.url, token=TOKEN, max_batch=10_000, timeout=60, arrow=False) as small:
        again = small.infer(targets)
    assert again.requests == 7
    assert np.array_equal(again.joint_positions, result.joint_positions)

    # With pyarrow (here) the client sends it as one Arrow request: the same joints.
    arrowed = client.infer(targets)
    assert arrowed.requests == 1
    assert np.array_equal(arrowed.joint_positions, result.joint_positions)


def test_train_returns_a_job_that_reads_back_and_waits_until_done(client):
    job = client.train(**TINY_JOB)
    assert isinstance(job, Job)
    assert job.job_id.startswith("job-") and job.status in ("queued", "running")
    assert job.robot_id == "arm0" and not job.done

    read = client.job(job.job_id)
    assert read.job_id == job.job_id and read.config["epochs"] == 40
    assert job.job_id in [j.job_id for j in client.jobs()]

    bar = io.StringIO()
    done = job.wait(timeout=180, poll_s=0.2, progress=True, stream=bar)

    assert done.status == "succeeded" and done.done and done.succeeded
    assert done.progress == 1.0 and done.model_id
    assert done.model_id in [m.model_id for m in client.models().models]
    assert "100%" in bar.getvalue() and "succeeded" in bar.getvalue()
    # Nothing was deployed: the robot is still served by the model it had.
    assert client.robot("arm0").model_id != done.model_id
    assert done.body["job_id"] == done.job_id and done.body["config"] == done.config

    # The job's event stream, replayed to its end now that it has finished.
    events = list(client.job_events(done.job_id, read_timeout=30))
    assert len(events) >= 2 and events[0]["status"] == "queued"
    assert events[-1]["status"] == "succeeded" and events[-1]["model_id"] == done.model_id
    assert [e["epoch"] for e in events] == sorted(e["epoch"] for e in events)

    # Its plots, by the names the job lists.
    assert done.plots
    for url in done.plots:
        assert client.plot(done.model_id, url.rsplit("/", 1)[-1]).startswith(b"\x89PNG")
    with pytest.raises(NotFound) as caught:
        client.plot(done.model_id, "no-such-plot.png")
    assert caught.value.field == "name"
    with pytest.raises(NotFound):
        list(client.job_events("job-doesnotexist"))


def test_a_running_job_is_cancelled_once(client):
    job = client.train(**LONG_JOB)
    cancelled = job.cancel()
    assert cancelled.job_id == job.job_id
    final = cancelled.wait(timeout=60, poll_s=0.2, raise_on_failure=False)
    assert final.status == "cancelled"
    with pytest.raises(Conflict) as caught:
        client.cancel(job.job_id)
    assert caught.value.field == "job_id"


def test_health_readiness_state_objects_and_latency(client):
    assert client.health() is True
    ready = client.ready()
    assert ready.ready and ready.missing == [] and ready.body["ready"] is True
    state = client.robot_state()
    assert len(state["joint_positions"]) == 2 and len(state["end_effector"]) == 2

    placed = client.place_object([0.5, 0.2], shape="cube", color=(0.0, 0.0, 1.0))
    assert placed.position == pytest.approx((0.5, 0.2)) and placed.shape == "cube"
    listed = {o["object_id"] for o in client.robot_state()["objects"]}
    assert placed.object_id in listed
    assert client.remove_object(placed.object_id).object_id == placed.object_id
    with pytest.raises(NotFound) as caught:
        client.remove_object(placed.object_id)
    assert caught.value.field == "object_id"

    latency = client.latency()
    assert latency.robot_id == "arm0" and latency.window_s is None
    assert latency.stages and all(s["count"] > 0 for s in latency.stages.values())
    windowed = client.latency(window_s=2)
    assert windowed.window_s == 2
    with pytest.raises(ValidationError) as caught:
        client.latency(window_s=-1)
    assert caught.value.field == "window_s"


def test_obstacles_are_declared_listed_and_removed(client):
    # Far outside the planar arm's 0.9 m reach: the loop is not disturbed.
    box = client.add_obstacle(
        "box", [0.9, -0.6, 0.1], size=np.array([0.1, 0.1, 0.2]), orientation=[0, 0, 0, 1]
    )
    try:
        assert isinstance(box, Obstacle) and box.obstacle_id and box.shape == "box"
        assert box.size == (0.1, 0.1, 0.2) and box.radius is None
        assert [o.obstacle_id for o in client.obstacles()] == [box.obstacle_id]
        with pytest.raises(Conflict) as caught:
            client.add_obstacle("sphere", [0.9, 0.6, 0.1], radius=0.1, obstacle_id=box.obstacle_id)
        assert caught.value.field == "obstacle_id"
        with pytest.raises(ValidationError) as caught:
            client.add_obstacle("cylinder", [0.9, 0.6, 0.1], radius=0.1)
        assert caught.value.field.split(".")[0] == "height"
    finally:
        removed = client.remove_obstacle(box.obstacle_id)
    assert removed.obstacle_id == box.obstacle_id and client.obstacles() == []
    with pytest.raises(NotFound):
        client.remove_obstacle(box.obstacle_id)


def test_poses_over_the_body_limit_are_split_to_fit_and_joined_in_order():
    bodies: list[dict] = []

    def gateway(request: httpx.Request) -> httpx.Response:
        body = json.loads(request.content)
        assert len(request.content) <= 64 * 1024
        bodies.append(body)
        poses = body["poses"]
        # Joint i of row r: the row's x, so that the order of the answer shows.
        return httpx.Response(
            200,
            json={
                "joint_positions": [[p["position"][0]] * 7 for p in poses],
                "reachable": [True] * len(poses),
                "position_error_m": [0.0] * len(poses),
                "orientation_error_rad": [0.0] * len(poses),
                "model_id": "m-mock",
                "elapsed_ms": 1.0,
                "count": len(poses),
            },
        )

    poses = np.zeros((2_000, 7))
    poses[:, 0] = np.arange(2_000)
    poses[:, 6] = 1.0  # w: the identity orientation
    with Client(
        "http://gateway.invalid",
        max_body_bytes=64 * 1024,
        transport=httpx.MockTransport(gateway),
    ) as client:
        result = client.infer(poses)

    assert result.requests == len(bodies) > 1
    assert sum(len(b["poses"]) for b in bodies) == 2_000
    assert bodies[0]["poses"][0] == {
        "position": [0.0, 0.0, 0.0],
        "orientation": [0.0, 0.0, 0.0, 1.0],
    }
    # Every request after the first names the model that answered the first.
    assert "model_id" not in bodies[0] and all(b["model_id"] == "m-mock" for b in bodies[1:])
    assert np.array_equal(result.joint_positions[:, 0], np.arange(2_000))
    assert result.orientation_error_rad is not None and result.orientation_error_rad.shape == (
        2_000,
    )


def test_the_event_stream_is_read_through_keep_alives_to_its_end():
    stream = (
        b": keep-alive\n\n"
        b'id: 1\nevent: progress\ndata: {"job_id": "j", "status": "queued"}\n\n'
        b": keep-alive\n\n"
        b'id: 2\nevent: progress\ndata: {"job_id": "j", "status": "succeeded"}\n\n'
        b'event: end\ndata: {"job_id": "j", "status": "succeeded"}\n\n'
        b'event: progress\ndata: {"after": "the end"}\n\n'
    )
    seen: list[httpx.Request] = []

    def gateway(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        return httpx.Response(200, content=stream, headers={"content-type": "text/event-stream"})

    with Client("http://gateway.invalid", transport=httpx.MockTransport(gateway)) as client:
        events = list(client.job_events("j"))
    assert [e["status"] for e in events] == ["queued", "succeeded"]
    assert seen[0].url.path == "/train/j/events"
    assert seen[0].headers["accept"] == "text/event-stream"
