"""Transport tier: training jobs through the pinn node — progress in order, deploy on success,
cancel, the queue, errors — with IK answers flowing while a job trains (the worker is a process).
"""

from __future__ import annotations

import json
import shutil
import threading
import time
from pathlib import Path

import pytest

from services.common import keys
from services.common.bus import open_session
from services.common.messages import (
    IKResponse,
    JobProgress,
    JobSubmit,
    TrainConfig,
    WorkspaceDataset,
)
from services.common.runtime import ServiceRuntime
from services.pinn.config import PinnSettings
from services.pinn.node import PinnNode, registry_root
from tests.conftest import wait_until
from tests.pinn.test_node import ik, query, tiny_model_ids, wait_for_ik

pytestmark = pytest.mark.transport

TINY = TrainConfig(dataset=WorkspaceDataset(n_train=256, n_eval=64), epochs=40, hidden=16, layers=2)
LONG = TrainConfig(
    dataset=WorkspaceDataset(n_train=256, n_eval=64), epochs=100_000, hidden=16, layers=2
)


@pytest.fixture(scope="module")
def seeded_registry(tmp_path_factory) -> tuple[Path, str]:
    from services.pinn.registry import Registry

    root = registry_root(tmp_path_factory.mktemp("jobs-seed"))
    (model_id,) = tiny_model_ids(root, 1)
    Registry(root).deploy("arm0", model_id)
    return root, model_id


@pytest.fixture
def node(seeded_registry, tmp_path, router_endpoint):
    seed_root, model_id = seeded_registry
    shutil.copytree(seed_root, registry_root(tmp_path))
    settings = PinnSettings(
        zenoh_connect=[router_endpoint], data_dir=tmp_path, bootstrap=False, cancel_grace_s=3.0
    )
    with (
        open_session(settings) as s,
        ServiceRuntime(s, "pinn") as runtime,
        PinnNode(s, runtime, settings) as pinn,
    ):
        yield pinn, runtime, model_id


class Progress:
    """Every JobProgress publication, by job, in arrival order."""

    def __init__(self, session) -> None:
        self.by_job: dict[str, list[JobProgress]] = {}
        self._sub = session.declare_subscriber(keys.pinn_job_progress("*"), self._on)

    def _on(self, sample) -> None:
        p = JobProgress.model_validate_json(sample.payload.to_bytes())
        self.by_job.setdefault(p.job_id, []).append(p)

    def final(self, job_id: str) -> JobProgress | None:
        seen = self.by_job.get(job_id, [])
        return (
            seen[-1] if seen and seen[-1].status in ("succeeded", "failed", "cancelled") else None
        )

    def close(self) -> None:
        self._sub.undeclare()


def submit(session, job_id: str, config: TrainConfig, deploy: bool = False):
    body = JobSubmit(job_id=job_id, config=config, deploy=deploy).model_dump(mode="json")
    return query(session, keys.pinn_jobs("submit"), body)


