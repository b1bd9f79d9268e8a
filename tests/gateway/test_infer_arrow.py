"""End to end: `POST /infer` with Apache Arrow bodies against a real stack of two pinn replicas
(`tests.bus_helpers.fault_stack`, the gateway chunking binary batches at 4,096 rows).

An Arrow batch of planar targets answers the joints of the JSON request of the same targets; a
batch of many chunks is solved on both replicas and reassembled in order; every malformed column
is a 422 naming it, more than 1,048,576 rows a 413, and none of them reaches pinn; with one
replica SIGKILLed mid-batch the answer is complete (or a clear 503, never a hole). The client
package's Arrow path gives the JSON path's IKResult.
"""

from __future__ import annotations

import struct
import threading
import time

import httpx
import numpy as np
import pyarrow as pa
import pytest
from pyarrow import ipc

from services.common import keys
from services.common.messages import ServiceStats
from services.kinematics.planar2r import Planar2R
from services.stack.stack import pinn_process
from tests.bus_helpers import FAULT_STACK_ENV, ask, fault_stack
from tests.conftest import wait_until

pytestmark = [pytest.mark.e2e, pytest.mark.serial, pytest.mark.timeout(400)]

ARROW = "application/vnd.apache.arrow.stream"
CHUNK = 4096
ENV = {**FAULT_STACK_ENV, "PINNBOT_GATEWAY_INFER_CHUNK_ROWS": str(CHUNK)}
ARM = Planar2R()


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    with fault_stack(tmp_path_factory, "infer_arrow", ENV, pinn_replicas=2) as s:
        yield s


@pytest.fixture(scope="module")
def api(stack):
    with httpx.Client(base_url=stack.base_url, timeout=60) as client:
        wait_until(
            lambda: client.get("/readyz").json().get("replicas", {}).get("pinn") == ["0", "1"],
            timeout=60,
            what="both pinn replicas",
        )
        yield client


