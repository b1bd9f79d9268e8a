"""Transport tier: the gateway's Zenoh side against a real router, with a stand-in pinn service
(the far side of the boundary under test): job tracking and reconciliation, readiness with
debounce, error mapping, stats aggregation."""

from __future__ import annotations

import asyncio
import json
import threading
import time

import pytest

from services.common import keys
from services.common.bus import open_session
from services.common.codec import encode
from services.common.messages import (
    IKRequest,
    IKResponse,
    JobProgress,
    JobQuery,
    JobSubmit,
    ModelInfo,
    ModelList,
    Planar2RSpec,
    TrainConfig,
)
from services.common.runtime import ServiceRuntime
from services.gateway.bus_client import BusClient
from services.gateway.bus_query import RemoteError, ServiceUnavailable
from services.gateway.config import GatewaySettings
from services.gateway.jobstore import JobStore
from tests.conftest import wait_until

pytestmark = pytest.mark.transport


class StandInPinn:
    """Answers the pinn contract of TEAM.md from memory. With `run_jobs`, a submitted job runs in
    a thread (`epoch_s` per epoch), publishing progress and registering a model when done;
    otherwise jobs stay as the test sets them."""

    def __init__(self, session, run_jobs: bool = False, epoch_s: float = 0.01) -> None:
        self.session = session
        self.run_jobs = run_jobs
        self.epoch_s = epoch_s
        self.jobs: dict[str, JobProgress] = {}
        self.cancelled: set[str] = set()
        self.models = ModelList(
            models=[ModelInfo(model_id="m0", robot=Planar2RSpec())], deployed={"arm0": "m0"}
        )
        self._entities = []

    def __enter__(self):
        q = self.session.declare_queryable
        self._entities = [
            q(keys.pinn_jobs("submit"), self._submit),
            q(keys.pinn_jobs("status"), self._status),
            q(keys.pinn_jobs("cancel"), self._cancel),
            q(
                keys.pinn_models("list"),
                lambda query: query.reply(query.key_expr, encode(self.models)),
            ),
            q(keys.pinn_models("deploy"), self._deploy),
            q(keys.PINN_IK_API, self._ik),
            q(
                keys.pinn_jobs("list"),
                lambda query: query.reply(
                    query.key_expr,
                    json.dumps([j.model_dump(mode="json") for j in self.jobs.values()]).encode(),
                ),
            ),
            q(keys.pinn_models("plot"), self._plot),
        ]
        return self

    def _plot(self, query):
        body = json.loads(query.payload.to_bytes())
        if (
            body["model_id"] in {m.model_id for m in self.models.models}
            and body["name"] == "loss.png"
        ):
            query.reply(query.key_expr, b"\x89PNG\r\n\x1a\n" + body["model_id"].encode())
        else:
            query.reply_err(
                json.dumps({"error": "no such plot", "field": "name", "status": 404}).encode()
            )

    def _run(self, submit: JobSubmit) -> None:
        epochs = submit.config.epochs
        for epoch in range(1, epochs + 1):
            time.sleep(self.epoch_s)
            if submit.job_id in self.cancelled:
                self.publish(
                    JobProgress(
                        job_id=submit.job_id,
                        status="cancelled",
                        epoch=epoch,
                        progress=epoch / epochs,
                    )
                )
                return
            self.publish(
                JobProgress(
                    job_id=submit.job_id,
                    status="running",
                    epoch=epoch,
                    progress=epoch / epochs,
                    loss=1.0 / epoch,
                )
            )
        model_id = f"model-{submit.job_id}"
        self.models.models.append(ModelInfo(model_id=model_id, robot=submit.config.robot))
        if submit.deploy:
            self.models.deployed[submit.robot_id] = model_id
        self.publish(
            JobProgress(
                job_id=submit.job_id,
                status="succeeded",
                epoch=epochs,
                progress=1.0,
                model_id=model_id,
                metrics={"rmse_m": 0.001},
                plots=["loss.png"],
            )
        )

    def __exit__(self, *exc):
        for e in self._entities:
            e.undeclare()

    def _submit(self, query):
        submit = JobSubmit.model_validate_json(query.payload.to_bytes())
        self.jobs[submit.job_id] = JobProgress(job_id=submit.job_id, status="queued")
        query.reply(query.key_expr, encode(self.jobs[submit.job_id]))
        if self.run_jobs:
            threading.Thread(target=self._run, args=(submit,), daemon=True).start()

    def _status(self, query):
        job = self.jobs.get(JobQuery.model_validate_json(query.payload.to_bytes()).job_id)
        if job is None:
            query.reply_err(
                json.dumps({"error": "unknown job_id", "field": "job_id", "status": 404}).encode()
            )
        else:
            query.reply(query.key_expr, encode(job))

    def _cancel(self, query):
        job_id = JobQuery.model_validate_json(query.payload.to_bytes()).job_id
        self.cancelled.add(job_id)
        if not self.run_jobs:
            self.jobs[job_id] = JobProgress(job_id=job_id, status="cancelled")
        query.reply(query.key_expr, encode(self.jobs[job_id]))

    def _deploy(self, query):
        body = json.loads(query.payload.to_bytes())
        if body["model_id"] not in {m.model_id for m in self.models.models}:
            query.reply_err(
                json.dumps(
                    {"error": "unknown model_id", "field": "model_id", "status": 404}
                ).encode()
            )
            return
        self.models.deployed[body.get("robot_id", "arm0")] = body["model_id"]
        query.reply(query.key_expr, encode(self.models))

    def _ik(self, query):
        req = IKRequest.model_validate_json(query.payload.to_bytes())
        n = len(req.targets or [])
        if req.model_id is not None and req.model_id not in {
            m.model_id for m in self.models.models
        }:
            query.reply(
                query.key_expr,
                encode(IKResponse(ok=False, error=f"unknown model_id {req.model_id!r}")),
            )
            return
        model_id = req.model_id or self.models.deployed.get(req.robot, "")
        query.reply(
            query.key_expr,
            encode(
                IKResponse(
                    model_id=model_id,
                    joint_positions=[[0.0, 0.0]] * n,
                    reachable=[True] * n,
                    position_error_m=[0.0] * n,
                    raw_position_error_m=[0.0] * n,
                )
            ),
        )

    def publish(self, progress: JobProgress) -> None:
        self.jobs[progress.job_id] = progress
        self.session.put(keys.pinn_job_progress(progress.job_id), encode(progress))


