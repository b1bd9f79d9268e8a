"""Keywords: is the gateway there and ready."""

from __future__ import annotations

import json
import time
from datetime import timedelta

from pinnbot_client import ApiError, PinnbotError
from robot.api import logger
from robot.api.deco import keyword

from .client import answered
from .context import Component
from .geometry import seconds

JOB_POLL_INTERVAL_S = 0.5


class GatewayKeywords(Component):
    @keyword("Wait Until Gateway Is Ready")
    def wait_until_gateway_is_ready(self, timeout: timedelta = timedelta(minutes=2)) -> dict:
        """Polls `GET /readyz` until it answers 200 and returns its body.

        Ready means: Zenoh connected, every service's liveliness token present and a model
        deployed. While it answers 503 the body (what is missing) goes into the log each time it
        changes; a refused connection counts as not ready yet. Fails after ``timeout`` with the
        last answer.
        """
        deadline = time.monotonic() + seconds(timeout)
        last = None
        while True:
            try:
                readiness = self._api.ready()  # a 503 (not ready) is an answer, not an error
                text = json.dumps(readiness.body, separators=(",", ":"), ensure_ascii=False)
                answer = f"{200 if readiness.ready else 503} {text[:500]}"
                if readiness.ready:
                    logger.info(f"gateway ready: {text[:500]}")
                    return readiness.body
            except ApiError as exc:
                answer = answered(exc)
            except PinnbotError as exc:  # no answer (refused, reset, timed out): not ready yet
                answer = str(exc)
            if answer != last:
                logger.info(f"not ready yet: {answer}")
                last = answer
            if time.monotonic() > deadline:
                raise AssertionError(
                    f"gateway {self._gateway.base_url} not ready after {seconds(timeout):g} s: {last}"
                )
            time.sleep(JOB_POLL_INTERVAL_S)

    @keyword("Gateway Should Be Alive")
    def gateway_should_be_alive(self) -> None:
        """Fails unless `GET /healthz` answers 200."""
        with self._gateway.errors():
            self._api.health()
