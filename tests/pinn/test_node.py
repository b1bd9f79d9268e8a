"""Transport tier: the pinn node on a loopback router — IK (single, batch, relative, bad
requests), the model registry (list, hot deploy, plots) and the first-start default model.

The node runs in this process with a registry in a tmp folder; its models are trained here with
tiny settings (the hybrid solver refines the network's answer, so a rough model answers exactly).
"""

from __future__ import annotations

import functools
import json
import threading
from pathlib import Path

import numpy as np
import pytest
import zenoh

from services.common import keys
from services.common.bus import open_session
from services.common.messages import IKResponse, ModelList, TrainConfig, WorkspaceDataset
from services.common.runtime import ServiceRuntime
from services.kinematics.planar2r import Planar2R
from services.pinn.config import PinnSettings
from services.pinn.node import PinnNode, registry_root
from tests.conftest import wait_until

pytestmark = pytest.mark.transport

ARM = Planar2R()
TINY = TrainConfig(dataset=WorkspaceDataset(n_train=256, n_eval=64), epochs=30, hidden=16, layers=2)


@functools.lru_cache(maxsize=1)
def _tiny_result():
    """One tiny training per test process, shared by the pinn test modules (training is the slow part)."""
    from services.pinn.planar import train

    return train(TINY, make_plots=True, polish_iterations=10)


def tiny_model_ids(root: Path, n: int) -> list[str]:
    from services.pinn.registry import Registry

    registry = Registry(root)
    result = _tiny_result()
    # The same weights saved twice are two models to the registry: enough to see which one answers.
    return [registry.save(result, TINY, result.metrics, result.plots) for _ in range(n)]


@pytest.fixture(scope="module")
def trained_dir(tmp_path_factory) -> tuple[Path, list[str]]:
    """A data dir whose registry holds two tiny models, the first deployed for arm0."""
    from services.pinn.registry import Registry

    data_dir = tmp_path_factory.mktemp("pinn-data")
    ids = tiny_model_ids(registry_root(data_dir), 2)
    Registry(registry_root(data_dir)).deploy("arm0", ids[0])
    return data_dir, ids


@pytest.fixture
def node(trained_dir, router_endpoint):
    data_dir, ids = trained_dir
    settings = PinnSettings(zenoh_connect=[router_endpoint], data_dir=data_dir, bootstrap=False)
    with (
        open_session(settings) as s,
        ServiceRuntime(s, "pinn") as runtime,
        PinnNode(s, runtime, settings) as pinn,
    ):
        # The registry is shared by the module's tests: each starts from the first model deployed.
        pinn.deploy("arm0", ids[0])
        yield pinn, runtime, ids


def ik(session, request: dict | bytes, timeout: float = 5.0, key: str = keys.PINN_IK) -> IKResponse:
    payload = request if isinstance(request, bytes) else json.dumps(request).encode()
    replies = [r.ok for r in session.get(key, payload=payload, timeout=timeout) if r.ok is not None]
    assert replies, "no IK reply"
    return IKResponse.model_validate_json(replies[0].payload.to_bytes())


def query(session, key: str, body: dict | None = None, timeout: float = 5.0):
    """(ok payload bytes, None) or (None, error JSON)."""
    payload = json.dumps(body or {}).encode()
    for reply in session.get(key, payload=payload, timeout=timeout):
        if reply.ok is not None:
            return reply.ok.payload.to_bytes(), None
        return None, json.loads(reply.err.payload.to_bytes())
    raise AssertionError(f"no reply on {key}")


def wait_for_ik(session) -> None:
    wait_until(
        lambda: [
            r for r in session.get(keys.PINN_IK, payload=b"{}", timeout=1.0) if r.ok is not None
        ],
        what="the IK queryable",
    )


def test_ik_single_batch_and_relative_targets(node, session):
    _pinn, _runtime, ids = node
    wait_for_ik(session)
    single = ik(session, {"targets": [[0.5, 0.3]], "joint_positions": [0.2, 0.9]})
    assert single.ok and single.model_id == ids[0] and single.reachable == [True]
    assert np.linalg.norm(ARM.fk(np.array(single.joint_positions[0])) - [0.5, 0.3]) < 1e-6
    assert single.position_error_m[0] < 1e-6

    rng = np.random.default_rng(1)
    r = rng.uniform(0.15, 0.85, 2000)
    a = rng.uniform(-np.pi, np.pi, 2000)
    targets = np.stack([r * np.cos(a), r * np.sin(a)], -1)
    batch = ik(session, {"targets": targets.tolist()}, timeout=30)
    assert batch.ok and len(batch.joint_positions) == 2000 and all(batch.reachable)
    assert np.max(np.linalg.norm(ARM.fk(np.array(batch.joint_positions)) - targets, axis=-1)) < 1e-5

    q = [0.4, 1.1]
    relative = ik(session, {"relative_targets": [[0.05, -0.03]], "joint_positions": q})
    world = ARM.camera_to_world(np.array([0.05, -0.03]), np.array(q))
    assert relative.ok and np.allclose(relative.world_targets[0], world, atol=1e-9)
    assert np.linalg.norm(ARM.fk(np.array(relative.joint_positions[0])) - world) < 1e-6

    far = ik(session, {"targets": [[2.0, 0.0]]})
    assert far.ok and far.reachable == [False]