@pytest.fixture
def store(tmp_path):
    with JobStore(tmp_path / "jobs.sqlite") as s:
        yield s


@pytest.fixture
def pinn_session(client_settings):
    with open_session(client_settings) as s:
        yield s


def _gateway(session, store, **fields) -> BusClient:
    values = {"job_poll_s": 0.1, "job_grace_s": 1.0, "bus_timeout_s": 0.5, "ready_debounce_s": 0.5}
    values.update(fields)
    return BusClient(session, store, GatewaySettings(**values))


def _reachable(gw: BusClient) -> None:
    """Until the stand-in's queryables have propagated through the router."""

    def answered() -> bool:
        try:
            return gw.list_models() is not None
        except ServiceUnavailable:
            return False

    wait_until(answered, what="the stand-in pinn to be reachable")


def _config() -> TrainConfig:
    return TrainConfig(epochs=10)


def test_progress_publications_reach_the_store_in_order(session, pinn_session, store):
    with StandInPinn(pinn_session) as pinn, _gateway(session, store) as gw:
        _reachable(gw)
        store.create("j1", "arm0", {})
        gw.submit_job(JobSubmit(job_id="j1", config=_config()))
        time.sleep(0.3)  # the progress subscription propagates through the router
        for epoch in range(1, 11):
            pinn.publish(
                JobProgress(
                    job_id="j1", status="running", epoch=epoch, progress=epoch / 10, loss=1 / epoch
                )
            )
        pinn.publish(
            JobProgress(job_id="j1", status="succeeded", epoch=10, progress=1.0, model_id="m1")
        )
        done = wait_until(
            lambda: store.get("j1").status == "succeeded" and store.get("j1"), what="job to succeed"
        )
        assert done.model_id == "m1" and done.epoch == 10
        epochs = [e.progress.epoch for e in store.events("j1")]
        assert epochs == sorted(epochs) and epochs[-1] == 10


def test_restarted_gateway_fails_vanished_jobs_and_tracks_running_ones(
    session, pinn_session, store
):
    before_restart = time.time() - 60  # jobs the previous gateway accepted
    store.create("vanished", "arm0", {}, now=before_restart)
    store.create("running", "arm0", {}, now=before_restart)
    store.apply(JobProgress(job_id="vanished", status="running", epoch=3))
    with StandInPinn(pinn_session) as pinn:
        pinn.jobs["running"] = JobProgress(
            job_id="running", status="running", epoch=7, progress=0.7
        )
        with _gateway(session, store):
            vanished = wait_until(
                lambda: store.get("vanished").status == "failed" and store.get("vanished"),
                what="failure",
            )
            tracked = wait_until(
                lambda: store.get("running").epoch == 7 and store.get("running"), what="tracking"
            )
            assert "vanished" in vanished.error
            assert tracked.status == "running"
            # A final status whose publication was lost is picked up by the next status poll.
            pinn.jobs["running"] = JobProgress(
                job_id="running", status="succeeded", epoch=10, progress=1.0, model_id="m2"
            )
            wait_until(lambda: store.get("running").status == "succeeded", what="lost final status")


def test_unreachable_pinn_fails_jobs_only_after_the_grace_period(session, store):
    store.create("orphan", "arm0", {}, now=time.time() - 60)
    started = time.monotonic()
    with _gateway(session, store, job_grace_s=1.0):
        time.sleep(0.5)
        assert store.get("orphan").status == "queued"
        failed = wait_until(
            lambda: store.get("orphan").status == "failed" and store.get("orphan"),
            what="grace expiry",
        )
    assert time.monotonic() - started >= 1.0
    assert "unreachable" in failed.error


