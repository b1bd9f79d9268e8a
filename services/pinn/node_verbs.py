"""The pinn node's registry and job verbs: the queryables other than IK.

- `pinn_models("list" | "deploy" | "plot")`: the registry. Deploy is hot: the node loads the model
  before the switch, and the next IK answer comes from it (`PinnNode.deploy`).
- `pinn_jobs("submit" | "status" | "cancel" | "list")`: training jobs, run one at a time in a
  worker process (`services.pinn.jobs`, `services.pinn.job_worker`); cancel answers once the job
  has ended.

A request is JSON (`DeployRequest`, `JobSubmit`, `JobQuery`; a plot: `{"model_id", "name"}`); the
answer is JSON, or the PNG's bytes. Errors are `query.reply_err` with `{"error", "field",
"status"}`; a malformed request is counted as dropped (`models`, `jobs`).
"""

from __future__ import annotations

import contextlib
import json
import logging
import re
import threading
from collections.abc import Callable
from pathlib import Path

import zenoh
from pydantic import BaseModel, ValidationError

from services.common import keys
from services.common.codec import MAX_JSON_BYTES, encode, error_field, to_bytes, validation_summary
from services.common.messages import DeployRequest, JobQuery, JobSubmit, ModelList
from services.common.runtime import ServiceRuntime
from services.pinn.ik_requests import BadRequest
from services.pinn.jobs import JobExists, JobRunner

log = logging.getLogger(__name__)

CANCEL_REPLY_SLACK_S = 5.0
"""How long past the kill deadline a cancel's answer waits for the job's end: a killed worker is
reaped, and its job marked, by the runner's thread, which a loaded machine may schedule late."""
PLOT_NAME = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9_.-]{0,63}\.png$")


def _error_payload(message: str, field: str | None, status: int) -> bytes:
    return json.dumps({"error": message, "field": field, "status": status}).encode()


class NodeVerbs:
    """The verbs' callbacks, by key (`routes`), over the node's registry and job runner; `deploy`
    and `model_list` are the node's own (they also switch and report what it serves)."""

    def __init__(
        self,
        registry,
        jobs: JobRunner,
        runtime: ServiceRuntime,
        *,
        deploy: Callable[[str, str], None],
        model_list: Callable[[], ModelList],
        cancel_grace_s: float,
    ) -> None:
        self.registry = registry
        self.jobs = jobs
        self.runtime = runtime
        self._deploy = deploy
        self._model_list = model_list
        self.cancel_grace_s = cancel_grace_s

    def routes(self) -> dict[str, Callable[[zenoh.Query], None]]:
        """Key expression → queryable callback, for every verb."""
        return {
            keys.pinn_models("list"): self._wrap(self._models_list),
            keys.pinn_models("deploy"): self._wrap(self._models_deploy),
            keys.pinn_models("plot"): self._on_plot,
            keys.pinn_jobs("submit"): self._wrap(self._jobs_submit),
            keys.pinn_jobs("status"): self._wrap(self._jobs_status),
            keys.pinn_jobs("cancel"): self._on_cancel,
            keys.pinn_jobs("list"): self._wrap(self._jobs_list),
        }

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
        return encode(self._model_list())

    def _models_deploy(self, raw: bytes) -> bytes:
        request = self._parse(DeployRequest, raw, "models")
        self._deploy(request.robot_id, request.model_id)
        return encode(self._model_list())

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
                progress = self.jobs.wait(job_id, self.cancel_grace_s + CANCEL_REPLY_SLACK_S)
                query.reply(query.key_expr, encode(progress))
            except Exception as exc:  # noqa: BLE001
                log.warning("cancel reply failed: %s", exc)
            finally:
                with contextlib.suppress(Exception):  # the query may have ended meanwhile
                    query.drop()

        threading.Thread(target=answer, name=f"cancel-{job_id}", daemon=True).start()