@pytest.mark.parametrize("inline_api_bytes", [0, 2048])
def test_an_api_batch_does_not_hold_up_the_loops_queries(
    trained_dir, router_endpoint, session, inline_api_bytes
):
    """The gateway's `/infer` asks `PINN_IK_API`, whose batches are answered on a thread of their
    own: while a full batch is being solved there, the loop's single queries on `PINN_IK` are
    answered first; with `inline_api_bytes` set, so is a single-target one on `PINN_IK_API`
    (answered on Zenoh's thread), which otherwise waits its turn behind the batch."""
    from services.common.messages import MAX_BATCH

    data_dir, ids = trained_dir
    settings = PinnSettings(
        zenoh_connect=[router_endpoint],
        data_dir=data_dir,
        bootstrap=False,
        inline_api_bytes=inline_api_bytes,
    )
    with (
        open_session(settings) as s,
        ServiceRuntime(s, "pinn") as runtime,
        PinnNode(s, runtime, settings) as pinn,
    ):
        pinn.deploy("arm0", ids[0])
        wait_for_ik(session)
        assert ik(session, {"targets": [[0.5, 0.3]]}, key=keys.PINN_IK_API).ok
        rng = np.random.default_rng(3)
        r = rng.uniform(0.15, 0.85, MAX_BATCH)
        a = rng.uniform(-np.pi, np.pi, MAX_BATCH)
        targets = np.stack([r * np.cos(a), r * np.sin(a)], -1).tolist()
        batch = json.dumps({"targets": targets}).encode()
        order: list[str] = []
        batch_done = threading.Event()

        def on_batch(reply) -> None:
            order.append("batch")
            batch_done.set()

        session.get(keys.PINN_IK_API, zenoh.handlers.Callback(on_batch), payload=batch, timeout=60)
        for _ in range(5):
            assert ik(session, {"targets": [[0.4, 0.2]]}).ok
            order.append("loop")
        assert order[:5] == ["loop"] * 5, order
        if inline_api_bytes:
            assert ik(session, {"targets": [[0.4, 0.2]]}, key=keys.PINN_IK_API).ok
            order.append("api")
            assert order[:6] == ["loop"] * 5 + ["api"], order
        assert batch_done.wait(60), "the batch was answered"


def test_the_largest_batch_is_answered_and_a_larger_one_refused(node, session):
    from services.common.messages import MAX_BATCH

    wait_for_ik(session)
    a = np.linspace(-np.pi, np.pi, MAX_BATCH, endpoint=False)
    targets = np.round(np.stack([0.6 * np.cos(a), 0.6 * np.sin(a)], -1), 6).tolist()
    answer = ik(session, {"targets": targets}, timeout=60)
    assert (
        answer.ok
        and len(answer.joint_positions) == MAX_BATCH
        and max(answer.position_error_m) < 1e-6
    )
    refused = ik(session, {"targets": targets + [[0.5, 0.0]]}, timeout=60)
    assert not refused.ok and "targets" in refused.error


@pytest.mark.parametrize(
    "payload, field",
    [
        (b"{not json", "json"),
        (b'{"targets": [[NaN, 0.1]]}', "targets"),
        (b'{"targets": [[0.1]]}', "targets"),
        (b"{}", "targets"),
        (b'{"relative_targets": [[0.1, 0.0]]}', "joint_positions"),
        (b'{"targets": [[0.5, 0.1]], "joint_positions": [0.1, 0.2, 0.3]}', "joint_positions"),
    ],
)
def test_a_bad_ik_request_answers_ok_false_naming_the_field_and_is_counted(
    node, session, payload, field
):
    _pinn, runtime, _ = node
    wait_for_ik(session)
    before = runtime.drops.snapshot().get("ik", 0)
    answer = ik(session, payload)
    assert not answer.ok and field in answer.error.lower()
    assert runtime.drops.snapshot().get("ik", 0) == before + 1
    assert ik(session, {"targets": [[0.5, 0.3]]}).ok  # and the service answers on


