"""Every rejection is a 4xx whose body names the field; nothing a client sends becomes a 5xx.

FastAPI's own 422 handler echoes the offending input, and a NaN or Infinity there cannot be
encoded as JSON, which turns the 422 into a 500; the handler here never echoes the input, only
the location, the message and the error type. The body size limit is an ASGI middleware that
answers 413 before any route parses the body.
"""

from __future__ import annotations

import json
import logging
import math

from fastapi import FastAPI, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from services.gateway.bus_query import RemoteError, ServiceUnavailable

log = logging.getLogger(__name__)


def _finite_or_none(value: object) -> object:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_none(v) for v in value]
    return value


class SafeJSONResponse(JSONResponse):
    """JSON in which a non-finite number (a NaN loss from a diverged job) becomes null instead of
    failing the response with a 500."""

    def render(self, content: object) -> bytes:
        try:
            return json.dumps(
                content, ensure_ascii=False, allow_nan=False, separators=(",", ":")
            ).encode()
        except ValueError:
            return json.dumps(
                _finite_or_none(content), ensure_ascii=False, allow_nan=False, separators=(",", ":")
            ).encode()


class ApiError(HTTPException):
    """An HTTP error whose body names the field (or path parameter) it is about."""

    def __init__(
        self, status_code: int, detail: str, field: str | None = None, headers: dict | None = None
    ) -> None:
        super().__init__(status_code=status_code, detail=detail, headers=headers)
        self.field = field


def field_error(
    field: str, message: str, kind: str = "value_error", where: str = "body"
) -> RequestValidationError:
    """A 422 in the same shape as a schema violation, for checks the schema cannot express."""
    return RequestValidationError(
        [{"loc": (where, *field.split(".")), "msg": message, "type": kind}]
    )


