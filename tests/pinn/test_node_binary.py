"""Transport tier: binary IK batches (`services.common.ik_wire`) on pinn's API queryable — the
same joints as the JSON request of the same targets, answered in the binary format; a malformed
batch or one the model cannot take answers `ok: false` JSON naming the column; the loop's key
takes JSON only.

The node and its registry are `tests.pinn.test_node`'s (a tiny planar model, trained once).
"""

from __future__ import annotations

import numpy as np
import pytest

from services.common import ik_wire, keys
from services.common.ik_wire import IKBatch
from services.common.messages import IKResponse
from tests.pinn.test_node import ARM, ik, node, trained_dir, wait_for_ik  # noqa: F401 - fixtures

pytestmark = pytest.mark.transport


def ask_binary(session, payload: bytes, key: str = keys.PINN_IK_API, timeout: float = 30.0):
    """The decoded binary answer, or the IKResponse of a refusal."""
    replies = [r.ok for r in session.get(key, payload=payload, timeout=timeout) if r.ok is not None]
    assert replies, "no IK reply"
    raw = replies[0].payload.to_bytes()
    if ik_wire.is_wire(raw):
        return ik_wire.decode_answer(raw)
    return IKResponse.model_validate_json(raw)


def in_reach(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    r = rng.uniform(0.15, 0.85, n)
    a = rng.uniform(-np.pi, np.pi, n)
    return np.stack([r * np.cos(a), r * np.sin(a)], -1)


def test_a_binary_batch_answers_the_joints_of_the_json_one(node, session):  # noqa: F811
    pinn, _runtime, ids = node
    wait_for_ik(session)
    targets = in_reach(3000, seed=5)
    seeds = np.random.default_rng(6).uniform(-np.pi, np.pi, (3000, 2))
    json_answer = ik(session, {"targets": targets.tolist()}, key=keys.PINN_IK_API, timeout=30)
    binary = ask_binary(session, ik_wire.encode_request(IKBatch(ik_wire.TARGETS, targets)))
    assert isinstance(binary, ik_wire.IKBatchAnswer)
    assert binary.model_id == ids[0] and binary.rows == 3000 and binary.elapsed_ms > 0
    assert np.array_equal(binary.joint_positions, np.asarray(json_answer.joint_positions))
    assert np.array_equal(binary.reachable, np.asarray(json_answer.reachable))
    assert np.array_equal(binary.position_error_m, np.asarray(json_answer.position_error_m))
    assert binary.orientation_error_rad is None

    # Per-row seeds pick each row's elbow branch, as joint_positions of shape (N, 2) would.
    seeded = ask_binary(
        session, ik_wire.encode_request(IKBatch(ik_wire.TARGETS, targets, seeds=seeds))
    )
    expected = pinn.served.solver(ids[0]).solve(targets, seeds)
    assert np.array_equal(seeded.joint_positions, expected.joint_positions)

    # Relative targets: the camera frame seen from each row's seed.
    rel = np.array([[0.05, -0.03], [0.02, 0.04]])
    q = np.array([[0.4, 1.1], [0.3, -0.9]])
    relative = ask_binary(session, ik_wire.encode_request(IKBatch(ik_wire.RELATIVE, rel, seeds=q)))
    world = ARM.camera_to_world(rel, q)
    assert np.max(np.linalg.norm(ARM.fk(relative.joint_positions) - world, axis=-1)) < 1e-6


@pytest.mark.parametrize(
    "batch, field",
    [
        (IKBatch(ik_wire.TARGETS, np.array([[0.5, 0.3]]), seeds=np.zeros((1, 3))), "seed2"),
        (IKBatch(ik_wire.RELATIVE, np.array([[0.05, 0.01]])), "joint_positions"),
        (IKBatch(ik_wire.POSES, np.array([[0.5, 0.0, 0.4, 0, 0, 0, 1.0]])), "z"),
        (IKBatch(ik_wire.TARGETS, np.array([[0.5, 0.3]]), model_id="nope-1"), "model_id"),
        (IKBatch(ik_wire.TARGETS, np.array([[0.5, 0.3]]), current=np.zeros(3)), "joint_positions"),
    ],
)
def test_a_batch_the_model_cannot_take_answers_ok_false_naming_the_column(
    node,  # noqa: F811 - the fixture
    session,
    batch,
    field,
):
    wait_for_ik(session)
    answer = ask_binary(session, ik_wire.encode_request(batch))
    assert isinstance(answer, IKResponse) and not answer.ok
    assert field in answer.error, answer.error


def test_a_malformed_binary_batch_is_refused_and_counted(node, session):  # noqa: F811
    _pinn, runtime, _ = node
    wait_for_ik(session)
    good = ik_wire.encode_request(IKBatch(ik_wire.TARGETS, np.array([[0.5, 0.3]])))
    before = runtime.drops.snapshot().get("ik", 0)
    for bad in (good[:-8], good + b"\0" * 8, good[:4] + b"\x09" + good[5:]):
        answer = ask_binary(session, bad)
        assert isinstance(answer, IKResponse) and not answer.ok and answer.error
    assert runtime.drops.snapshot().get("ik", 0) == before + 3
    # On the loop's key a binary batch is no JSON: refused, whatever it holds.
    loop = ik(session, good, key=keys.PINN_IK)
    assert not loop.ok
    assert isinstance(ask_binary(session, good), ik_wire.IKBatchAnswer)
