"""The pinn service on the bus: the IK queryable, the model registry and the training jobs.

- `PINN_IK` (the control loop's) and `PINN_IK_API` (everyone else's: the gateway's `POST /infer`):
  `IKRequest` → `IKResponse`, always a normal reply. A loop query is answered on the Zenoh thread
  that received it; an API query always on the API worker thread, so that an HTTP batch of
  65,536 targets never stands between the loop and its answer. A request that does not validate
  (or names neither `targets` nor `relative_targets`, ...) answers `ok: false` with an `error`
  naming the field and is counted as dropped (`ik`). An unknown `model_id` answers `ok: false`
  naming it; before any model is deployed, `ok: false` "no model deployed". A planar model
  answers (x, y) `targets` / `relative_targets`, a spatial one `poses` (`services.pinn.pose_ik`);
  the other kind of target is refused naming the field.
- `pinn_models("list" | "deploy" | "plot")`: the registry. Deploy is hot: the model is loaded
  before the switch, and the next IK answer comes from it.
- `pinn_jobs("submit" | "status" | "cancel" | "list")`: training jobs, run one at a time in a
  worker process (`services.pinn.jobs`), with `JobProgress` publications on
  `pinn_job_progress(job_id)`.

Robots describe themselves (`keys.description`, asked by `services.pinn.fleet` at start and every
`fleet_poll_s`): a deploy of a model that does not fit the robot's description is refused (409
naming the difference, nothing changed), and every described robot that lacks a fitting model gets
one, a fitting model of the registry or a small one trained for its geometry. When the default
robot has not described itself at start, a small default model is trained and deployed for its arm
(`arm`, shared as `PINNBOT_ARM`) as before, so that the stack is ready with no manual step.

Errors of the registry and job verbs are `query.reply_err` with `{"error", "field", "status"}`.

What it computes lives beside it, without Zenoh: `services.pinn.ik_requests` (one IK request to
its answer) and `services.pinn.serving` (which model serves each robot, the loaded solvers).

Replicas (several pinn processes on one shared data directory, each with its own `instance`):
every queryable above is declared on its shared key, `complete` (so that Zenoh's default query
target hands a query to one replica), and on the replica's own key (`keys.pinn_replica`), where
clients that choose their replica ask (`services.common.replicas`). The liveliness token is
declared last, once everything is served: a client that picks a replica by its token finds it
answering. A deploy lands in the shared table and is published (`keys.pinn_deployments`): every
other replica loads the model and serves it from then on; each fleet round also re-reads the table,
for a replica that missed a publication. Only the replica holding the bootstrap lease
(`services.pinn.lease`) trains and deploys for robots that lack a model. A training job runs on the
replica it was submitted to; the gateway asks every replica for its status.
"""

from __future__ import annotations

import contextlib
import json
import logging
import re
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Self

import zenoh
from pydantic import BaseModel, ValidationError

from services.common import keys
from services.common.codec import (
    MAX_JSON_BYTES,
    decode,
    encode,
    error_field,
    to_bytes,
    validation_summary,
)
from services.common.messages import (
    DeploymentNotice,
    DeployRequest,
    IKRequest,
    IKResponse,
    JobProgress,
    JobQuery,
    JobSubmit,
    LocatorNotice,
    ModelList,
    Planar2RSpec,
    UrdfSpec,
)
from services.common.priority import normal_thread
from services.common.robots import misfit
from services.common.runtime import ServiceRuntime
from services.kinematics import arms
from services.pinn import ik_requests, models
from services.pinn.config import PinnSettings
from services.pinn.fleet import DescriptionWatcher, FleetBootstrap, bootstrap_config
from services.pinn.ik_requests import BadRequest
from services.pinn.jobs import JobExists, JobRunner
from services.pinn.lease import FileLease
from services.pinn.serving import ServedModels

log = logging.getLogger(__name__)

PLOT_NAME = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9_.-]{0,63}\.png$")
INLINE_IK_BYTES = 16 * 1024
"""IK requests up to this size (a few hundred targets) are solved on the receiving Zenoh thread."""


def _error_payload(message: str, field: str | None, status: int) -> bytes:
    return json.dumps({"error": message, "field": field, "status": status}).encode()


