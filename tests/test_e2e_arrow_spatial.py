"""End to end with a spatial arm (the KUKA iiwa, `PINNBOT_ARM=kuka_iiwa`): `POST /infer` with an
Arrow body of tool poses answers the joints of the JSON request of the same poses (each alone,
and with one current pose for all, or as an aim), with `orientation_error_rad`; a model that
solves full poses refuses positions without orientation naming `qx`.

The Arrow requests are written by hand (the gateway's binary contract: its columns, the seed
columns, the 422s); the JSON ones they are checked against go through the client (`arrow=False`).
"""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import numpy as np
import pyarrow as pa
import pytest
from pinnbot_client import Client, IKResult
from pyarrow import ipc

from services.kinematics.rotations import matrix_quaternion
from services.stack.stack import EmbeddedStack
from tests.conftest import free_port

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(300)]

ARROW = "application/vnd.apache.arrow.stream"
NAMES = ("x", "y", "z", "qx", "qy", "qz", "qw")


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    root = tmp_path_factory.mktemp("e2e-arrow-kuka")
    env = {
        "PINNBOT_ARM": "kuka_iiwa",
        "PINNBOT_PINN_BOOTSTRAP_SPATIAL_S": "8",
        "PINNBOT_PINN_TRAIN_NICE": "0",
    }
    with EmbeddedStack(
        router_port=free_port(),
        http_port=free_port(),
        data_dir=root / "data",
        log_dir=root / "logs",
        env=env,
    ) as s:
        s.wait_ready(timeout=150)
        yield s


@pytest.fixture(scope="module")
def json_client(stack) -> Iterator[Client]:
    with Client(stack.base_url, timeout=120, arrow=False) as client:
        yield client


@pytest.fixture(scope="module")
def poses(stack) -> np.ndarray:
    """(300, 7) reachable tool poses of the served arm: FK of random joints within its limits."""
    from services.pinn.node import registry_root
    from services.pinn.registry import Registry
    from services.pinn.serving import ServedModels

    models = ServedModels(Registry(registry_root(stack.data_dir)))
    ik = models.solver(models.registry.deployed("arm0")).ik
    q = np.random.default_rng(7).uniform(ik.lower, ik.upper, (300, ik.dof))
    return np.array([[*p[:3, 3], *matrix_quaternion(p[:3, :3])] for p in ik.fk_batch(q)])


def post_arrow(stack, columns: dict, params: dict | None = None):
    table = pa.table(columns)
    sink = pa.BufferOutputStream()
    with ipc.new_stream(sink, table.schema) as writer:
        writer.write_table(table)
    return httpx.post(
        f"{stack.base_url}/infer",
        content=sink.getvalue().to_pybytes(),
        params=params,
        headers={"content-type": ARROW, "accept": ARROW},
        timeout=120,
    )


def table_of(response) -> pa.Table:
    assert response.status_code == 200, response.text
    return ipc.open_stream(response.content).read_all()


def joints(table: pa.Table) -> np.ndarray:
    return np.stack([table.column(f"q{i}").to_numpy() for i in range(7)], axis=1)


@pytest.mark.parametrize("n", [5, 300])  # the one-by-one path (≤ 8 poses) and the batch path
def test_arrow_poses_answer_the_joints_of_the_json_request(stack, json_client, poses, n):
    rows = poses[:n]
    expected: IKResult = json_client.infer(rows)
    table = table_of(post_arrow(stack, {k: rows[:, i] for i, k in enumerate(NAMES)}))
    assert table.column_names[-3:] == ["reachable", "position_error_m", "orientation_error_rad"]
    assert np.array_equal(joints(table), expected.joint_positions)
    assert table.column("reachable").to_pylist() == expected.reachable.tolist()
    assert np.array_equal(
        table.column("orientation_error_rad").to_numpy(), expected.orientation_error_rad
    )
    assert np.mean(expected.reachable) > 0.9


def test_one_current_pose_and_an_aim_as_in_json(stack, json_client, poses):
    rows = poses[:40]
    current = [0.1, 0.4, -0.2, -1.2, 0.1, 0.8, 0.0]
    columns = {k: rows[:, i] for i, k in enumerate(NAMES)}
    for extra, params in (
        ({"joint_positions": current}, {"joint_positions": ",".join(map(str, current))}),
        ({"aim": True}, {"aim": "true"}),
    ):
        expected = json_client.infer(rows, **extra)
        table = table_of(post_arrow(stack, columns, params))
        assert np.array_equal(joints(table), expected.joint_positions), params
    seeds = {f"seed{j}": np.full(40, v) for j, v in enumerate(current)}
    seeded = table_of(post_arrow(stack, {**columns, **seeds}))
    by_query = table_of(
        post_arrow(stack, columns, {"joint_positions": ",".join(map(str, current))})
    )
    assert np.array_equal(joints(seeded), joints(by_query))


def test_positions_without_orientation_are_refused_naming_qx(stack, poses):
    response = post_arrow(stack, {k: poses[:10, i] for i, k in enumerate(NAMES[:3])})
    assert response.status_code == 422 and response.json()["field"] == "qx", response.text
    planar = post_arrow(stack, {"x": poses[:3, 0], "y": poses[:3, 1]})
    assert planar.status_code == 422 and planar.json()["field"] == "z", planar.text