def test_a_job_streams_progress_in_order_deploys_and_ik_keeps_answering(
    node, session, router_endpoint
):
    pinn, _runtime, first_model = node
    wait_for_ik(session)
    progress = Progress(session)
    time.sleep(0.3)  # the subscription reaches the router

    answers: list[tuple[float, float, IKResponse]] = []
    stop = threading.Event()

    def hammer() -> None:
        with open_session(PinnSettings(zenoh_connect=[router_endpoint])) as s2:
            while not stop.is_set():
                t0 = time.perf_counter()
                a = ik(s2, {"targets": [[0.4, 0.4]]})
                answers.append((time.time(), time.perf_counter() - t0, a))
                time.sleep(0.005)

    thread = threading.Thread(target=hammer)
    thread.start()
    try:
        body, err = submit(session, "job-ok", TINY, deploy=True)
        assert err is None and JobProgress.model_validate_json(body).status == "queued"
        final = wait_until(lambda: progress.final("job-ok"), timeout=60, what="the job's end")
    finally:
        stop.set()
        thread.join()
        progress.close()

    assert final.status == "succeeded", final.error
    assert final.model_id and final.model_id != first_model and final.progress == 1.0
    assert final.metrics and "rmse_deg" in final.metrics
    assert final.plots and all(name.endswith(".png") for name in final.plots)
    seen = progress.by_job["job-ok"]
    statuses = [p.status for p in seen]
    assert (
        statuses[0] == "queued"
        and statuses[-1] == "succeeded"
        and set(statuses[1:-1]) == {"running"}
    )
    epochs = [p.epoch for p in seen]
    assert (
        epochs == sorted(epochs) and len(seen) >= 20
    )  # at least every 1 % (plus the status changes)
    assert [p.progress for p in seen] == sorted(p.progress for p in seen)

    # Deployed on success, hot: the node answers from the new model.
    assert pinn.deployed("arm0") == final.model_id
    assert ik(session, {"targets": [[0.4, 0.4]]}).model_id == final.model_id
    # IK answered throughout the training, from the worker's start to its end.
    running = [p.stamp for p in seen if p.status == "running"]
    during = [(rtt, a) for t, rtt, a in answers if running[0] <= t <= running[-1]]
    assert len(during) >= 10 and all(a.ok for _, a in during)
    # Not blocked by the training: the typical answer is quick, and none waited anything like
    # the training's length (a shared 2-core machine can stall one call for a few tenths).
    rtts = sorted(rtt for rtt, _ in during)
    assert rtts[len(rtts) // 2] < 0.1
    assert rtts[-1] < min(2.0, (running[-1] - running[0]) / 3)


def test_cancel_stops_the_running_job_and_the_queue_moves_on(node, session):
    pinn, _runtime, first_model = node
    wait_for_ik(session)
    progress = Progress(session)
    time.sleep(0.3)
    try:
        assert submit(session, "job-long", LONG)[1] is None
        assert submit(session, "job-next", TINY)[1] is None
        assert submit(session, "job-dropped", TINY)[1] is None
        wait_until(
            lambda: any(p.epoch > 0 for p in progress.by_job.get("job-long", [])),
            timeout=30,
            what="the long job to train",
        )
        status, _ = query(session, keys.pinn_jobs("status"), {"job_id": "job-next"})
        assert JobProgress.model_validate_json(status).status == "queued"  # one job at a time

        # A queued job is cancelled at once; the running one stops and reports cancelled.
        body, err = query(session, keys.pinn_jobs("cancel"), {"job_id": "job-dropped"})
        assert err is None and JobProgress.model_validate_json(body).status == "cancelled"
        t0 = time.monotonic()
        body, err = query(session, keys.pinn_jobs("cancel"), {"job_id": "job-long"}, timeout=10)
        assert err is None and JobProgress.model_validate_json(body).status == "cancelled"
        assert time.monotonic() - t0 < 5
        assert (
            wait_until(
                lambda: progress.final("job-long"), timeout=5, what="the final publication"
            ).status
            == "cancelled"
        )
        assert pinn.deployed("arm0") == first_model  # a cancelled job deploys nothing

        # The queue moves on to the next job (and skips the cancelled one).
        wait_until(
            lambda: any(p.status == "running" for p in progress.by_job.get("job-next", [])),
            timeout=30,
            what="the next job",
        )
        body, err = query(session, keys.pinn_jobs("cancel"), {"job_id": "job-next"}, timeout=10)
        assert JobProgress.model_validate_json(body).status == "cancelled"
        assert [p.status for p in progress.by_job["job-dropped"]] == ["queued", "cancelled"]
    finally:
        progress.close()

    body, _ = query(session, keys.pinn_jobs("list"))
    listed = {p["job_id"]: p["status"] for p in json.loads(body)}
    assert listed == {"job-long": "cancelled", "job-next": "cancelled", "job-dropped": "cancelled"}


def test_job_verbs_refuse_bad_requests_with_the_field(node, session):
    _pinn, runtime, _ = node
    wait_for_ik(session)
    _, err = query(session, keys.pinn_jobs("status"), {"job_id": "nope"})
    assert err["status"] == 404 and err["field"] == "job_id"
    _, err = query(session, keys.pinn_jobs("cancel"), {"job_id": "nope"})
    assert err["status"] == 404 and err["field"] == "job_id"
    _, err = query(session, keys.pinn_jobs("submit"), {"job_id": "j1", "config": {"epochs": -5}})
    assert err["status"] == 422 and err["field"] == "config.epochs"
    assert submit(session, "j2", TINY)[1] is None
    _, err = submit(session, "j2", TINY)
    assert err["status"] == 409 and err["field"] == "job_id"
    assert runtime.drops.snapshot().get("jobs", 0) == 1
