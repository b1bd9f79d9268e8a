"""The gateway's record of training jobs: one SQLite file in WAL mode, `<data_dir>/jobs.sqlite`.

The pinn service runs the jobs; this store keeps what the gateway learnt about them, so that a
restarted gateway lists every job it ever accepted. Progress only moves forward: a terminal status
(succeeded, failed, cancelled) is final, and a stale update (an older epoch, `queued` after
`running`) is ignored, so updates that arrive out of order (a publication and a status query that
cross) cannot rewind a job. Every accepted update is also appended to the job's event log, which
the SSE stream replays in order.

Pure core: imports neither zenoh nor fastapi.
"""

from __future__ import annotations

import json
import math
import sqlite3
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Self

from services.common.messages import JobProgress

TERMINAL = frozenset({"succeeded", "failed", "cancelled"})
ACTIVE = frozenset({"queued", "running"})
STATUSES = ("queued", "running", "succeeded", "failed", "cancelled")
_RANK = {"queued": 0, "running": 1, "succeeded": 2, "failed": 2, "cancelled": 2}

EVENT_PROGRESS_STEP = 0.001
"""A progress update that moves less than this (and changes nothing else of note) is applied to
the job but not appended to its event log, so that a job publishing every epoch of 100,000 keeps
a log of about a thousand events."""

