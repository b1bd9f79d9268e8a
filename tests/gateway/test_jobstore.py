"""Pure core: the job store keeps every job across reopening and never rewinds one."""

from __future__ import annotations

import sqlite3
import threading

import pytest

from services.common.messages import JobProgress
from services.gateway.jobstore import JobStore


def progress(
    job_id: str, status: str = "running", epoch: int = 0, p: float = 0.0, **kw
) -> JobProgress:
    return JobProgress(job_id=job_id, status=status, epoch=epoch, progress=p, **kw)


@pytest.fixture
def store(tmp_path):
    with JobStore(tmp_path / "jobs.sqlite") as s:
        yield s


def test_database_is_in_wal_mode(tmp_path, store):
    with sqlite3.connect(tmp_path / "jobs.sqlite") as db:
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_jobs_are_listed_newest_first_and_survive_reopening(tmp_path):
    path = tmp_path / "jobs.sqlite"
    with JobStore(path) as s:
        for i in range(3):
            s.create(f"job{i}", "arm0", {"epochs": i}, now=100.0 + i)
        s.apply(progress("job1", "running", epoch=5, p=0.5, loss=0.25))
    with JobStore(path) as s:
        jobs = s.list()
        assert [j.job_id for j in jobs] == ["job2", "job1", "job0"]
        job1 = s.get("job1")
        assert (job1.status, job1.epoch, job1.progress, job1.loss, job1.request) == (
            "running",
            5,
            0.5,
            0.25,
            {"epochs": 1},
        )
        assert [j.job_id for j in s.active()] == ["job0", "job1", "job2"]


def test_duplicate_job_id_is_refused(store):
    store.create("a", "arm0", {})
    with pytest.raises(KeyError):
        store.create("a", "arm0", {})


def test_stale_updates_never_rewind_a_job(store):
    store.create("a", "arm0", {})
    store.apply(progress("a", "running", epoch=10, p=0.1))
    store.apply(progress("a", "running", epoch=5, p=0.05))  # older publication arriving late
    store.apply(progress("a", "queued"))
    assert (store.get("a").status, store.get("a").epoch) == ("running", 10)
    store.apply(
        progress(
            "a",
            "succeeded",
            epoch=100,
            p=1.0,
            model_id="m1",
            metrics={"rmse_m": 0.01},
            plots=["loss.png"],
        )
    )
    store.apply(progress("a", "running", epoch=99, p=0.99))
    store.mark_failed("a", "too late")
    a = store.get("a")
    assert (a.status, a.model_id, a.metrics, a.plots, a.error) == (
        "succeeded",
        "m1",
        {"rmse_m": 0.01},
        ["loss.png"],
        None,
    )


def test_mark_failed_records_the_reason_once(store):
    store.create("a", "arm0", {})
    failed = store.mark_failed("a", "worker vanished")
    assert (failed.status, failed.error) == ("failed", "worker vanished")
    assert store.mark_failed("missing", "x") is None
    assert store.counts_by_status() == {
        "queued": 0,
        "running": 0,
        "succeeded": 0,
        "failed": 1,
        "cancelled": 0,
    }


def test_event_log_is_ordered_and_thins_tiny_steps(store):
    store.create("a", "arm0", {})
    for epoch in range(1, 2001):  # a job publishing every epoch of 2000
        store.apply(progress("a", "running", epoch=epoch, p=epoch / 2000))
    store.apply(progress("a", "succeeded", epoch=2000, p=1.0, model_id="m"))
    events = store.events("a")
    seqs = [e.seq for e in events]
    epochs = [e.progress.epoch for e in events]
    assert seqs == sorted(seqs) and epochs == sorted(epochs)
    assert events[0].progress.status == "queued" and events[-1].progress.status == "succeeded"
    # Steps of 0.05 % are merged into 0.1 % events: about 1000 rather than 2000.
    assert 900 <= len(events) <= 1100
    assert store.events("a", after_seq=events[-2].seq)[0].progress.status == "succeeded"


def test_unknown_job_is_ignored_unless_adopted(store):
    assert store.apply(progress("pinn-default", "running", epoch=3)) is None
    assert store.get("pinn-default") is None
    adopted = store.apply(progress("pinn-default", "running", epoch=3), adopt=True)
    assert adopted.status == "running" and store.get("pinn-default").epoch == 3


def test_writers_in_threads_and_waiters_wake(store):
    store.create("a", "arm0", {})
    version = store.version
    woke = []
    waiter = threading.Thread(target=lambda: woke.append(store.wait_for_change(version, timeout=5)))
    waiter.start()
    threads = [
        threading.Thread(target=store.apply, args=(progress("a", "running", epoch=e, p=e / 100),))
        for e in range(1, 51)
    ]
    for t in threads:
        t.start()
    for t in threads + [waiter]:
        t.join()
    assert woke and woke[0] > version
    assert store.get("a").epoch == 50


def test_non_finite_loss_and_metrics_are_not_stored(store):
    store.create("a", "arm0", {})
    store.apply(progress("a", "running", epoch=1, loss=0.5))
    job = store.apply(
        progress(
            "a",
            "running",
            epoch=2,
            loss=float("nan"),
            metrics={"rmse_deg": float("inf"), "accuracy_pct": 90.0},
        )
    )
    assert job.loss == 0.5 and job.metrics == {"accuracy_pct": 90.0}
