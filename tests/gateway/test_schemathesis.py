"""End to end: schemathesis fuzzes every operation of the gateway's OpenAPI spec, valid and
invalid requests, against the real stack; no request may get a 5xx.

Fuzzed training requests are capped by the gateway itself (`max_epochs` 5, 2,000 dataset points
for this stack), and every job a fuzzed request starts is cancelled at once, so that the run
starts no long job.
"""

from __future__ import annotations

import time

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error, response_schema_conformance

from tests.conftest import wait_until
from tests.gateway.test_api import module_stack

pytestmark = pytest.mark.e2e

STACK_ENV = {
    "PINNBOT_PINN_BOOTSTRAP_EPOCHS": "5",
    "PINNBOT_PINN_BOOTSTRAP_N_TRAIN": "100",
    # Not niced: on a busy 2-core machine a niced worker starves and the stack's first model takes minutes.
    "PINNBOT_PINN_TRAIN_NICE": "0",
    "PINNBOT_GATEWAY_MAX_EPOCHS": "5",
    "PINNBOT_GATEWAY_MAX_TRAIN_POINTS": "2000",
}
EXAMPLES = {GenerationMode.POSITIVE: 30, GenerationMode.NEGATIVE: 30}
EXAMPLES_TRAIN = 10
BUDGET_S = 40.0


@pytest.fixture(scope="module")
def base_url(tmp_path_factory):
    with module_stack(tmp_path_factory, "fuzz_stack", STACK_ENV) as st:
        with httpx.Client(base_url=st.base_url, timeout=10) as client:
            wait_until(
                lambda: client.get("/readyz").status_code == 200,
                timeout=60,
                interval=0.2,
                what="/readyz",
            )
        yield st.base_url


def test_fuzzed_requests_never_get_a_server_error(base_url):
    schema = schemathesis.openapi.from_url(f"{base_url}/openapi.json")
    server_errors: list[str] = []
    nonconforming: list[str] = []
    calls = 0
    started = time.monotonic()
    client = httpx.Client(base_url=base_url, timeout=30)

    for result in schema.get_all_operations():
        operation = result.ok()
        for mode, examples in EXAMPLES.items():
            if operation.label == "POST /train":
                examples = EXAMPLES_TRAIN

            @given(case=operation.as_strategy(generation_mode=mode))
            @settings(
                max_examples=examples,
                deadline=None,
                database=None,
                derandomize=True,
                phases=[Phase.explicit, Phase.generate],
                suppress_health_check=list(HealthCheck),
            )
            def exercise(case):
                nonlocal calls
                if time.monotonic() - started > BUDGET_S:
                    return
                response = case.call(base_url=base_url, timeout=30)
                calls += 1
                if operation.label == "POST /train" and response.status_code == 202:  # noqa: B023 - exercise() is called below, in this same iteration
                    client.delete(f"/train/{response.json()['job_id']}")
                try:
                    case.validate_response(response, checks=[not_a_server_error])
                except AssertionError as exc:
                    server_errors.append(
                        f"{operation.label} [{mode.value}] {response.status_code}: {str(exc)[:400]}"  # noqa: B023 - called in this iteration
                    )
                if mode is GenerationMode.POSITIVE and response.status_code < 300:  # noqa: B023 - called in this iteration
                    try:
                        case.validate_response(response, checks=[response_schema_conformance])
                    except AssertionError as exc:
                        nonconforming.append(f"{operation.label}: {str(exc)[:400]}")  # noqa: B023 - called in this iteration

            try:
                exercise()
            except Exception as exc:  # Unsatisfiable: an operation without inputs to break
                if type(exc).__name__ != "Unsatisfiable":
                    raise
    client.close()
    elapsed = time.monotonic() - started
    print(f"schemathesis: {calls} calls in {elapsed:.1f} s")
    assert calls >= 150, f"only {calls} calls within the budget"
    assert not server_errors, "\n".join(server_errors)
    assert not nonconforming, "\n".join(nonconforming)