def registry_root(data_dir: Path) -> Path:
    return Path(data_dir) / "models"


class PinnNode:
    """Use as a context manager inside the session's and the runtime's."""

    def __init__(
        self, session: zenoh.Session, runtime: ServiceRuntime, settings: PinnSettings
    ) -> None:
        # torch only here, in the pinn service.
        import torch

        from services.pinn.registry import Registry

        torch.set_num_threads(settings.inference_threads)
        self.session = session
        self.runtime = runtime
        self.settings = settings
        self.instance = runtime.instance
        self.registry = Registry(registry_root(settings.data_dir))
        self.lease = FileLease(Path(settings.data_dir) / "bootstrap.lock")
        self.served = ServedModels(self.registry)
        self._queryables: list[zenoh.Queryable] = []
        # Under a real-time pinn (PINNBOT_REALTIME_PRIORITY) only the loop's queries, answered on
        # Zenoh's threads, keep the priority: batches and the API's work do not preempt the loop.
        self._batch_pool = ThreadPoolExecutor(
            max_workers=1, thread_name_prefix="ik-batch", initializer=normal_thread
        )
        self._api_pool = ThreadPoolExecutor(
            max_workers=1, thread_name_prefix="ik-api", initializer=normal_thread
        )
        self._sync_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="deploy-sync")
        self._deployment_sub: zenoh.Subscriber | None = None
        self.jobs = JobRunner(
            registry_root(settings.data_dir),
            publish=self._publish_progress,
            on_trained=self._on_trained,
            threads=settings.train_threads,
            nice=settings.train_nice,
            cancel_grace_s=settings.cancel_grace_s,
            max_jobs_kept=settings.max_jobs_kept,
        )
        self.bootstrap_job: str | None = None
        self.fleet = FleetBootstrap(self)
        self.descriptions = DescriptionWatcher(
            session,
            self._fleet_round,
            interval_s=settings.fleet_poll_s,
            drops=runtime.drops,
        )

    # ------------------------------------------------------------ lifecycle

    def __enter__(self) -> Self:
        for robot in sorted({self.settings.default_robot, *self.registry.deployments()}):
            self.served.load_deployed(robot)
        self.jobs.__enter__()
        self._deployment_sub = self.session.declare_subscriber(
            keys.pinn_deployments("*"), self._on_deployment_notice
        )
        routes = {
            # Answered on the Zenoh thread that received the query (`indirect=False`).
            keys.PINN_IK: lambda: zenoh.handlers.Callback(self._on_ik, indirect=False),
            keys.PINN_IK_API: lambda: zenoh.handlers.Callback(self._on_ik_api, indirect=False),
            keys.pinn_models("list"): self._wrap(self._models_list),
            keys.pinn_models("deploy"): self._wrap(self._models_deploy),
            keys.pinn_models("plot"): self._on_plot,
            keys.pinn_jobs("submit"): self._wrap(self._jobs_submit),
            keys.pinn_jobs("status"): self._wrap(self._jobs_status),
            keys.pinn_jobs("cancel"): self._on_cancel,
            keys.pinn_jobs("list"): self._wrap(self._jobs_list),
        }
        for key, handler in routes.items():
            for served_key in (key, keys.pinn_replica(self.instance, key)):
                callback = handler() if key in (keys.PINN_IK, keys.PINN_IK_API) else handler
                self._queryables.append(
                    self.session.declare_queryable(served_key, callback, complete=True)
                )
        known = self.descriptions.poll()
        if self.settings.bootstrap and self.lease.try_acquire():
            self.fleet.round(known)
            # A user's arm is known from its description only: the fleet round trains for it once
            # that comes (its URDF is in it), not blind from the settings.
            start_blind = not arms.URDF_KEY.match(self.settings.arm)
            if (
                start_blind
                and self.settings.default_robot not in known
                and not self._serves_its_arm(self.settings.default_robot)
            ):
                self._bootstrap()
        self.descriptions.start()
        self.runtime.announce()  # last: whoever picks this replica by its token finds it serving
        return self

    def _fleet_round(self, known) -> None:
        """Each round of descriptions (the watcher's thread): follow the shared deployment table,
        and, on the replica holding the bootstrap lease, give every robot a fitting model."""
        self._sync_deployments()
        if self.settings.bootstrap and self.lease.try_acquire():
            self.fleet.round(known)

    def _serves_its_arm(self, robot: str) -> bool:
        """A model is deployed for `robot` and it is for the configured arm (a data dir kept
        from a run with another `PINNBOT_ARM` holds a model the loop could not use)."""
        model_id = self.deployed(robot)
        if model_id is None:
            return False
        try:
            spec = self.registry.info(model_id).robot
        except (KeyError, ValueError):
            return False
        arm = models.arm_of_spec(spec)
        if arm != self.settings.arm:
            log.warning(
                "the model deployed for %s (%s) is for %s, not %s: training one for %s",
                robot,
                model_id,
                arm,
                self.settings.arm,
                self.settings.arm,
            )
            return False
        return True

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for q in self._queryables:
            with contextlib.suppress(Exception):  # the session may already be closing
                q.undeclare()
        self._queryables.clear()
        if self._deployment_sub is not None:
            with contextlib.suppress(Exception):  # the session may already be closing
                self._deployment_sub.undeclare()
            self._deployment_sub = None
        self.descriptions.stop()
        self._batch_pool.shutdown(wait=True, cancel_futures=True)
        self._api_pool.shutdown(wait=True, cancel_futures=True)
        self._sync_pool.shutdown(wait=True, cancel_futures=True)
        self.jobs.close()
        self.lease.release()

    # ------------------------------------------------------------ models

    def deployed(self, robot: str) -> str | None:
        return self.served.deployed(robot)

    def deploy(self, robot_id: str, model_id: str) -> None:
        """Check the fit, load, then switch: IK answers move to `model_id` with no gap."""
        description = self.descriptions.get(robot_id)
        if description is not None:
            try:
                why = misfit(self.registry.info(model_id).robot, description)
            except (KeyError, FileNotFoundError) as exc:
                raise BadRequest(f"unknown model_id {model_id!r}", "model_id", 404) from exc
            except ValueError as exc:
                raise BadRequest(
                    f"model {model_id!r} cannot be loaded: {exc}", "model_id", 422
                ) from exc
            if why is not None:
                self.runtime.count("deploys_refused")
                raise BadRequest(
                    f"model {model_id} does not fit robot {robot_id}: {why}", "model_id", 409
                )
        try:
            self.served.solver(model_id)
        except (KeyError, FileNotFoundError) as exc:
            raise BadRequest(f"unknown model_id {model_id!r}", "model_id", 404) from exc
        except ValueError as exc:
            raise BadRequest(
                f"model {model_id!r} cannot be loaded: {exc}", "model_id", 422
            ) from exc
        self.registry.deploy(robot_id, model_id)
        self.served.switch(robot_id, model_id)
        self.runtime.count("deploys")
        log.info("deployed %s for %s", model_id, robot_id)
        # Final, so never dropped under congestion: a replica that misses it serves the old model
        # until its next fleet round re-reads the table.
        notice = DeploymentNotice(robot_id=robot_id, model_id=model_id, replica=self.instance)
        self.session.put(
            keys.pinn_deployments(robot_id),
            encode(notice),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )

    # ------------------------------------------------------------ the other replicas' deployments

    def _on_deployment_notice(self, sample: zenoh.Sample) -> None:
        notice = decode(DeploymentNotice, sample.payload, "deployments", self.runtime.drops)
        if notice is None or notice.replica == self.instance:
            return
        try:  # loading takes milliseconds: not on the Zenoh thread
            self._sync_pool.submit(self._adopt, notice.robot_id, notice.model_id)
        except RuntimeError:  # the pool is shut down: the node is stopping
            pass

    def _adopt(self, robot: str, model_id: str) -> None:
        if self.served.adopt(robot, model_id):
            self.runtime.count("deploys_followed")

    def _sync_deployments(self) -> None:
        followed = self.served.follow_table()
        if followed:
            self.runtime.count("deploys_followed", followed)

    def model_list(self) -> ModelList:
        infos = self.registry.list()
        # The table on disk, with what this node serves on top (the same, unless a deploy failed
        # halfway or another process changed the table).
        deployed = {**self.registry.deployments(), **self.served.serving()}
        serving = set(deployed.values())
        models = [info.model_copy(update={"deployed": info.model_id in serving}) for info in infos]
        return ModelList(models=models, deployed=deployed)

    def _on_trained(self, submit: JobSubmit, model_id: str) -> None:
        if submit.locator is not None:
            # The worker made it current (`<data_dir>/locators/current.json`): tell perception.
            if submit.deploy:
                notice = LocatorNotice(locator_id=model_id, job_id=submit.job_id)
                self.session.put(
                    keys.PERCEPTION_LOCATORS,
                    encode(notice),
                    congestion_control=zenoh.CongestionControl.BLOCK,
                )
                self.runtime.count("locators_deployed")
            return
        if submit.deploy:
            self.deploy(submit.robot_id, model_id)

    def job_active(self, job_id: str) -> bool:
        """Not seen ended (a job being submitted is not known to the runner yet)."""
        try:
            return self.jobs.status(job_id).status in ("queued", "running")
        except KeyError:
            return True

    def train(self, robot: str, spec) -> str:
        """Train and deploy the default model for `robot` of `spec` (the fleet bootstrap's)."""
        return self._bootstrap(robot, spec)

    def _bootstrap(self, robot: str | None = None, spec=None) -> str:
        s = self.settings
        robot = robot or s.default_robot
        if spec is None:
            spec = (
                Planar2RSpec() if models.arm_kind(s.arm) == models.PLANAR else UrdfSpec(name=s.arm)
            )
        job_id = f"bootstrap-{robot}-{time.time_ns() // 1_000_000}"
        config = bootstrap_config(
            spec, s.bootstrap_n_train, s.bootstrap_epochs, s.bootstrap_spatial_s
        )
        # Not niced: until it is done there is no loop to keep real-time. L-BFGS polish: the
        # quickest here, and the hybrid solver refines the network's answers anyway.
        self.fleet.track(
            job_id, robot, spec
        )  # before the submit: a round on the watcher's thread must see it
        try:
            self.jobs.submit(
                JobSubmit(job_id=job_id, robot_id=robot, config=config, deploy=True),
                nice=0,
                polish=self.settings.bootstrap_polish,
            )
        except Exception:
            self.fleet.untrack(job_id)
            raise
        self.bootstrap_job = job_id
        log.info("no model deployed for %s: training the default one (job %s)", robot, job_id)
        return job_id

    # ------------------------------------------------------------ IK

    def _on_ik(self, query: zenoh.Query) -> None:
        """Runs on the Zenoh thread that received the query (declared `indirect=False`): a small
        request is answered right here (tens of microseconds, no hand-over to another thread);
        a big batch goes to the batch thread, so that it does not hold up the network thread."""
        try:
            raw = to_bytes(query.payload)
        except Exception:  # noqa: BLE001
            raw = b"\xff"  # unreadable: answered as malformed below
        if len(raw) <= INLINE_IK_BYTES:
            self._reply_ik(query, raw)
            return
        try:
            self._batch_pool.submit(self._reply_ik, query, raw, True)
        except RuntimeError:  # the pool is shut down: the node is stopping
            pass

    def _on_ik_api(self, query: zenoh.Query) -> None:
        """API queries wait their turn on the API thread, whatever their size."""
        try:
            raw = to_bytes(query.payload)
        except Exception:  # noqa: BLE001
            raw = b"\xff"
        try:
            self._api_pool.submit(self._reply_ik, query, raw, True)
        except RuntimeError:  # the pool is shut down: the node is stopping
            pass

    def _reply_ik(self, query: zenoh.Query, raw: bytes, drop: bool = False) -> None:
        try:
            response = self._answer_ik(raw)
            # express: sent at once, not held back to batch with other messages.
            query.reply(
                query.key_expr,
                response.model_dump_json().encode(),
                express=True,
                priority=zenoh.Priority.INTERACTIVE_HIGH,
            )
        except Exception as exc:  # a callback never raises
            log.exception("IK reply failed")
            with contextlib.suppress(Exception):  # the query may have ended meanwhile
                query.reply(
                    query.key_expr,
                    encode(IKResponse(ok=False, error=f"internal error: {type(exc).__name__}")),
                )
        finally:
            if drop:  # replied from another thread: end the query now
                with contextlib.suppress(Exception):  # the query may have ended meanwhile
                    query.drop()

    def _answer_ik(self, raw: bytes) -> IKResponse:
        self.runtime.count("ik_requests")
        try:
            if len(raw) > MAX_JSON_BYTES:
                raise BadRequest(f"payload of {len(raw)} bytes exceeds {MAX_JSON_BYTES}", "body")
            request = IKRequest.model_validate_json(raw)
            response = ik_requests.answer(request, self.served, self.instance)
        except ValidationError as exc:
            reason = validation_summary(exc)
            self.runtime.drops.drop("ik", reason)
            return IKResponse(ok=False, error=reason)
        except BadRequest as exc:
            reason = f"{exc.field}: {exc}"
            self.runtime.drops.drop("ik", reason)
            return IKResponse(ok=False, error=reason)
        if response.ok:
            self.runtime.count("ik_targets", len(response.joint_positions))
            self.runtime.record_latency("ik_solve", response.elapsed_ms)
        else:
            self.runtime.count("ik_refused")
        return response

    # ------------------------------------------------------------ registry and job verbs

    def _wrap(self, handler):
        """A queryable callback: `handler(payload bytes) -> bytes`, errors as reply_err JSON."""

        def callback(query: zenoh.Query) -> None:
            try:
                body = handler(to_bytes(query.payload))
                query.reply(query.key_expr, body)
            except BadRequest as exc:
                query.reply_err(_error_payload(str(exc), exc.field, exc.status))
            except Exception as exc:  # a callback never raises
                log.exception("%s failed", query.key_expr)
                with contextlib.suppress(Exception):  # the query may have ended meanwhile
                    query.reply_err(
                        _error_payload(f"internal error: {type(exc).__name__}: {exc}", None, 500)
                    )

        return callback

    def _parse(self, model: type[BaseModel], raw: bytes, kind: str):
        if len(raw) > MAX_JSON_BYTES:
            self.runtime.drops.drop(kind, "oversized payload")
            raise BadRequest(f"payload of {len(raw)} bytes exceeds {MAX_JSON_BYTES}", "body", 413)
        try:
            return model.model_validate_json(raw or b"{}")
        except ValidationError as exc:
            reason = validation_summary(exc)
            self.runtime.drops.drop(kind, reason)
            raise BadRequest(reason, error_field(exc)) from exc

    def _models_list(self, raw: bytes) -> bytes:
        return encode(self.model_list())

    def _models_deploy(self, raw: bytes) -> bytes:
        request = self._parse(DeployRequest, raw, "models")
        self.deploy(request.robot_id, request.model_id)
        return encode(self.model_list())

    def _on_plot(self, query: zenoh.Query) -> None:
        try:
            raw = to_bytes(query.payload) or b"{}"
            if len(raw) > MAX_JSON_BYTES:
                raise BadRequest(
                    f"payload of {len(raw)} bytes exceeds {MAX_JSON_BYTES}", "body", 413
                )
            try:
                body = json.loads(raw)
            except ValueError as exc:
                raise BadRequest(f"not JSON: {exc}", "body") from exc
            if not isinstance(body, dict):
                raise BadRequest('expected {"model_id", "name"}', "body")
            model_id, name = body.get("model_id"), body.get("name")
            if (
                not isinstance(model_id, str)
                or not re.fullmatch(r"[A-Za-z0-9_.-]{1,64}", model_id)
                or model_id.strip(".") == ""
            ):
                raise BadRequest("model_id must be a model id", "model_id")
            if not isinstance(name, str) or not PLOT_NAME.fullmatch(name):
                raise BadRequest("name must be a plot file name like loss.png", "name")
            try:
                path = Path(self.registry.plot_path(model_id, name))
                data = path.read_bytes()
            except (KeyError, FileNotFoundError, IsADirectoryError, ValueError) as exc:
                raise BadRequest(f"no plot {name!r} for model {model_id!r}", "name", 404) from exc
            query.reply(query.key_expr, data)
        except BadRequest as exc:
            if exc.status != 404:  # a well-formed ask for a missing plot is not a malformed message
                self.runtime.drops.drop("models", f"{exc.field}: {exc}")
            query.reply_err(_error_payload(str(exc), exc.field, exc.status))
        except Exception as exc:
            log.exception("plot failed")
            query.reply_err(_error_payload(f"internal error: {type(exc).__name__}", None, 500))

    def _jobs_submit(self, raw: bytes) -> bytes:
        request = self._parse(JobSubmit, raw, "jobs")
        try:
            return encode(self.jobs.submit(request))
        except JobExists as exc:
            raise BadRequest(str(exc), "job_id", 409) from exc

    def _job_query(self, raw: bytes) -> JobQuery:
        return self._parse(JobQuery, raw, "jobs")

    def _jobs_status(self, raw: bytes) -> bytes:
        job_id = self._job_query(raw).job_id
        try:
            return encode(self.jobs.status(job_id))
        except KeyError as exc:
            raise BadRequest(f"unknown job_id {job_id!r}", "job_id", 404) from exc

    def _jobs_list(self, raw: bytes) -> bytes:
        return json.dumps([p.model_dump(mode="json") for p in self.jobs.list()]).encode()

    def _on_cancel(self, query: zenoh.Query) -> None:
        """Cancel, and answer once the job has ended (from a thread: a Zenoh callback must not
        wait), or as it is after the grace period."""
        try:
            job_id = self._job_query(to_bytes(query.payload)).job_id
            self.jobs.cancel(job_id)
        except BadRequest as exc:
            query.reply_err(_error_payload(str(exc), exc.field, exc.status))
            return
        except KeyError:
            query.reply_err(_error_payload(f"unknown job_id {job_id!r}", "job_id", 404))
            return

        def answer() -> None:
            try:
                progress = self.jobs.wait(job_id, self.settings.cancel_grace_s + 1.0)
                query.reply(query.key_expr, encode(progress))
            except Exception as exc:  # noqa: BLE001
                log.warning("cancel reply failed: %s", exc)
            finally:
                with contextlib.suppress(Exception):  # the query may have ended meanwhile
                    query.drop()

        threading.Thread(target=answer, name=f"cancel-{job_id}", daemon=True).start()

    def _publish_progress(self, progress: JobProgress) -> None:
        final = progress.status in ("succeeded", "failed", "cancelled")
        # Intermediate progress may be dropped under congestion (the next one supersedes it); the
        # final publication may not, or a subscriber would wait for an end that never comes.
        congestion = zenoh.CongestionControl.BLOCK if final else zenoh.CongestionControl.DROP
        self.session.put(
            keys.pinn_job_progress(progress.job_id), encode(progress), congestion_control=congestion
        )
        if final:
            self.runtime.count(f"jobs_{progress.status}")
            log.info(
                "job %s %s%s",
                progress.job_id,
                progress.status,
                f": {progress.error}" if progress.error else "",
            )


def run(settings: PinnSettings, stop: threading.Event) -> int:
    from services.common.bus import session_unless_stopped

    with session_unless_stopped(settings, stop) as session:
        if session is None:
            return 0
        with (
            ServiceRuntime(session, "pinn", settings.instance, announce=False) as runtime,
            PinnNode(session, runtime, settings),
        ):
            runtime.freeze_startup_heap()
            stop.wait()
    return 0


def main() -> int:
    from services.common.heap import freeze_when_started
    from services.common.priority import realtime
    from services.common.runtime import configure_logging, load_settings, stop_event_on_signals
    from services.common.stall import StallWatch

    settings = load_settings(PinnSettings, "pinn")
    configure_logging(settings.log_level)
    freeze_when_started()  # the node freezes its start-up heap once set up (services.common.heap)
    realtime(
        settings.realtime_priority
    )  # the loop's IK; the API and batch threads go back to normal
    stop = stop_event_on_signals()
    with StallWatch(settings.stall_restart_s, stop, name="pinn"):
        return run(settings, stop)