def _safe(value: object) -> object:
    """JSON-safe copy of a small error context value (non-finite floats become strings)."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return str(value)


def validation_errors(errors) -> list[dict]:
    out = []
    for error in errors:
        loc = list(error.get("loc", ()))
        if error.get("type") == "json_invalid" and len(loc) == 2 and isinstance(loc[1], int):
            # FastAPI puts the character offset where the field would be.
            error = {
                **error,
                "loc": ("body",),
                "msg": f"{error.get('msg', 'JSON decode error')} at character {loc[1]}",
            }
        item = {
            "loc": [str(p) if not isinstance(p, int) else p for p in error.get("loc", ())],
            "msg": str(error.get("msg", "invalid")),
            "type": str(error.get("type", "value_error")),
        }
        ctx = error.get("ctx")
        if isinstance(ctx, dict):
            # Bounds such as {"le": 100000} help; an exception object or the input do not.
            item["ctx"] = {k: _safe(v) for k, v in ctx.items() if k != "error"}
        out.append(item)
    return out


UNION_TAGS = {"robot": {"planar2r", "urdf"}}
"""Tags pydantic puts in an error's location after a tagged union's field: `robot.link_lengths`
is what the client sent, not `robot.planar2r.link_lengths`."""


def _field_of(loc: list) -> str:
    parts = [str(p) for p in loc]
    if parts and parts[0] in ("body", "query", "path", "header"):
        parts = parts[1:]
    parts = [p for i, p in enumerate(parts) if not (i and p in UNION_TAGS.get(parts[i - 1], ()))]
    return ".".join(parts) or "body"


def _validation_response(errors: list[dict]) -> JSONResponse:
    first = errors[0] if errors else {"loc": ["body"], "msg": "invalid request"}
    field = _field_of(first["loc"])
    message = "; ".join(f"{_field_of(e['loc'])}: {e['msg']}" for e in errors[:5])
    return JSONResponse(
        status_code=422, content={"detail": errors, "field": field, "message": message}
    )


async def _on_request_validation(_request: Request, exc: RequestValidationError) -> JSONResponse:
    return _validation_response(validation_errors(exc.errors()))


async def _on_pydantic_validation(_request: Request, exc: ValidationError) -> JSONResponse:
    return _validation_response(validation_errors(exc.errors(include_input=False)))


async def _on_http(_request: Request, exc: HTTPException) -> JSONResponse:
    body = {"detail": exc.detail}
    if isinstance(exc, ApiError) and exc.field:
        body["field"] = exc.field
    return JSONResponse(status_code=exc.status_code, content=body, headers=exc.headers)


async def _on_unavailable(_request: Request, exc: ServiceUnavailable) -> JSONResponse:
    return JSONResponse(status_code=503, content={"detail": str(exc), "service": exc.service})


async def _on_remote(_request: Request, exc: RemoteError) -> JSONResponse:
    status = exc.status if exc.status and 400 <= exc.status < 500 else (422 if exc.field else 502)
    body = {"detail": f"{exc.service}: {exc.message}"}
    if exc.field:
        body["field"] = exc.field
    return JSONResponse(status_code=status, content=body)


async def _on_unexpected(_request: Request, exc: Exception) -> JSONResponse:
    log.exception("unhandled error: %s", exc)
    return JSONResponse(
        status_code=500, content={"detail": f"internal error: {type(exc).__name__}"}
    )


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(RequestValidationError, _on_request_validation)
    app.add_exception_handler(ValidationError, _on_pydantic_validation)
    app.add_exception_handler(HTTPException, _on_http)
    app.add_exception_handler(ServiceUnavailable, _on_unavailable)
    app.add_exception_handler(RemoteError, _on_remote)
    app.add_exception_handler(Exception, _on_unexpected)


ARROW_STREAM = b"application/vnd.apache.arrow.stream"


class BodySizeLimit:
    """Answers 413 to a request body over `max_bytes`, announced (Content-Length) or streamed;
    an Apache Arrow body (`POST /infer`'s binary batches) over `binary_max_bytes`."""

    def __init__(self, app: ASGIApp, max_bytes: int, binary_max_bytes: int | None = None) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.binary_max_bytes = binary_max_bytes or max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length = None
        max_bytes = self.max_bytes
        for name, value in scope.get("headers", ()):
            if name == b"content-type" and value.split(b";", 1)[0].strip().lower() == ARROW_STREAM:
                max_bytes = self.binary_max_bytes
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    length = int(value)
                except ValueError:
                    await self._reject(
                        send, 400, "Content-Length is not a number", "content-length"
                    )
                    return
        if length is not None and length > max_bytes:
            await self._too_large(send, length, max_bytes)
            return
        if length is not None or scope.get("method") in ("GET", "HEAD", "OPTIONS"):
            await self.app(scope, receive, send)
            return
        # A chunked body: read it up to the limit before the app sees it, then replay it.
        buffered: list[Message] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] != "http.request":
                buffered.append(message)
                break
            size += len(message.get("body", b""))
            if size > max_bytes:
                await self._too_large(send, size, max_bytes)
                return
            buffered.append(message)
            if not message.get("more_body", False):
                break

        async def replay() -> Message:
            if buffered:
                return buffered.pop(0)
            return await receive()

        await self.app(scope, replay, send)

    async def _too_large(self, send: Send, size: int, max_bytes: int) -> None:
        await self._reject(
            send,
            413,
            f"request body of {size}+ bytes exceeds the limit of {max_bytes} bytes",
            "body",
        )

    @staticmethod
    async def _reject(send: Send, status: int, detail: str, field: str) -> None:
        body = json.dumps({"detail": detail, "field": field}).encode()
        await send(
            {
                "type": "http.response.start",
                "status": status,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})


_DESCRIPTIONS = {
    401: "Missing or wrong bearer token (when PINNBOT_API_TOKEN is set)",
    404: "Unknown id",
    409: "Conflicts with the resource's state",
    413: "Request body too large",
    429: "Too many unfinished jobs",
    422: "Invalid request; `field` names the first offending field",
    502: "A service answered with something unusable",
    503: "A service did not answer in time",
}


def responses(*codes: int) -> dict[int | str, dict]:
    """OpenAPI `responses=` for the error codes a route may answer."""
    from services.gateway.api.schemas import ErrorPublic

    return {code: {"model": ErrorPublic, "description": _DESCRIPTIONS[code]} for code in codes}
