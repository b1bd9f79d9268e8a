"""A stand-in for the far side of the keyword library's boundary: a small FastAPI app with the
gateway's HTTP contract (DESIGN.md), served by a real uvicorn on a free loopback port.

It is deliberately simple and scripted: readiness turns 200 after `not_ready_for` calls, a job
runs through `job_steps` progress steps (one per status read or event) to the outcome asked
for, and the end effector moves a fixed share of the way to the newest object at every state
read, so that a test decides how the run goes.
"""

from __future__ import annotations

import asyncio
import io
import json
import math
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import uvicorn
from fastapi import FastAPI, Header, HTTPException, Request, Response
from fastapi.responses import JSONResponse, StreamingResponse


def tiny_png() -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(1, 1), dpi=20)
    fig.subplots().plot([0, 1], [0, 1])
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def describe(robot: str, link_lengths: list[float] | None, arm: str = "planar2r") -> dict:
    """A robot description as sim_robot answers it (the fields the keywords read)."""
    return {
        "robot": robot,
        "arm": arm,
        "link_lengths": link_lengths or [],
        "joint_names": ["joint1", "joint2"],
        "joint_limits": [[-math.pi, math.pi], [-math.pi, math.pi]],
        "base_position": [0.0, 0.0, 0.0],
    }


@dataclass
class Script:
    not_ready_for: int = 0
    job_steps: int = 5
    job_outcome: str = "succeeded"
    metrics: dict = field(
        default_factory=lambda: {"accuracy_pct": 99.0, "rmse_deg": 0.2, "loss": 1e-4}
    )
    events: bool = True
    """Serve GET /train/{id}/events (else 404, and the library must poll)."""
    approach: float = 0.5
    """Share of the remaining distance the end effector covers at each state read (0: never moves)."""
    token: str | None = None
    """When set, mutating routes need `Authorization: Bearer <token>`."""
    state_unavailable_for: int = 0
    """The first this many state reads answer 503 (sim_robot unreachable)."""
    robots: dict = field(default_factory=lambda: {"arm0": describe("arm0", [0.5, 0.4])})
    """robot id → its description, for `GET /robots` (and the robots a deploy may name)."""


@dataclass
class FakeState:
    script: Script
    ready_calls: int = 0
    jobs: dict = field(default_factory=dict)
    job_reads: dict = field(default_factory=dict)
    train_bodies: list = field(default_factory=list)
    objects: dict = field(default_factory=dict)
    removed: list = field(default_factory=list)
    ee: list = field(default_factory=lambda: [0.9, 0.0])
    deployed: str = "default-model"
    """arm0's model."""
    deployments: dict = field(default_factory=dict)
    """Every robot's model, arm0's included."""
    state_reads: int = 0
    auth_seen: list = field(default_factory=list)