_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    job_id   TEXT PRIMARY KEY,
    robot_id TEXT NOT NULL,
    created  REAL NOT NULL,
    updated  REAL NOT NULL,
    request  TEXT NOT NULL,
    status   TEXT NOT NULL,
    progress REAL NOT NULL DEFAULT 0,
    epoch    INTEGER NOT NULL DEFAULT 0,
    loss     REAL,
    metrics  TEXT NOT NULL DEFAULT '{}',
    model_id TEXT,
    error    TEXT,
    plots    TEXT NOT NULL DEFAULT '[]',
    logged_progress REAL NOT NULL DEFAULT 0
);
CREATE INDEX IF NOT EXISTS jobs_by_created ON jobs (created DESC);
CREATE TABLE IF NOT EXISTS job_events (
    seq    INTEGER PRIMARY KEY AUTOINCREMENT,
    job_id TEXT NOT NULL,
    body   TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS job_events_by_job ON job_events (job_id, seq);
"""

_COLUMNS = "job_id, robot_id, created, updated, request, status, progress, epoch, loss, metrics, model_id, error, plots"


@dataclass
class JobRecord:
    job_id: str
    robot_id: str
    created: float
    updated: float
    request: dict
    status: str
    progress: float = 0.0
    epoch: int = 0
    loss: float | None = None
    metrics: dict[str, float] = field(default_factory=dict)
    model_id: str | None = None
    error: str | None = None
    plots: list[str] = field(default_factory=list)

    @property
    def terminal(self) -> bool:
        return self.status in TERMINAL

    def as_progress(self) -> JobProgress:
        return JobProgress(
            job_id=self.job_id,
            status=self.status,
            progress=self.progress,
            epoch=self.epoch,
            loss=self.loss,
            metrics=self.metrics,
            model_id=self.model_id,
            error=self.error,
            plots=self.plots,
            stamp=self.updated,
        )

    @classmethod
    def _from_row(cls, row: tuple) -> JobRecord:
        (
            job_id,
            robot_id,
            created,
            updated,
            request,
            status,
            progress,
            epoch,
            loss,
            metrics,
            model_id,
            error,
            plots,
        ) = row
        return cls(
            job_id=job_id,
            robot_id=robot_id,
            created=created,
            updated=updated,
            request=json.loads(request),
            status=status,
            progress=progress,
            epoch=epoch,
            loss=loss,
            metrics=json.loads(metrics),
            model_id=model_id,
            error=error,
            plots=json.loads(plots),
        )


@dataclass(frozen=True)
class JobEvent:
    seq: int
    progress: JobProgress


class JobStore:
    """Thread-safe; one connection shared under a lock (writes are tiny and rare)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._version = 0
        self._db = sqlite3.connect(
            str(self.path), check_same_thread=False, isolation_level=None, timeout=10.0
        )
        self._db.execute("PRAGMA journal_mode=WAL")
        # WAL + NORMAL survives a crash of the process (not of the machine) without an fsync per update.
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.executescript(_SCHEMA)

    # ------------------------------------------------------------ lifecycle

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def version(self) -> int:
        """Increases with every write; lets a reader (the SSE stream) skip queries when nothing changed."""
        return self._version

    def wait_for_change(self, version: int, timeout: float) -> int:
        """Block until `version` is exceeded or `timeout` passes; the current version."""
        with self._changed:
            self._changed.wait_for(lambda: self._version > version, timeout)
            return self._version

    # ------------------------------------------------------------ writes

    def create(
        self, job_id: str, robot_id: str, request: dict, now: float | None = None
    ) -> JobRecord:
        """A new queued job; `KeyError` if the id is taken."""
        now = time.time() if now is None else now
        record = JobRecord(
            job_id=job_id,
            robot_id=robot_id,
            created=now,
            updated=now,
            request=request,
            status="queued",
        )
        with self._lock:
            try:
                self._db.execute("BEGIN IMMEDIATE")
                self._db.execute(
                    f"INSERT INTO jobs ({_COLUMNS}) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?)",
                    (
                        job_id,
                        robot_id,
                        now,
                        now,
                        json.dumps(request),
                        "queued",
                        0.0,
                        0,
                        None,
                        "{}",
                        None,
                        None,
                        "[]",
                    ),
                )
                self._append_event(record.as_progress())
                self._db.execute("COMMIT")
            except sqlite3.IntegrityError as exc:
                self._db.execute("ROLLBACK")
                raise KeyError(job_id) from exc
            self._bump()
        return record

    def apply(
        self, update: JobProgress, robot_id: str = "arm0", adopt: bool = False
    ) -> JobRecord | None:
        """Merge a progress update; the job as stored afterwards, or None if the job is unknown
        (and not adopted). An unknown job is adopted (recorded) when `adopt` is true: a job the
        pinn service runs that this store never accepted, such as its first-start default model."""
        now = time.time()
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                current = self._get(update.job_id)
                if current is None:
                    if not adopt:
                        self._db.execute("COMMIT")
                        return None
                    created = update.stamp or now
                    self._db.execute(
                        f"INSERT INTO jobs ({_COLUMNS}) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?)",
                        (
                            update.job_id,
                            robot_id,
                            created,
                            created,
                            "{}",
                            "queued",
                            0.0,
                            0,
                            None,
                            "{}",
                            None,
                            None,
                            "[]",
                        ),
                    )
                    current = self._get(update.job_id)
                merged, notable = _merge(current, update, now)
                if merged is None:
                    self._db.execute("COMMIT")
                    return current
                self._write(merged)
                (logged,) = self._db.execute(
                    "SELECT logged_progress FROM jobs WHERE job_id = ?", (merged.job_id,)
                ).fetchone()
                if notable or merged.progress - logged >= EVENT_PROGRESS_STEP:
                    self._append_event(merged.as_progress())
                    self._db.execute(
                        "UPDATE jobs SET logged_progress = ? WHERE job_id = ?",
                        (merged.progress, merged.job_id),
                    )
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._bump()
            return merged

    def mark_failed(self, job_id: str, reason: str) -> JobRecord | None:
        """Fail a job that is not finished yet (its worker vanished); the job afterwards."""
        current = self.get(job_id)
        if current is None:
            return None
        if current.terminal:
            return current
        update = current.as_progress()
        update.status = "failed"
        update.error = reason
        return self.apply(update)

    # ------------------------------------------------------------ reads

    def get(self, job_id: str) -> JobRecord | None:
        with self._lock:
            return self._get(job_id)

    def list(self, limit: int = 100, status: str | None = None) -> list[JobRecord]:
        """Newest first."""
        sql = f"SELECT {_COLUMNS} FROM jobs"
        args: tuple = ()
        if status is not None:
            sql += " WHERE status = ?"
            args = (status,)
        sql += " ORDER BY created DESC, rowid DESC LIMIT ?"
        with self._lock:
            rows = self._db.execute(sql, (*args, limit)).fetchall()
        return [JobRecord._from_row(r) for r in rows]

    def active(self) -> list[JobRecord]:
        with self._lock:
            rows = self._db.execute(
                f"SELECT {_COLUMNS} FROM jobs WHERE status IN ('queued', 'running') ORDER BY created"
            ).fetchall()
        return [JobRecord._from_row(r) for r in rows]

    def counts_by_status(self) -> dict[str, int]:
        with self._lock:
            rows = self._db.execute("SELECT status, COUNT(*) FROM jobs GROUP BY status").fetchall()
        counts = dict.fromkeys(STATUSES, 0)
        counts.update({status: n for status, n in rows})
        return counts

    def events(self, job_id: str, after_seq: int = 0, limit: int = 1000) -> list[JobEvent]:
        """The job's event log after `after_seq`, oldest first."""
        with self._lock:
            rows = self._db.execute(
                "SELECT seq, body FROM job_events WHERE job_id = ? AND seq > ? ORDER BY seq LIMIT ?",
                (job_id, after_seq, limit),
            ).fetchall()
        return [JobEvent(seq, JobProgress.model_validate_json(body)) for seq, body in rows]

    # ------------------------------------------------------------ internals (lock held)

    def _get(self, job_id: str) -> JobRecord | None:
        row = self._db.execute(
            f"SELECT {_COLUMNS} FROM jobs WHERE job_id = ?", (job_id,)
        ).fetchone()
        return JobRecord._from_row(row) if row else None

    def _write(self, r: JobRecord) -> None:
        self._db.execute(
            "UPDATE jobs SET updated=?, status=?, progress=?, epoch=?, loss=?, metrics=?, model_id=?, error=?, plots=?"
            " WHERE job_id=?",
            (
                r.updated,
                r.status,
                r.progress,
                r.epoch,
                r.loss,
                json.dumps(r.metrics),
                r.model_id,
                r.error,
                json.dumps(r.plots),
                r.job_id,
            ),
        )

    def _append_event(self, progress: JobProgress) -> None:
        self._db.execute(
            "INSERT INTO job_events (job_id, body) VALUES (?, ?)",
            (progress.job_id, progress.model_dump_json()),
        )

    def _bump(self) -> None:
        self._version += 1
        self._changed.notify_all()


def _merge(current: JobRecord, update: JobProgress, now: float) -> tuple[JobRecord | None, bool]:
    """(the job with `update` applied, whether it changes more than progress, epoch and loss),
    or (None, False) if the update is stale or changes nothing."""
    if current.terminal:
        return None, False
    if _RANK[update.status] < _RANK[current.status]:
        return None, False
    if update.status == current.status and update.epoch < current.epoch:
        return None, False
    merged = JobRecord(
        job_id=current.job_id,
        robot_id=current.robot_id,
        created=current.created,
        updated=now,
        request=current.request,
        status=update.status,
        progress=max(current.progress, min(1.0, max(0.0, update.progress))),
        epoch=max(current.epoch, update.epoch),
        loss=update.loss
        if update.loss is not None and math.isfinite(update.loss)
        else current.loss,
        # A diverged job may report NaN; JSON cannot carry it, and a number it is not.
        metrics={k: v for k, v in update.metrics.items() if math.isfinite(v)} or current.metrics,
        model_id=update.model_id or current.model_id,
        error=update.error or current.error,
        plots=update.plots or current.plots,
    )
    same = (
        merged.status == current.status
        and merged.epoch == current.epoch
        and merged.progress == current.progress
        and merged.loss == current.loss
        and merged.metrics == current.metrics
        and merged.model_id == current.model_id
        and merged.error == current.error
        and merged.plots == current.plots
    )
    if same:
        return None, False
    notable = (
        merged.status != current.status
        or merged.model_id != current.model_id
        or merged.error != current.error
        or merged.plots != current.plots
        or merged.metrics != current.metrics
    )
    return merged, notable
