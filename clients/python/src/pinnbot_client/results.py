"""What the client's calls return: small dataclasses, numpy arrays for the IK answers."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np

from pinnbot_client.errors import JobFailed, JobTimeout

if TYPE_CHECKING:
    from pinnbot_client.client import Client

TERMINAL = ("succeeded", "failed", "cancelled")
"""The states a training job ends in."""


@dataclass(frozen=True)
class IKResult:
    """The answer to a batch of N targets, in their order (reassembled when it took several
    requests).

    `np.asarray(result)` is `joint_positions`.
    """

    joint_positions: np.ndarray
    """(N, dof) joint angles, rad."""
    reachable: np.ndarray
    """(N,) bool: the target is within the arm's workspace (else the answer is the nearest reach)."""
    position_error_m: np.ndarray
    """(N,) distance of the served answer's tool from the (nearest reachable) target, m."""
    orientation_error_rad: np.ndarray | None
    """(N,) for spatial poses with an orientation; None for planar targets."""
    raw_position_error_m: np.ndarray | None
    """(N,) the network's own answer before refinement (planar arm); None when not given."""
    world_targets: np.ndarray | None
    """(N, 2) the targets in the world frame (planar arm); None when not given."""
    model_id: str
    """The model that answered (the same for every request of a split batch)."""
    elapsed_ms: float
    """Wall time of the whole call in this process (every request, encoding and decoding)."""
    solve_ms: float | None
    """Time the pinn service spent, summed over the requests; None if it did not say."""
    requests: int
    """HTTP requests the batch took (more than one above the client's `max_batch`)."""

    def __len__(self) -> int:
        return int(self.joint_positions.shape[0])

    def __array__(self, dtype: Any = None, copy: bool | None = None) -> np.ndarray:
        q = self.joint_positions
        return q.astype(dtype) if dtype is not None else (q.copy() if copy else q)

    @property
    def dof(self) -> int:
        return int(self.joint_positions.shape[1])


@dataclass(frozen=True)
class Readiness:
    """`GET /readyz`: `ready`, and what keeps the stack from it (`missing`) or runs short."""

    ready: bool
    missing: list[str]
    services: dict[str, bool] = field(default_factory=dict)
    degraded: list[str] = field(default_factory=list)
    replicas: dict[str, list[str]] = field(default_factory=dict)
    body: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)
    """The answer as the gateway sent it (fields this client does not model included)."""

    @classmethod
    def from_json(cls, body: dict[str, Any]) -> Readiness:
        return cls(
            ready=bool(body.get("ready")),
            missing=list(body.get("missing", [])),
            services=dict(body.get("services", {})),
            degraded=list(body.get("degraded", [])),
            replicas={k: list(v) for k, v in body.get("replicas", {}).items()},
            body=body,
        )


@dataclass(frozen=True)
class Robot:
    """One robot of `GET /robots`: its description (None until its sim answered) and model."""

    robot_id: str
    description: dict[str, Any] | None
    model_id: str | None
    model_fits: bool | None
    problem: str | None

    @property
    def arm(self) -> str | None:
        """`planar2r`, `kuka_iiwa`, `franka_panda` or a user's arm `urdf-<hex>`; None if unknown."""
        return self.description.get("arm") if self.description else None

    @property
    def dof(self) -> int | None:
        return len(self.description["joint_names"]) if self.description else None

    @classmethod
    def from_json(cls, body: dict[str, Any]) -> Robot:
        return cls(
            robot_id=body["robot_id"],
            description=body.get("description"),
            model_id=body.get("model_id"),
            model_fits=body.get("model_fits"),
            problem=body.get("problem"),
        )


@dataclass(frozen=True)
class Model:
    """A registry entry of `GET /models`."""

    model_id: str
    robot: dict[str, Any]
    """The arm it was trained for (`{"kind": "planar2r", "link_lengths": [...]}` or a URDF spec)."""
    config: dict[str, Any]
    metrics: dict[str, float]
    created: float
    deployed: bool

    @classmethod
    def from_json(cls, body: dict[str, Any]) -> Model:
        return cls(
            model_id=body["model_id"],
            robot=dict(body.get("robot", {})),
            config=dict(body.get("config", {})),
            metrics=dict(body.get("metrics", {})),
            created=float(body.get("created", 0.0)),
            deployed=bool(body.get("deployed", False)),
        )


@dataclass(frozen=True)
class Models:
    """The registry and which model serves each robot (`deployed`: robot id → model id)."""

    models: list[Model]
    deployed: dict[str, str]
    body: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)
    """The answer as the gateway sent it."""

    @classmethod
    def from_json(cls, body: dict[str, Any]) -> Models:
        return cls(
            models=[Model.from_json(m) for m in body.get("models", [])],
            deployed=dict(body.get("deployed", {})),
            body=body,
        )

    def __getitem__(self, model_id: str) -> Model:
        for m in self.models:
            if m.model_id == model_id:
                return m
        raise KeyError(model_id)


@dataclass(frozen=True)
class SceneObject:
    """An object on a robot's simulated table (world x, y in m)."""

    object_id: str
    position: tuple[float, ...]
    shape: str
    color: tuple[float, ...]

    @classmethod
    def from_json(cls, body: dict[str, Any]) -> SceneObject:
        return cls(
            object_id=body["object_id"],
            position=tuple(body["position"]),
            shape=body.get("shape", "sphere"),
            color=tuple(body.get("color", ())),
        )