def in_reach(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    angle = rng.uniform(-np.pi, np.pi, n)
    radius = rng.uniform(ARM.r_min + 0.05, ARM.r_max - 0.05, n)
    return np.c_[radius * np.cos(angle), radius * np.sin(angle)]


def arrow_body(columns: dict, **write_options) -> bytes:
    table = pa.table(columns)
    sink = pa.BufferOutputStream()
    options = ipc.IpcWriteOptions(**write_options) if write_options else None
    with ipc.new_stream(sink, table.schema, options=options) as writer:
        writer.write_table(table)
    return sink.getvalue().to_pybytes()


def post_arrow(api, body: bytes, params: dict | None = None, accept: str = ARROW):
    return api.post(
        "/infer", content=body, params=params, headers={"content-type": ARROW, "accept": accept}
    )


def read(response) -> pa.Table:
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith(ARROW)
    return ipc.open_stream(response.content).read_all()


def joints(table: pa.Table) -> np.ndarray:
    dof = sum(1 for c in table.column_names if c.startswith("q"))
    return np.stack([table.column(f"q{i}").to_numpy() for i in range(dof)], axis=1)


def test_an_arrow_batch_answers_the_joints_of_the_json_request(api):
    targets = in_reach(3000, seed=1)
    expected = api.post("/infer", json={"targets": targets.tolist()}).json()
    table = read(post_arrow(api, arrow_body({"x": targets[:, 0], "y": targets[:, 1]})))
    meta = table.schema.metadata
    assert table.column_names == ["q0", "q1", "reachable", "position_error_m"]
    assert meta[b"model_id"].decode() == expected["model_id"] and meta[b"count"] == b"3000"
    assert meta[b"chunks"] == b"1"
    assert np.array_equal(joints(table), np.asarray(expected["joint_positions"]))
    assert table.column("reachable").to_pylist() == expected["reachable"]
    assert np.array_equal(table.column("position_error_m").to_numpy(), expected["position_error_m"])

    # float32 columns are widened; per-row seeds as the JSON batch's joint_positions would
    seeds = np.tile([0.3, -1.2], (3000, 1))
    seeded = read(
        post_arrow(
            api,
            arrow_body(
                {"x": targets[:, 0], "y": targets[:, 1], "seed0": seeds[:, 0], "seed1": seeds[:, 1]}
            ),
        )
    )
    one_pose = read(
        post_arrow(
            api,
            arrow_body({"x": targets[:, 0], "y": targets[:, 1]}),
            {"joint_positions": "0.3,-1.2"},
        )
    )
    json_seeded = api.post(
        "/infer", json={"targets": targets.tolist(), "joint_positions": [0.3, -1.2]}
    ).json()
    assert np.array_equal(joints(seeded), np.asarray(json_seeded["joint_positions"]))
    assert np.array_equal(joints(one_pose), np.asarray(json_seeded["joint_positions"]))

    # An Arrow body may ask a JSON answer, and a JSON batch an Arrow one.
    as_json = post_arrow(
        api, arrow_body({"x": targets[:10, 0], "y": targets[:10, 1]}), accept="application/json"
    )
    assert (
        as_json.status_code == 200
        and as_json.json()["joint_positions"] == expected["joint_positions"][:10]
    )
    json_as_arrow = api.post(
        "/infer", json={"targets": targets[:10].tolist()}, headers={"accept": ARROW}
    )
    assert np.array_equal(joints(read(json_as_arrow)), np.asarray(expected["joint_positions"][:10]))


def test_a_batch_of_many_chunks_is_solved_on_both_replicas_in_order(api):
    n = 10 * CHUNK + 123
    targets = in_reach(n, seed=2)
    table = read(post_arrow(api, arrow_body({"x": targets[:, 0], "y": targets[:, 1]})))
    meta = table.schema.metadata
    assert meta[b"chunks"] == b"11" and meta[b"replica"] == b"0,1", meta
    q = joints(table)
    assert q.shape == (n, 2)
    # in order: each row reaches its own target
    assert np.max(np.linalg.norm(ARM.fk(q) - targets, axis=-1)) < 1e-6
    expected = api.post("/infer", json={"targets": targets[: 3 * CHUNK].tolist()}).json()
    assert np.allclose(q[: 3 * CHUNK], expected["joint_positions"], rtol=0, atol=1e-12)


def test_single_targets_are_answered_while_a_big_batch_is_in_flight(stack, api):
    """A single target is asked and answered on the gateway's event loop (and at Zenoh's
    interactive priority): a batch of many chunks in flight on the same links holds it up
    neither there nor in Zenoh's queue."""
    n = 120 * CHUNK
    targets = in_reach(n, seed=4)
    body = arrow_body({"x": targets[:, 0], "y": targets[:, 1]})
    out: dict = {}

    def call() -> None:
        with httpx.Client(base_url=stack.base_url, timeout=120) as other:
            out["batch"] = post_arrow(other, body)

    caller = threading.Thread(target=call)
    caller.start()
    during = []
    while caller.is_alive() and len(during) < 200:
        single = api.post("/infer", json={"target": [0.5, 0.3]})
        assert single.status_code == 200, single.text
        if caller.is_alive():
            during.append(single.json()["elapsed_ms"])
    caller.join(120)
    assert joints(read(out["batch"])).shape == (n, 2)
    assert during, "the batch was answered before any single target"
    print(f"{len(during)} single targets during the batch, bus p50 {np.median(during):.1f} ms")


def _ragged() -> bytes:
    """A stream whose `y` has 4 values in a record batch of 5 rows."""
    body = arrow_body({"x": np.arange(5.0) / 10, "y": np.arange(5.0) / 10})
    messages = list(ipc.MessageReader.open_stream(pa.py_buffer(body)))
    meta = messages[1].metadata.to_pybytes()
    first = meta.find(struct.pack("<qq", 5, 0))
    second = meta.find(struct.pack("<qq", 5, 0), first + 1)
    patched = bytearray(meta)
    struct.pack_into("<q", patched, second, 4)
    at = body.find(meta)
    return body[:at] + bytes(patched) + body[at + len(meta) :]


X = np.array([0.5, 0.4, 0.3])
Y = np.array([0.3, 0.2, 0.1])
BAD = {
    "nan": (arrow_body({"x": X, "y": np.array([0.3, np.nan, 0.1])}), {}, "y", "row 1"),
    "inf seed": (
        arrow_body({"x": X, "y": Y, "seed0": [0.0, 0.0, np.inf], "seed1": [0.0] * 3}),
        {},
        "seed0",
        "row 2",
    ),
    "mistyped": (arrow_body({"x": X, "y": pa.array(["a", "b", "c"])}), {}, "y", "float64"),
    "integers": (arrow_body({"x": pa.array([1, 2, 3]), "y": Y}), {}, "x", "float64"),
    "null": (arrow_body({"x": pa.array([0.5, None, 0.3]), "y": Y}), {}, "x", "row 1 is null"),
    "ragged": (_ragged(), {}, "y", "ragged"),
    "unknown column": (arrow_body({"x": X, "y": Y, "speed": Y}), {}, "speed", "unknown column"),
    "missing y": (arrow_body({"x": X}), {}, "y", "missing"),
    "half a quaternion": (arrow_body({"x": X, "y": Y, "z": Y, "qx": X}), {}, "qy", "missing"),
    "seed gap": (arrow_body({"x": X, "y": Y, "seed1": Y}), {}, "seed0", "missing"),
    "bad quaternion": (
        arrow_body(
            {
                "x": X,
                "y": Y,
                "z": Y,
                "qx": [0.0] * 3,
                "qy": [0.0] * 3,
                "qz": [0.0] * 3,
                "qw": [1.0, 0.0, 1.0],
            }
        ),
        {},
        "qx",
        "row 1",
    ),
    "compressed": (arrow_body({"x": X, "y": Y}, compression="zstd"), {}, "body", "compressed"),
    "not arrow": (b"\x00garbage" * 10, {}, "body", "Arrow"),
    "empty": (b"", {}, "body", "empty"),
    "unknown parameter": (arrow_body({"x": X, "y": Y}), {"solutions": "3"}, "solutions", "JSON"),
    "bad joints": (
        arrow_body({"x": X, "y": Y}),
        {"joint_positions": "0.1,nan"},
        "joint_positions",
        "finite",
    ),
    "unknown robot": (
        arrow_body({"x": X, "y": Y}),
        {"robot_id": "arm9"},
        "robot_id",
        "unknown robot",
    ),
    "wrong seeds": (
        arrow_body({"x": X, "y": Y, "seed0": X, "seed1": X, "seed2": X}),
        {},
        "seed2",
        "2 joints",
    ),
    "poses on a planar arm": (
        arrow_body(
            {
                "x": X,
                "y": Y,
                "z": Y,
                "qx": [0.0] * 3,
                "qy": [0.0] * 3,
                "qz": [0.0] * 3,
                "qw": [1.0] * 3,
            }
        ),
        {},
        "z",
        "planar",
    ),
}


@pytest.mark.parametrize("case", list(BAD))
def test_every_malformed_column_is_a_422_naming_it(api, case):
    body, params, field, words = BAD[case]
    response = post_arrow(api, body, params)
    assert response.status_code == 422, response.text
    error = response.json()
    assert error["field"] == field, error
    assert words in (error.get("message") or error["detail"]), error


def binary_requests(stack) -> int:
    """Binary batches both pinn replicas have been asked so far."""
    bus = stack.session
    return sum(
        ServiceStats.model_validate_json(ask(bus, keys.stats("pinn", i))).counters.get(
            "ik_binary_requests", 0
        )
        for i in ("0", "1")
    )


def test_more_rows_than_a_binary_batch_takes_is_a_413_that_never_reaches_pinn(api, stack):
    n = 1_048_577
    body = arrow_body({"x": np.full(n, 0.5), "y": np.full(n, 0.3)})
    before = binary_requests(stack)
    for case in ("nan", "ragged", "unknown column"):
        assert post_arrow(api, BAD[case][0]).status_code == 422
    response = post_arrow(api, body)
    after = binary_requests(stack)
    assert response.status_code == 413, response.text
    assert response.json()["field"] == "body" and "1048576" in response.json()["detail"]
    assert after == before


def test_the_client_package_gives_the_same_ik_result_over_arrow_as_over_json(stack):
    from pinnbot_client import Client

    targets = in_reach(5000, seed=4)
    with Client(stack.base_url, arrow=False) as plain, Client(stack.base_url) as arrowed:
        by_json = plain.infer(targets)
        by_arrow = arrowed.infer(targets)  # ≥ 4,096 rows, pyarrow here: Arrow
        small = arrowed.infer(targets[:100])  # JSON
    assert by_arrow.requests == 1 and by_arrow.raw_position_error_m is None
    assert small.raw_position_error_m is not None  # the JSON path's extra diagnostic
    assert np.array_equal(by_arrow.joint_positions, by_json.joint_positions)
    assert np.array_equal(by_arrow.reachable, by_json.reachable)
    assert np.array_equal(by_arrow.position_error_m, by_json.position_error_m)
    assert np.array_equal(by_arrow.world_targets, by_json.world_targets)
    assert by_arrow.model_id == by_json.model_id and by_arrow.orientation_error_rad is None


def test_a_replica_killed_mid_batch_leaves_no_hole(api, stack):
    """Last: replica 1 stays dead."""
    n = 120 * CHUNK
    targets = in_reach(n, seed=5)
    body = arrow_body({"x": targets[:, 0], "y": targets[:, 1]})
    out: dict = {}

    def call() -> None:
        out["response"] = post_arrow(api, body)

    caller = threading.Thread(target=call)
    caller.start()
    time.sleep(0.25)
    stack.kill(pinn_process("1"))
    caller.join(120)
    response = out["response"]
    if response.status_code == 503:  # every replica gone: said, not a partial answer
        assert "pinn" in response.text
        return
    print("answered by", read(response).schema.metadata[b"replica"])
    q = joints(read(response))
    assert q.shape == (n, 2)
    assert np.max(np.linalg.norm(ARM.fk(q) - targets, axis=-1)) < 1e-6
