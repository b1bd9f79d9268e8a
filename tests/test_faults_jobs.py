"""Fault suite, training jobs: the real embedded stack (router + five services as processes,
real uvicorn), one stack for the module.

- SIGKILL of the gateway while a `POST /train` job runs, restarted at
  once or only after the job ended: `GET /train/{id}` turns truthful (what pinn's own job list
  says), the job ends succeeded with its model, every job listed before is still listed, no model
  folder is half-written, and the model deployed before is still the one deployed and serving IK.
- SIGKILL of pinn while a job runs: its worker (in pinn's process group) dies with it, and after
  the restart the job is failed with the reason; a half-written folder an earlier killed worker
  left is swept; the deployed model stays deployed and serving.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import time
from pathlib import Path

import httpx
import pytest

from services.common import keys
from services.common.messages import JobProgress
from tests.bus_helpers import (
    FAULT_STACK_ENV,
    ask,
    children_of,
    fault_stack,
    http_status,
    proc_alive,
)
from tests.conftest import wait_until

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(240)]

STACK_ENV = {**FAULT_STACK_ENV, "PINNBOT_PINN_TRAIN_NICE": "0", "PINNBOT_GATEWAY_JOB_POLL_S": "0.5"}
LINE = {"kind": "line", "n_train": 30, "n_eval": 40, "n_collocation": 64}
LONG_JOB = {"dataset": LINE, "epochs": 6000, "hidden": 16, "layers": 2, "deploy": False}
"""About 5–15 s of training here: long enough to be running across a gateway restart."""
TERMINAL = ("succeeded", "failed", "cancelled")
TIMES: dict[str, list[float]] = {}


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    with fault_stack(
        tmp_path_factory, "faults_jobs", STACK_ENV, times=TIMES, times_title="job fault times (s)"
    ) as s:
        yield s


def _job(api, job_id: str) -> dict | None:
    try:
        r = api.get(f"/train/{job_id}")
    except httpx.HTTPError:
        return None
    return r.json() if r.status_code == 200 else None


def _wait_job(api, job_id: str, done, timeout: float, what: str) -> dict:
    return wait_until(
        lambda: (j := _job(api, job_id)) and done(j) and j, timeout=timeout, interval=0.1, what=what
    )


def _pinn_jobs(bus) -> dict[str, JobProgress]:
    """pinn's own view of its jobs, over Zenoh (not through the gateway)."""
    return {
        p.job_id: p
        for p in (
            JobProgress.model_validate(j)
            for j in json.loads(ask(bus, keys.pinn_jobs("list"), timeout=5))
        )
    }


def _deployed(api, models_dir: Path) -> str:
    """The model deployed for arm0, as the gateway and deployments.json both say (asserted equal)."""
    served = api.get("/models").json()
    on_disk = json.loads((models_dir / "deployments.json").read_text())["arm0"]
    listed = served.get("deployed", {}).get("arm0")
    assert listed == on_disk, (served.get("deployed"), on_disk)
    assert [m["model_id"] for m in served["models"] if m["deployed"]] == [on_disk]
    return on_disk


def _assert_registry_intact(models_dir: Path) -> None:
    """Every model folder whole (model.json + weights whose sha256 the JSON names), nothing half-written."""
    leftovers = [p.name for p in models_dir.iterdir() if p.name.startswith(".tmp-")]
    assert not leftovers, f"half-written model folders: {leftovers}"
    folders = [p for p in models_dir.iterdir() if p.is_dir() and p.name.startswith("m-")]
    assert folders
    for folder in folders:
        meta = json.loads((folder / "model.json").read_text())
        assert meta["model_id"] == folder.name
        weights = (folder / "model.safetensors").read_bytes()
        assert hashlib.sha256(weights).hexdigest() == meta["weights"]["sha256"], folder.name


def _assert_ik_served_by(api, model_id: str) -> None:
    r = api.post("/infer", json={"target": [0.5, 0.3]})
    assert r.status_code == 200, r.text
    assert r.json()["model_id"] == model_id


def _start_long_job(api, bus) -> tuple[str, dict]:
    submitted = api.post("/train", json=LONG_JOB)
    assert submitted.status_code == 202, submitted.text
    job_id = submitted.json()["job_id"]
    running = _wait_job(
        api,
        job_id,
        lambda j: j["status"] == "running" and j["epoch"] > 0,
        timeout=30,
        what="the job running",
    )
    assert _pinn_jobs(bus)[job_id].status == "running"
    return job_id, running


