"""Transport tier: CNN locator jobs in the pinn service's job runner (a real training worker
process), with a perception node on the same loopback router serving what they make.

A tiny job (a few hundred images, seconds of training) is enough here: what is tested is the job
(progress, store, current, the notice, cancel, failure), not the locator's quality.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import pytest

from services.common import keys
from services.common.bus import open_session
from services.common.messages import (
    JobProgress,
    JobSubmit,
    LocatorState,
    LocatorTrainConfig,
    TrainConfig,
)
from services.common.runtime import ServiceRuntime
from services.perception import store
from services.perception.config import PerceptionSettings
from services.perception.node import run as run_perception
from services.pinn.config import PinnSettings
from services.pinn.node import PinnNode
from tests.conftest import wait_until
from tests.perception.test_node import start_in_thread, stop_thread
from tests.pinn.test_jobs import Progress, seeded_registry  # noqa: F401 - the fixture
from tests.pinn.test_node import query

pytestmark = [pytest.mark.transport, pytest.mark.timeout(180)]

TINY = LocatorTrainConfig(
    scenario="objects", n_images=200, seconds=4.0, n_calibration=20, n_check=20, batch=16
)


def untrained_locator(root: Path) -> str:
    """A stored, current locator that finds nothing (an untrained network: presence ~0.02)."""
    from services.perception.cnn import LocatorNet
    from services.perception.dataset import DatasetConfig, intrinsics_for

    meta = {"intrinsics": intrinsics_for(DatasetConfig()).model_dump(), "threshold": 0.5}
    return store.save(root, LocatorNet(), meta, 128)


@pytest.fixture(scope="module")
def seeded_locators(tmp_path_factory) -> tuple[Path, str]:
    root = tmp_path_factory.mktemp("locators-seed") / "locators"
    return root, untrained_locator(root)


@pytest.fixture
def stack(seeded_registry, seeded_locators, tmp_path, router_endpoint, client_settings):  # noqa: F811
    """pinn (jobs) and perception (`locator=cnn`) on one data dir, one router."""
    shutil.copytree(seeded_registry[0], tmp_path / "models")
    shutil.copytree(seeded_locators[0], tmp_path / "locators")
    settings = PinnSettings(
        zenoh_connect=[router_endpoint], data_dir=tmp_path, bootstrap=False, cancel_grace_s=3.0
    )
    perception = PerceptionSettings(
        **{**client_settings.model_dump(), "instance": "t"}, locator="cnn", data_dir=tmp_path
    )
    handles = start_in_thread(run_perception, perception)
    try:
        with (
            open_session(settings) as s,
            ServiceRuntime(s, "pinn") as runtime,
            PinnNode(s, runtime, settings) as pinn,
        ):
            yield pinn, tmp_path
    finally:
        stop_thread(*handles)


def submit(session, job_id: str, locator: LocatorTrainConfig, deploy: bool = True):
    body = JobSubmit(
        job_id=job_id, config=TrainConfig(), deploy=deploy, locator=locator
    ).model_dump(mode="json")
    return query(session, keys.pinn_jobs("submit"), body)


def locator_state(session) -> LocatorState | None:
    """Perception's locator state; None while its queryable does not answer yet (a loaded
    machine can take longer than one query's timeout to start it: the callers poll)."""
    try:
        body, err = query(session, keys.perception_locator("arm0"))
    except AssertionError:  # no reply
        return None
    assert err is None, err
    return LocatorState.model_validate_json(body)


