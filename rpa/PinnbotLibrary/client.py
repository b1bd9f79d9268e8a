"""The library's one HTTP client of the gateway."""

from __future__ import annotations

from typing import Any

import httpx


class GatewayError(AssertionError):
    """A gateway answer that the keyword did not expect; the message names route and status."""


class GatewayClient:
    """One httpx client for the gateway; the bearer token (if any) goes with every request."""

    def __init__(self, base_url: str, api_token: str | None, request_timeout: float) -> None:
        self.base_url = base_url.rstrip("/")
        headers = {"Accept": "application/json"}
        if api_token:
            headers["Authorization"] = f"Bearer {api_token}"
        self.client = httpx.Client(base_url=self.base_url, headers=headers, timeout=request_timeout)

    def request(
        self,
        method: str,
        path: str,
        *,
        json_body: Any = None,
        params: dict | None = None,
        expect: tuple[int, ...] = (200,),
        timeout: float | None = None,
    ) -> httpx.Response:
        kwargs: dict[str, Any] = {}
        if json_body is not None:
            kwargs["json"] = json_body
        if params is not None:
            kwargs["params"] = params
        if timeout is not None:
            kwargs["timeout"] = timeout
        try:
            response = self.client.request(method, path, **kwargs)
        except httpx.HTTPError as exc:
            raise GatewayError(
                f"{method} {self.base_url}{path}: {type(exc).__name__}: {exc}"
            ) from None
        if response.status_code not in expect:
            raise GatewayError(
                f"{method} {path} answered {response.status_code} (expected {', '.join(map(str, expect))}): "
                f"{response.text[:500]}"
            )
        return response

    def get_json(self, path: str, **kwargs: Any) -> Any:
        return self.request("GET", path, **kwargs).json()

    def close(self) -> None:
        self.client.close()


def json_or_text(response: httpx.Response) -> Any:
    try:
        return response.json()
    except ValueError:
        return response.text