def make_app(script: Script) -> tuple[FastAPI, FakeState]:
    app = FastAPI()
    st = FakeState(script)
    png = tiny_png()
    lock = threading.Lock()

    def check_token(authorization: str | None) -> None:
        st.auth_seen.append(authorization)
        if script.token and authorization != f"Bearer {script.token}":
            raise HTTPException(401, "missing or wrong bearer token")

    def job_view(job_id: str, advance: bool = True) -> dict:
        with lock:
            job = st.jobs[job_id]
            n = st.job_reads[job_id] = st.job_reads[job_id] + (1 if advance else 0)
            done = n >= script.job_steps
            progress = min(n / script.job_steps, 1.0)
            view = dict(
                job, progress=progress, epoch=int(progress * job["epochs"]), loss=1.0 / (1 + n)
            )
            if done:
                view["status"] = script.job_outcome
                if script.job_outcome == "succeeded":
                    view.update(
                        model_id=f"model-{job_id}",
                        metrics=script.metrics,
                        plots=[f"/models/model-{job_id}/plots/loss.png", "predicted_vs_actual.png"],
                    )
                else:
                    view["error"] = "diverged: loss is NaN"
            elif n > 0:
                view["status"] = "running"
            return view

    @app.get("/healthz")
    def healthz() -> dict:
        return {"status": "ok"}

    @app.get("/readyz")
    def readyz():
        st.ready_calls += 1
        if st.ready_calls <= script.not_ready_for:
            return JSONResponse({"ready": False, "missing": ["model"]}, status_code=503)
        return {"ready": True}

    @app.post("/train", status_code=202)
    async def train(
        request: Request, response: Response, authorization: str | None = Header(None)
    ) -> dict:
        check_token(authorization)
        body = await request.json()
        st.train_bodies.append(body)
        job_id = f"job{len(st.jobs) + 1}"
        st.jobs[job_id] = {
            "job_id": job_id,
            "status": "queued",
            "progress": 0.0,
            "epoch": 0,
            "epochs": body["epochs"],
            "loss": None,
            "metrics": {},
            "model_id": None,
            "error": None,
            "plots": [],
        }
        st.job_reads[job_id] = 0
        response.headers["Location"] = f"/train/{job_id}"
        return st.jobs[job_id]

    @app.get("/train/{job_id}")
    def job(job_id: str) -> dict:
        if job_id not in st.jobs:
            raise HTTPException(404, f"unknown job {job_id}")
        return job_view(job_id)

    @app.get("/train/{job_id}/events")
    async def events(job_id: str):
        if not script.events or job_id not in st.jobs:
            raise HTTPException(404, "no events")

        async def stream():
            while True:
                view = job_view(job_id)
                yield f"event: progress\ndata: {json.dumps(view)}\n\n"
                if view["status"] in ("succeeded", "failed", "cancelled"):
                    yield f"event: end\ndata: {json.dumps({'job_id': job_id, 'status': view['status']})}\n\n"
                    return
                await asyncio.sleep(0.01)

        return StreamingResponse(stream(), media_type="text/event-stream")

    @app.get("/models/{model_id}/plots/{name}")
    def plot(model_id: str, name: str) -> Response:
        return Response(png, media_type="image/png")

    @app.get("/models")
    def models() -> dict:
        return {"models": [], "deployed": {"arm0": st.deployed, **st.deployments}}

    @app.post("/models/{model_id}/deploy")
    def deploy(
        model_id: str, robot_id: str = "arm0", authorization: str | None = Header(None)
    ) -> dict:
        check_token(authorization)
        if robot_id not in script.robots:
            raise HTTPException(422, f"unknown robot_id {robot_id!r}")
        if robot_id == "arm0":
            st.deployed = model_id
        st.deployments[robot_id] = model_id
        return {"models": [], "deployed": {"arm0": st.deployed, **st.deployments}}

    @app.get("/robots")
    def robots() -> dict:
        return {
            "robots": [
                {"robot_id": r, "description": d, "model_id": st.deployments.get(r)}
                for r, d in script.robots.items()
            ]
        }

    @app.get("/robots/{robot_id}/state")
    def state(robot_id: str):
        with lock:
            st.state_reads += 1
            if st.state_reads <= script.state_unavailable_for:
                return JSONResponse(
                    {"detail": "sim_robot unreachable", "field": "robot_id"}, status_code=503
                )
            if st.objects:
                target = list(st.objects.values())[-1]
                st.ee = [e + script.approach * (t - e) for e, t in zip(st.ee, target)]
            return {
                "joint_positions": [0.0, 0.0],
                "end_effector": st.ee,
                "objects": [{"object_id": k, "position": v} for k, v in st.objects.items()],
                "last_detection": None,
            }

    @app.post("/robots/{robot_id}/objects", status_code=201)
    async def place(
        robot_id: str, request: Request, authorization: str | None = Header(None)
    ) -> dict:
        check_token(authorization)
        body = await request.json()
        pos = body["position"]
        if len(pos) != 2 or not all(math.isfinite(v) for v in pos):
            raise HTTPException(422, "position")
        object_id = f"obj{len(st.objects) + len(st.removed) + 1}"
        st.objects[object_id] = pos
        return {"object_id": object_id, "position": pos}

    @app.delete("/robots/{robot_id}/objects/{object_id}")
    def remove(robot_id: str, object_id: str, authorization: str | None = Header(None)) -> dict:
        check_token(authorization)
        if object_id not in st.objects:
            raise HTTPException(404, f"unknown object_id {object_id}")
        st.removed.append(object_id)
        return {"object_id": object_id, "position": st.objects.pop(object_id)}

    @app.get("/robots/{robot_id}/latency")
    def latency(robot_id: str) -> dict:
        return {
            "robot_id": robot_id,
            "stages": {
                "detection": {"p50": 3.0, "p99": 6.0, "count": 100},
                "ik": {"p50": 0.8, "p99": 2.0, "count": 100},
                "end_to_end": {"p50": 9.5, "p99": 20.0, "count": 100},
            },
        }

    return app, st


@contextmanager
def serve(app: FastAPI, port: int) -> Iterator[str]:
    """Runs `app` under uvicorn in a thread on 127.0.0.1:`port`; yields the base URL."""
    server = uvicorn.Server(
        uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="off")
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("fake gateway did not start")
        time.sleep(0.01)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(10)
