"""The library's one client of the gateway: a `pinnbot_client.Client` (clients/python), and the
keywords' failure for what it raises."""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from urllib.parse import urlsplit

from pinnbot_client import ApiError, Client, PinnbotError


class GatewayError(AssertionError):
    """A gateway answer that the keyword did not expect; the message names route and status."""


class GatewayClient:
    """The gateway as the keywords see it: `api`, one `pinnbot_client.Client` (a kept-alive
    connection; the bearer token, if any, with every request), and `errors()`, around its calls."""

    def __init__(self, base_url: str, api_token: str | None, request_timeout: float) -> None:
        self.base_url = base_url.rstrip("/")
        self.api = Client(self.base_url, api_token or None, timeout=request_timeout)

    @contextmanager
    def errors(self) -> Iterator[None]:
        """The client's errors as `GatewayError`: `GET /robots/arm0/state answered 503: {...}`
        for an error status (the gateway's answer as it sent it), the client's own message
        (method, URL, e.g. `ConnectError`) when there was no answer."""
        try:
            yield
        except ApiError as exc:
            raise GatewayError(answered(exc)) from None
        except PinnbotError as exc:
            raise GatewayError(str(exc)) from None

    def close(self) -> None:
        self.api.close()


def answered(exc: ApiError) -> str:
    """`<method> <path> answered <status>: <body>` of an error answer."""
    if exc.body is None:
        text = exc.message
    else:
        # As the gateway (Starlette's JSONResponse) wrote it: compact, not ASCII-escaped.
        text = json.dumps(exc.body, separators=(",", ":"), ensure_ascii=False)
    return f"{exc.method} {urlsplit(exc.url).path} answered {exc.status}: {text[:500]}"
