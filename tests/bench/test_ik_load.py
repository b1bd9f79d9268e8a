"""bench.ik_load, the open-loop generator of bench.replicas: it sends on its clock whatever the
answers do, counts what comes back, and tells a server within its capacity from one past it. The
far side is a queryable in this test process (a server of known capacity), over a real router."""

from __future__ import annotations

import threading
import time

import pytest

from bench.ik_load import offer, worker
from services.common.bus import open_session
from services.common.settings import ServiceSettings

pytestmark = pytest.mark.transport

KEY = "pinnbot/test/ik_load"


@pytest.fixture
def server(router_endpoint):
    """A queryable answering one query at a time, each after `service_s` (capacity 1 / service_s)."""
    state = {"service_s": 0.0, "answered": 0}
    one_at_a_time = threading.Lock()

    def on_query(query) -> None:
        with one_at_a_time:
            time.sleep(state["service_s"])
            query.reply(query.key_expr, b'{"ok": true}')
            state["answered"] += 1

    session = open_session(ServiceSettings(zenoh_mode="client", zenoh_connect=[router_endpoint]))
    queryable = session.declare_queryable(KEY, on_query)
    try:
        yield router_endpoint, state
    finally:
        queryable.undeclare()
        session.close()


def test_the_offered_rate_is_sent_on_the_clock_and_every_answer_counted(server):
    endpoint, state = server
    out = worker(endpoint, [KEY], seconds=1.0, rate=300.0, targets=1, timeout_s=1.0)
    assert out["offered"] == 300 and out["shed"] == 0
    assert out["answered"] == 300 == state["answered"] and out["failed"] == 0
    assert out["sent_for_s"] >= 0.9  # 300 queries spread over the second, not sent at once
    assert out["latency"]["count"] == 300


def test_a_server_past_its_capacity_is_told_apart_from_one_within_it(server):
    endpoint, state = server
    state["service_s"] = 0.002  # 500 answers/s at most: ten times what is offered first
    within = offer(endpoint, [KEY], seconds=1.0, rate=50.0, targets=1, generators=1, timeout_s=2.0)
    assert within["within_capacity"], within
    assert within["answered_share"] == 1.0 and within["failed"] == 0
    state["service_s"] = 0.01  # 100 answers/s at most: five times less than is offered next
    past = offer(endpoint, [KEY], seconds=1.0, rate=500.0, targets=1, generators=1, timeout_s=1.0)
    assert not past["within_capacity"], past
    # Offered on the clock all the same (an open loop does not slow down with the server) ...
    assert past["offered"] == 500
    # ... and what came back is the server's rate, not the offered one; the rest timed out.
    assert past["answered_per_s"] <= 150 and past["failed"] > 0