def test_an_unknown_model_answers_ok_false_naming_it(node, session):
    wait_for_ik(session)
    answer = ik(session, {"targets": [[0.5, 0.3]], "model_id": "nope-123"})
    assert not answer.ok and "nope-123" in answer.error and "model_id" in answer.error


def test_models_list_and_hot_deploy(node, session):
    pinn, _runtime, ids = node
    wait_for_ik(session)
    body, err = query(session, keys.pinn_models("list"))
    listing = ModelList.model_validate_json(body)
    assert {m.model_id for m in listing.models} >= set(ids)
    assert listing.deployed == {"arm0": ids[0]}
    assert [m.deployed for m in listing.models if m.model_id in ids] == [
        m.model_id == ids[0] for m in listing.models if m.model_id in ids
    ]

    # Deploy while IK answers keep coming: every answer is from one model or the other, and
    # after the deploy reply every answer is from the new one (no restart).
    seen: list[str] = []
    stop = threading.Event()

    def hammer() -> None:
        with open_session(pinn.settings.model_copy(update={"zenoh_mode": "client"})) as s2:
            while not stop.is_set():
                seen.append(ik(s2, {"targets": [[0.3, 0.4]]}).model_id)

    thread = threading.Thread(target=hammer)
    thread.start()
    wait_until(lambda: len(seen) > 5, what="IK answers")
    body, err = query(session, keys.pinn_models("deploy"), {"model_id": ids[1], "robot_id": "arm0"})
    assert err is None and ModelList.model_validate_json(body).deployed == {"arm0": ids[1]}
    n = len(seen)
    wait_until(lambda: len(seen) > n + 5, what="IK answers after the deploy")
    stop.set()
    thread.join()
    assert set(seen) <= set(ids) and seen[-1] == ids[1]
    assert ik(session, {"targets": [[0.3, 0.4]]}).model_id == ids[1]

    _, err = query(
        session, keys.pinn_models("deploy"), {"model_id": "missing-1", "robot_id": "arm0"}
    )
    assert err["status"] == 404 and err["field"] == "model_id"
    _, err = query(session, keys.pinn_models("deploy"), {"robot_id": "arm0"})
    assert err["status"] == 422 and err["field"] == "model_id"


def test_plots_are_served_by_name_and_never_by_path(node, session):
    pinn, _, ids = node
    wait_for_ik(session)
    listing = ModelList.model_validate_json(query(session, keys.pinn_models("list"))[0])
    assert any(m.model_id == ids[0] for m in listing.models)
    png_names = sorted(
        p.name for p in pinn.registry.plot_path(ids[0], "loss.png").parent.glob("*.png")
    )
    assert png_names, "the tiny model saved no plot"
    body, err = query(session, keys.pinn_models("plot"), {"model_id": ids[0], "name": png_names[0]})
    assert err is None and body.startswith(b"\x89PNG")
    for bad in ("../model.json", "/etc/passwd", "model.json", ".."):
        _, err = query(session, keys.pinn_models("plot"), {"model_id": ids[0], "name": bad})
        assert err["status"] == 422 and err["field"] == "name"
    _, err = query(session, keys.pinn_models("plot"), {"model_id": ids[0], "name": "absent.png"})
    assert err["status"] == 404
    _, err = query(session, keys.pinn_models("plot"), {"model_id": "../..", "name": "loss.png"})
    assert err["status"] == 422 and err["field"] == "model_id"


def test_first_start_with_an_empty_registry_trains_and_deploys_a_default_model(
    tmp_path, router_endpoint, session
):
    settings = PinnSettings(
        zenoh_connect=[router_endpoint],
        data_dir=tmp_path,
        bootstrap=True,
        bootstrap_epochs=20,
        bootstrap_n_train=200,
        train_nice=0,
    )
    with (
        open_session(settings) as s,
        ServiceRuntime(s, "pinn") as runtime,
        PinnNode(s, runtime, settings) as pinn,
    ):
        wait_for_ik(session)
        dropped = runtime.drops.snapshot().get("ik", 0)
        first = ik(session, {"targets": [[0.5, 0.3]]})
        assert not first.ok and "no model deployed" in first.error
        assert (
            runtime.drops.snapshot().get("ik", 0) == dropped
        )  # a refusal, not a malformed request
        answer = wait_until(
            lambda: (a := ik(session, {"targets": [[0.5, 0.3]]})).ok and a,
            timeout=60,
            what="the default model",
        )
        assert (
            answer.model_id == pinn.deployed("arm0")
            and pinn.jobs.status(pinn.bootstrap_job).status == "succeeded"
        )
        listing = ModelList.model_validate_json(query(session, keys.pinn_models("list"))[0])
        assert listing.deployed == {"arm0": answer.model_id}
