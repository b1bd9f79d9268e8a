"""Unit tier: the job runner against a scripted worker process, for the orders of events a real
trainer produces only by chance (its result racing a cancel)."""

from __future__ import annotations

import stat
import sys
import textwrap
import threading

from services.common.messages import JobProgress, JobSubmit, TrainConfig, WorkspaceDataset
from services.pinn.jobs import JobRunner

SUBMIT = JobSubmit(
    job_id="job-raced",
    config=TrainConfig(dataset=WorkspaceDataset(n_train=256, n_eval=64), epochs=1),
    deploy=True,
)


def scripted_worker(tmp_path, body: str):
    """An executable the runner starts as its 'python': it ignores the `-m job_worker` arguments,
    reads the job line, then runs `body` (with `sys` and `json` imported)."""
    script = tmp_path / "worker"
    script.write_text(
        f"#!{sys.executable}\nimport json, sys\nsys.stdin.readline()\n" + textwrap.dedent(body)
    )
    script.chmod(script.stat().st_mode | stat.S_IXUSR)
    return str(script)


def test_a_result_that_arrives_after_the_cancel_ends_the_job_cancelled_and_undeployed(tmp_path):
    # The worker stores its model just as the cancel reaches it: it reads the cancel line, then
    # still reports success (its last check came before the line).
    worker = scripted_worker(
        tmp_path,
        """
        sys.stdin.readline()
        print(json.dumps({"event": "succeeded", "model_id": "m-stored", "metrics": {}}), flush=True)
        """,
    )
    published: list[JobProgress] = []
    deployed: list[str] = []
    running = threading.Event()

    def publish(progress: JobProgress) -> None:
        published.append(progress)
        if progress.status == "running":
            running.set()

    with JobRunner(
        tmp_path / "models",
        publish,
        lambda submit, model_id: deployed.append(model_id),
        python=worker,
        cancel_grace_s=10.0,
    ) as runner:
        runner.submit(SUBMIT)
        assert running.wait(10)
        runner.cancel(SUBMIT.job_id)
        final = runner.wait(SUBMIT.job_id, timeout=10)

    assert final.status == "cancelled"
    assert final.model_id == "m-stored"  # what the worker stored is named, not hidden
    assert deployed == []  # a cancelled job deploys nothing
    assert published[-1].status == "cancelled"


def test_a_result_without_a_cancel_is_deployed(tmp_path):
    worker = scripted_worker(
        tmp_path,
        """
        print(json.dumps({"event": "succeeded", "model_id": "m-new", "metrics": {}}), flush=True)
        """,
    )
    deployed: list[str] = []
    with JobRunner(
        tmp_path / "models", lambda p: None, lambda s, m: deployed.append(m), python=worker
    ) as runner:
        runner.submit(SUBMIT)
        final = runner.wait(SUBMIT.job_id, timeout=10)
    assert final.status == "succeeded" and final.model_id == "m-new"
    assert deployed == ["m-new"]
