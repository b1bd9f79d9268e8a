"""The client's exceptions: every one is a `PinnbotError`.

An answer of the gateway with a 4xx or 5xx status is an `ApiError` (a subclass per status the
gateway documents) carrying the status, the gateway's message and the field it names (a 422
names the first offending field, e.g. `targets.3.0`; a 401 names `authorization`). Not reaching
the gateway at all is a `TransportError` (`RequestTimeout` when it did not answer in time).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pinnbot_client.results import Job, Readiness


class PinnbotError(Exception):
    """Base of every error this package raises."""


class TransportError(PinnbotError):
    """The request did not get an HTTP answer: connection refused, reset, DNS, TLS."""


class RequestTimeout(TransportError, TimeoutError):
    """The gateway did not answer within the client's timeout."""


class ApiError(PinnbotError):
    """The gateway answered with an error status.

    `status` is the HTTP status, `message` the gateway's explanation, `field` the request field
    (or path parameter, or header) it names, when it names one; `detail` is the body's `detail`
    as sent (a list of every violation for a 422), `body` the whole decoded body.
    """

    def __init__(
        self,
        status: int,
        message: str,
        *,
        field: str | None = None,
        detail: Any = None,
        body: Any = None,
        method: str = "",
        url: str = "",
    ) -> None:
        self.status = status
        self.message = message
        self.field = field
        self.detail = detail
        self.body = body
        self.method = method
        self.url = url
        where = f" ({method} {url})" if method else ""
        named = f" [field {field}]" if field else ""
        super().__init__(f"HTTP {status}{named}: {message}{where}")


class BadRequest(ApiError):
    """400: the request could not be read (e.g. a Content-Length that is no number)."""


class Unauthorized(ApiError):
    """401: the gateway has a token and the request carried none, or another."""


class NotFound(ApiError):
    """404: an unknown job, model, robot or object id (`field` names which)."""


class Conflict(ApiError):
    """409: the resource's state forbids it (a finished job cancelled, a model that does not fit)."""


class PayloadTooLarge(ApiError):
    """413: the request body is over the gateway's limit (PINNBOT_GATEWAY_MAX_BODY_BYTES)."""


class ValidationError(ApiError):
    """422: invalid input; `field` names the first offending field, `detail` lists them all."""


class TooManyJobs(ApiError):
    """429: too many unfinished training jobs."""


class BadGateway(ApiError):
    """502: a service behind the gateway answered with something unusable."""


class ServiceUnavailable(ApiError):
    """503: a service behind the gateway did not answer in time; `service` names it."""

    @property
    def service(self) -> str | None:
        return self.body.get("service") if isinstance(self.body, dict) else None


class JobFailed(PinnbotError):
    """`Job.wait()` saw the job end `failed` or `cancelled`; `job` is its final record."""

    def __init__(self, job: Job) -> None:
        self.job = job
        super().__init__(f"job {job.job_id} {job.status}: {job.error or 'no error given'}")


class JobTimeout(PinnbotError, TimeoutError):
    """`Job.wait(timeout)` ran out before the job ended; `job` is its last record."""

    def __init__(self, job: Job, timeout: float) -> None:
        self.job = job
        super().__init__(
            f"job {job.job_id} still {job.status} after {timeout} s (progress {job.progress:.0%})"
        )


class NotReady(PinnbotError, TimeoutError):
    """`Client.wait_ready()` timed out; `readiness` is the last answer (None if there was none)."""

    def __init__(self, message: str, readiness: Readiness | None) -> None:
        self.readiness = readiness
        super().__init__(message)


STATUS_ERRORS: dict[int, type[ApiError]] = {
    400: BadRequest,
    401: Unauthorized,
    404: NotFound,
    409: Conflict,
    413: PayloadTooLarge,
    422: ValidationError,
    429: TooManyJobs,
    502: BadGateway,
    503: ServiceUnavailable,
}


def error_for(
    status: int, body: Any, *, text: str = "", method: str = "", url: str = ""
) -> ApiError:
    """The `ApiError` subclass for `status`, with the message and field read from the gateway's
    error body (`{"detail": ..., "field": ..., "message": ...}`)."""
    field = message = detail = None
    if isinstance(body, dict):
        detail = body.get("detail")
        field = body.get("field") if isinstance(body.get("field"), str) else None
        message = body.get("message") if isinstance(body.get("message"), str) else None
        if message is None and isinstance(detail, str):
            message = detail
        if message is None and isinstance(detail, list) and detail:
            message = "; ".join(
                str(d.get("msg", d)) if isinstance(d, dict) else str(d) for d in detail[:5]
            )
    if not message:
        message = text[:500] or f"HTTP {status}"
    cls = STATUS_ERRORS.get(status, ApiError)
    return cls(status, message, field=field, detail=detail, body=body, method=method, url=url)