@pytest.mark.parametrize("restart_when", ["at_once", "after_the_job_ended"])
def test_gateway_killed_mid_job_comes_back_with_every_job_truthful(stack, bus, api, restart_when):
    models_dir = stack.data_dir / "models"
    deployed_before = _deployed(api, models_dir)
    listed_before = {j["job_id"]: j for j in api.get("/train").json()["jobs"]}
    job_id, running = _start_long_job(api, bus)

    stack.kill("gateway", signal.SIGKILL)
    wait_until(lambda: not stack.alive("gateway"), timeout=10, what="the gateway to die")
    wait_until(lambda: http_status(api, "/healthz") == 0, timeout=10, what="HTTP to be gone")
    # The worker runs in pinn, not in the gateway: the job goes on without it.
    wait_until(
        lambda: _pinn_jobs(bus)[job_id].epoch > running["epoch"],
        timeout=10,
        what="pinn's job moving on",
    )
    if restart_when == "after_the_job_ended":
        # Its final publication goes to nobody: only the reconciliation can learn the end.
        wait_until(
            lambda: _pinn_jobs(bus)[job_id].status in TERMINAL,
            timeout=120,
            interval=0.2,
            what="pinn's job to end",
        )

    t_restart = time.monotonic()
    stack.restart("gateway")
    wait_until(
        lambda: http_status(api, "/healthz") == 200,
        timeout=30,
        interval=0.05,
        what="the gateway back",
    )

    def truthful() -> bool:
        record, truth = _job(api, job_id), _pinn_jobs(bus)[job_id]
        if record is None or record["status"] != truth.status:
            return False
        # Running: the store follows pinn's epochs again (not the epoch it saw before the kill).
        return truth.status in TERMINAL or record["epoch"] > running["epoch"]

    wait_until(truthful, timeout=30, interval=0.05, what="GET /train/{id} to agree with pinn")
    TIMES.setdefault(f"gateway restart → job status truthful ({restart_when})", []).append(
        time.monotonic() - t_restart
    )

    final = _wait_job(
        api, job_id, lambda j: j["status"] in TERMINAL, timeout=120, what="the job to end"
    )
    truth = _pinn_jobs(bus)[job_id]
    assert (
        (final["status"], final["model_id"])
        == (truth.status, truth.model_id)
        == ("succeeded", truth.model_id)
    )
    assert final["error"] is None and final["progress"] == 1.0 and final["metrics"]
    assert (models_dir / final["model_id"] / "model.json").is_file()
    listed_after = {j["job_id"]: j for j in api.get("/train").json()["jobs"]}
    assert set(listed_before) | {job_id} <= set(listed_after)
    for old_id, old in listed_before.items():
        if old["status"] in TERMINAL:  # a finished job stays exactly as it ended
            assert {k: listed_after[old_id][k] for k in ("status", "model_id", "error")} == {
                k: old[k] for k in ("status", "model_id", "error")
            }
    _assert_registry_intact(models_dir)
    # The job did not ask to deploy: the model deployed before still serves.
    assert _deployed(api, models_dir) == deployed_before != final["model_id"]
    _assert_ik_served_by(api, deployed_before)


def test_pinn_killed_mid_job_fails_the_job_with_the_reason(stack, bus, api):
    models_dir = stack.data_dir / "models"
    deployed_before = _deployed(api, models_dir)
    # What a worker killed in the middle of a save (in an earlier life of pinn) leaves behind.
    leftover = models_dir / ".tmp-m-20000101T000000000000Z-deadbeef"
    leftover.mkdir()
    (leftover / "model.safetensors").write_bytes(b"\x00" * 100)
    old = time.time() - 120
    os.utime(leftover / "model.safetensors", (old, old))
    os.utime(leftover, (old, old))

    job_id, _ = _start_long_job(api, bus)
    pinn_pid = stack.pids["pinn"]
    workers = children_of(pinn_pid)
    assert workers, "pinn runs the job in a worker process"
    stack.kill("pinn", signal.SIGKILL)  # the group: pinn and its worker
    wait_until(lambda: not stack.alive("pinn"), timeout=10, what="pinn to die")
    wait_until(
        lambda: not any(proc_alive(w) for w in workers),
        timeout=10,
        what="the worker to die with pinn",
    )

    t_restart = time.monotonic()
    stack.restart("pinn")
    failed = _wait_job(
        api,
        job_id,
        lambda j: j["status"] in TERMINAL,
        timeout=90,
        what="the job to end after pinn's restart",
    )
    TIMES.setdefault("pinn restart → job failed", []).append(time.monotonic() - t_restart)
    assert failed["status"] == "failed", failed
    assert failed["error"] and "vanished" in failed["error"], failed["error"]
    assert failed["model_id"] is None
    # The truth as pinn has it: the new pinn process never heard of the job.
    assert job_id not in _pinn_jobs(bus)
    stack.wait_ready(timeout=90)
    _assert_registry_intact(models_dir)  # the leftover was swept at start
    assert _deployed(api, models_dir) == deployed_before
    _assert_ik_served_by(api, deployed_before)
    # And pinn still trains: the job runner is not wedged by the dead worker.
    follow_up = api.post("/train", json={**LONG_JOB, "epochs": 200})
    assert follow_up.status_code == 202, follow_up.text
    done = _wait_job(
        api,
        follow_up.json()["job_id"],
        lambda j: j["status"] in TERMINAL,
        timeout=60,
        what="a new job to end",
    )
    assert done["status"] == "succeeded", done
    _assert_registry_intact(models_dir)