@dataclass(frozen=True)
class Obstacle:
    """A fixed obstacle of a robot's cell, world frame (m): a `box` of full extents `size`, a
    `sphere` of `radius`, a `cylinder` of `radius` and `height`; `orientation` (x, y, z, w) or
    None."""

    obstacle_id: str
    shape: str
    position: tuple[float, ...]
    size: tuple[float, ...] | None
    radius: float | None
    height: float | None
    orientation: tuple[float, ...] | None

    @classmethod
    def from_json(cls, body: dict[str, Any]) -> Obstacle:
        def values(key: str) -> tuple[float, ...] | None:
            return None if body.get(key) is None else tuple(body[key])

        return cls(
            obstacle_id=body["obstacle_id"],
            shape=body["shape"],
            position=tuple(body["position"]),
            size=values("size"),
            radius=body.get("radius"),
            height=body.get("height"),
            orientation=values("orientation"),
        )


@dataclass(frozen=True)
class Latency:
    """`GET /robots/{robot_id}/latency`: the control loop's latency per stage (`end_to_end`,
    `detection`, `ik`, ...), each `{"p50": ms, "p99": ms, "count": n}` (p50 and p99 None before a
    sample), over the last `window_s` seconds (None: every sample the loop keeps)."""

    robot_id: str
    window_s: float | None
    stages: dict[str, dict[str, Any]]

    @classmethod
    def from_json(cls, body: dict[str, Any]) -> Latency:
        return cls(
            robot_id=body.get("robot_id", ""),
            window_s=body.get("window_s"),
            stages={k: dict(v) for k, v in (body.get("stages") or {}).items()},
        )


@dataclass(frozen=True)
class Job:
    """A training job as `GET /train/{job_id}` shows it; `refresh()` reads it again, `wait()`
    until it ends."""

    job_id: str
    robot_id: str
    status: str
    """queued, running, succeeded, failed or cancelled."""
    progress: float
    """0..1"""
    epoch: int
    loss: float | None
    metrics: dict[str, float]
    model_id: str | None
    error: str | None
    plots: list[str]
    created: float
    updated: float
    config: dict[str, Any]
    body: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)
    """The record as the gateway sent it (fields this client does not model included)."""
    _client: Client | None = field(default=None, repr=False, compare=False)

    @classmethod
    def from_json(cls, body: dict[str, Any], client: Client | None = None) -> Job:
        return cls(
            job_id=body["job_id"],
            robot_id=body.get("robot_id", ""),
            status=body["status"],
            progress=float(body.get("progress", 0.0)),
            epoch=int(body.get("epoch", 0)),
            loss=body.get("loss"),
            metrics=dict(body.get("metrics", {})),
            model_id=body.get("model_id"),
            error=body.get("error"),
            plots=list(body.get("plots", [])),
            created=float(body.get("created", 0.0)),
            updated=float(body.get("updated", 0.0)),
            config=dict(body.get("config", {})),
            body=body,
            _client=client,
        )

    @property
    def done(self) -> bool:
        """The job has ended (succeeded, failed or cancelled)."""
        return self.status in TERMINAL

    @property
    def succeeded(self) -> bool:
        return self.status == "succeeded"

    def _owner(self) -> Client:
        if self._client is None:
            raise RuntimeError("this Job was built without a client: use Client.job(job_id)")
        return self._client

    def refresh(self) -> Job:
        """The job as the gateway has it now."""
        return self._owner().job(self.job_id)

    def cancel(self) -> Job:
        return self._owner().cancel(self.job_id)

    def wait(
        self,
        timeout: float | None = None,
        *,
        poll_s: float = 0.25,
        progress: bool | None = None,
        stream: TextIO | None = None,
        raise_on_failure: bool = True,
    ) -> Job:
        """Poll until the job ends; its final record. A progress bar on `stream` (stderr) when
        `progress` is true (None: when that stream is a terminal). JobFailed if it ends failed or
        cancelled (unless `raise_on_failure=False`), JobTimeout after `timeout` seconds."""
        out = stream if stream is not None else sys.stderr
        show = out.isatty() if progress is None else progress
        deadline = None if timeout is None else time.monotonic() + timeout
        job = self
        while True:
            if show:
                out.write("\r" + progress_line(job))
                out.flush()
            if job.done:
                break
            if timeout is not None and deadline is not None and time.monotonic() > deadline:
                if show:
                    out.write("\n")
                raise JobTimeout(job, timeout)
            time.sleep(poll_s)
            job = job.refresh()
        if show:
            out.write("\n")
            out.flush()
        if raise_on_failure and job.status != "succeeded":
            raise JobFailed(job)
        return job

    def with_client(self, client: Client) -> Job:
        return replace(self, _client=client)


def progress_line(job: Job, width: int = 30) -> str:
    """`[#########.....]  30% epoch 120 loss 1.2e-03 running` for one job."""
    filled = min(width, max(0, round(job.progress * width)))
    loss = f" loss {job.loss:.3g}" if isinstance(job.loss, (int, float)) else ""
    return (
        f"[{'#' * filled}{'.' * (width - filled)}] {job.progress:4.0%} "
        f"epoch {job.epoch}{loss} {job.status}"
    )