def test_a_locator_job_reports_progress_stores_a_current_locator_and_perception_serves_it(
    stack, session, seeded_locators
):
    _, data_dir = stack
    _, first = seeded_locators
    assert (
        wait_until(lambda: locator_state(session), what="perception's locator state").locator_id
        == first
    )
    progress = Progress(session)
    time.sleep(0.3)  # the subscription reaches the router
    try:
        body, err = submit(session, "loc-ok", TINY)
        assert err is None and JobProgress.model_validate_json(body).status == "queued"
        final = wait_until(lambda: progress.final("loc-ok"), timeout=120, what="the job's end")
    finally:
        progress.close()
    assert final.status == "succeeded", final.error
    assert final.model_id and final.model_id != first and final.progress == 1.0
    assert {"threshold", "detection_rate", "false_positive_rate", "steps"} <= set(final.metrics)
    seen = progress.by_job["loc-ok"]
    assert seen[0].status == "queued" and {p.status for p in seen[1:-1]} == {"running"}
    fractions = [p.progress for p in seen]
    assert fractions == sorted(fractions) and len({round(f, 2) for f in fractions}) >= 10
    # Stored where perception finds it, current, and loadable (hashes checked).
    assert store.current(data_dir / "locators") == final.model_id
    assert (
        store.verified(data_dir / "locators", final.model_id)[0]["metrics"]["threshold"]
        == final.metrics["threshold"]
    )
    # The running perception took it up from the notice, without a restart.
    state = wait_until(
        lambda: (s := locator_state(session)) is not None and s.locator_id == final.model_id and s,
        timeout=10,
        what="the new locator served",
    )
    assert (
        state.kind == "cnn" and state.reloads == 1 and state.threshold == final.metrics["threshold"]
    )


def test_a_locator_job_without_deploy_stores_it_but_changes_nothing_served(
    stack, session, seeded_locators
):
    _, data_dir = stack
    _, first = seeded_locators
    progress = Progress(session)
    time.sleep(0.3)
    try:
        assert (
            submit(
                session,
                "loc-kept",
                TINY.model_copy(update={"n_images": 100, "seconds": 1.0}),
                deploy=False,
            )[1]
            is None
        )
        final = wait_until(lambda: progress.final("loc-kept"), timeout=120, what="the job's end")
    finally:
        progress.close()
    assert final.status == "succeeded", final.error
    assert (data_dir / "locators" / final.model_id / "model.onnx").is_file()
    assert store.current(data_dir / "locators") == first
    time.sleep(0.5)
    assert locator_state(session).locator_id == first


def test_a_running_locator_job_is_cancelled_within_the_grace(stack, session, seeded_locators):
    _, data_dir = stack
    progress = Progress(session)
    time.sleep(0.3)
    try:
        assert submit(session, "loc-long", TINY.model_copy(update={"seconds": 300.0}))[1] is None
        wait_until(
            lambda: any(p.loss is not None for p in progress.by_job.get("loc-long", [])),
            timeout=60,
            what="the training",
        )
        started = time.monotonic()
        body, err = query(session, keys.pinn_jobs("cancel"), {"job_id": "loc-long"}, timeout=10)
        assert err is None and JobProgress.model_validate_json(body).status == "cancelled"
        assert time.monotonic() - started < 5
        assert (
            wait_until(
                lambda: progress.final("loc-long"), timeout=5, what="the final publication"
            ).status
            == "cancelled"
        )
    finally:
        progress.close()
    assert store.current(data_dir / "locators") == seeded_locators[1]
    assert sorted(p.name for p in (data_dir / "locators").iterdir() if p.is_dir()) == [
        seeded_locators[1]
    ]


def test_a_locator_job_that_cannot_store_fails_with_the_reason(stack, session):
    _, data_dir = stack
    shutil.rmtree(data_dir / "locators")
    (data_dir / "locators").write_text("not a folder")
    progress = Progress(session)
    time.sleep(0.3)
    try:
        assert (
            submit(session, "loc-bad", TINY.model_copy(update={"n_images": 64, "seconds": 0.5}))[1]
            is None
        )
        final = wait_until(lambda: progress.final("loc-bad"), timeout=120, what="the job's end")
    finally:
        progress.close()
    assert final.status == "failed" and final.model_id is None
    assert "locators" in final.error and "Error" in final.error, final.error
    body, _ = query(session, keys.pinn_jobs("list"))
    assert {p["job_id"]: p["status"] for p in json.loads(body)} == {"loc-bad": "failed"}