def test_readiness_names_what_is_missing_and_debounces_flaps(
    session, client_settings, pinn_session, store
):
    with _gateway(session, store, ready_debounce_s=0.6) as gw:
        missing = gw.readiness()
        assert any("service pinn" in m for m in missing) and any(
            m.startswith("model:") for m in missing
        )
        with StandInPinn(pinn_session) as pinn, open_session(client_settings) as others:
            runtimes = [ServiceRuntime(others, name, "0").__enter__() for name in keys.SERVICES]
            wait_until(lambda: gw.readiness() == [], what="ready")
            deployed = dict(pinn.models.deployed)
            pinn.models.deployed.clear()
            assert gw.readiness() == ["model: none deployed for robot arm0"]
            pinn.models.deployed.update(deployed)
            runtimes[0].__exit__()  # sim_robot's token goes away
            time.sleep(0.2)
            assert gw.readiness() == [], "a token gone for less than the debounce still counts"
            time.sleep(0.6)
            assert gw.readiness() == ["service sim_robot: no liveliness token"]
            for rt in runtimes[1:]:
                rt.__exit__()


def test_remote_errors_and_silence_are_told_apart(session, pinn_session, store):
    gw = _gateway(session, store)
    with pytest.raises(ServiceUnavailable):
        gw.list_models()
    with StandInPinn(pinn_session):
        _reachable(gw)
        with pytest.raises(RemoteError) as err:
            gw.deploy_model("nope", "arm0")
        assert err.value.status == 404 and err.value.field == "model_id"
        assert gw.deploy_model("m0", "arm0").deployed == {"arm0": "m0"}
        assert gw.job_status("unknown") is None
        answer = gw.ik(IKRequest(targets=[[0.5, 0.1], [0.1, 0.5]]))
        assert answer.reachable == [True, True]


def test_an_awaited_query_answers_and_fails_as_the_blocking_one(session, pinn_session, store):
    """`query_async` (what `POST /infer` awaits for a few targets): the same answer, the same
    RemoteError, ServiceUnavailable for no queryable and for one that never answers; a querier
    declared once per key and timeout, undeclared by `close`."""
    gw = _gateway(session, store)
    queries = gw.queries

    async def ask(key: str, message, timeout_s: float = 0.5) -> bytes:
        return await queries.query_async("pinn", key, message, timeout_s)

    with pytest.raises(ServiceUnavailable):
        asyncio.run(ask(keys.pinn_models("list"), None))
    silent_key = "pinnbot/test/silent"
    silent = pinn_session.declare_queryable(silent_key, lambda query: None)
    with StandInPinn(pinn_session):
        _reachable(gw)
        request = IKRequest(targets=[[0.5, 0.1]])
        assert asyncio.run(ask(keys.PINN_IK_API, request)) == queries.query(
            "pinn", keys.PINN_IK_API, request, 0.5
        )
        answer = asyncio.run(gw.ik_async(IKRequest(targets=[[0.5, 0.1], [0.1, 0.5]])))
        assert answer.reachable == [True, True] and answer.model_id == "m0"
        with pytest.raises(RemoteError) as err:
            asyncio.run(ask(keys.pinn_models("deploy"), {"model_id": "nope"}))
        assert err.value.status == 404 and err.value.field == "model_id"
        started = time.monotonic()
        with pytest.raises(ServiceUnavailable):
            asyncio.run(ask(silent_key, None, 0.3))
        assert time.monotonic() - started < 1.2  # Zenoh's own timeout, not the guard's
    silent.undeclare()
    # one per key and timeout: list, ik_api at 0.5 s and (ik_async's) at 5.1 s, deploy, silent
    assert len(queries._queriers) == 5
    queries.close()
    assert not queries._queriers


def test_stats_of_every_service_are_aggregated(session, client_settings, store):
    with (
        open_session(client_settings) as other,
        ServiceRuntime(other, "pinn", "0") as pinn_rt,
        ServiceRuntime(other, "perception", "1") as perception_rt,
    ):
        pinn_rt.count("ik_requests", 3)
        perception_rt.drops.drop("camera_image", "bad")
        gw = _gateway(session, store)
        stats = wait_until(
            lambda: len(gw.service_stats()) == 2 and gw.service_stats(), what="two stats"
        )
        by = {(s.service, s.instance): s for s in stats}
        assert by[("pinn", "0")].counters == {"ik_requests": 3}
        assert by[("perception", "1")].dropped == {"camera_image": 1}


def test_degraded_names_bus_certificates_that_expire_soon(session, store, tmp_path):
    """With the bus on mutual TLS (`zenoh_tls_dir`), /readyz's `degraded` names a certificate of
    the folder expiring within 14 days, days ahead (the stack stays ready); none without TLS."""
    from services.stack.pki import make_pki

    make_pki(tmp_path / "pki", days=5, identities=["gateway"])
    with _gateway(session, store, zenoh_tls_dir=str(tmp_path / "pki")) as gw:
        (warning,) = gw.degraded()
        assert warning.startswith(
            (
                "tls: gateway.pem (gateway) expires in 4.9",
                "tls: gateway.pem (gateway) expires in 5.0",
            )
        )
    with _gateway(session, store) as gw:
        assert gw.degraded() == []
