"""Prometheus text: per-stage latency histograms, IK calls, dropped messages per service and
kind, jobs by status. One `CollectorRegistry` per app, so that two apps in one process (tests)
never share or collide.

The stack's numbers are collected at scrape time from every service's `stats` queryable and the
loop's `loop/latency` queryable of each robot. A service keeps a bounded window of recent latency
samples, so the histograms describe that window rather than all time.
"""

from __future__ import annotations

import logging
import math

from fastapi import APIRouter, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, Counter, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily
from prometheus_client.registry import Collector

from services.gateway.bus_client import BusClient
from services.gateway.bus_query import RemoteError, ServiceUnavailable
from services.gateway.jobstore import JobStore

log = logging.getLogger(__name__)

router = APIRouter(tags=["metrics"])

LATENCY_BUCKETS_S = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0)
IK_COUNTER_NAMES = ("ik_calls", "ik_requests", "ik_queries", "ik", "ik_answers")
"""Names under which a service's stats count the IK calls it served."""


def _histogram(samples_ms: list[float]) -> tuple[list[tuple[str, float]], float]:
    seconds = sorted(s / 1e3 for s in samples_ms if math.isfinite(s))
    buckets, i = [], 0
    for bound in LATENCY_BUCKETS_S:
        while i < len(seconds) and seconds[i] <= bound:
            i += 1
        buckets.append((repr(bound), float(i)))
    buckets.append(("+Inf", float(len(seconds))))
    return buckets, sum(seconds)


class StackCollector(Collector):
    def __init__(self, bus: BusClient, store: JobStore, robots: list[str]) -> None:
        self.bus = bus
        self.store = store
        self.robots = list(robots)

    def describe(self):
        return []  # names vary with the stack; collected at scrape time only

    def collect(self):
        try:
            yield from self._collect()
        except Exception as exc:  # noqa: BLE001 - a scrape must never fail
            log.warning("metrics collection failed: %s", exc)

    def _collect(self):
        stats = self.bus.service_stats()
        latency = HistogramMetricFamily(
            "pinnbot_stage_latency_seconds",
            "Latency per stage over each service's recent samples",
            labels=["service", "stage"],
        )
        dropped = CounterMetricFamily(
            "pinnbot_dropped_messages",
            "Malformed messages dropped, per service and message kind",
            labels=["service", "instance", "kind"],
        )
        events = CounterMetricFamily(
            "pinnbot_service_events",
            "Counters each service reports",
            labels=["service", "instance", "name"],
        )
        ik_calls = CounterMetricFamily(
            "pinnbot_ik_calls", "IK calls served, per service", labels=["service", "instance"]
        )
        for s in stats:
            for stage, samples in sorted(s.latency_ms.items()):
                buckets, total = _histogram(samples)
                latency.add_metric([s.service, stage], buckets, total)
            for kind, n in sorted(s.dropped.items()):
                dropped.add_metric([s.service, s.instance, kind], float(n))
            for name, n in sorted(s.counters.items()):
                events.add_metric([s.service, s.instance, name], float(n))
                if name in IK_COUNTER_NAMES:
                    ik_calls.add_metric([s.service, s.instance], float(n))
        yield latency
        yield dropped
        yield events
        yield ik_calls

        quantiles = GaugeMetricFamily(
            "pinnbot_loop_latency_quantile_seconds",
            "The loop's per-stage latency quantiles",
            labels=["robot", "stage", "quantile"],
        )
        for robot in self.robots:
            try:
                stages = self.bus.loop_latency(robot).stages
            except (ServiceUnavailable, RemoteError):
                continue  # the loop is down: its quantiles are absent, `pinnbot_service_up` says why
            for stage, summary in stages.items():
                for name, value in (("0.5", summary.p50), ("0.99", summary.p99)):
                    if math.isfinite(value):
                        quantiles.add_metric([robot, stage, name], value / 1e3)
        yield quantiles

        jobs = GaugeMetricFamily(
            "pinnbot_jobs", "Training jobs in the job store, by status", labels=["status"]
        )
        for status, n in self.store.counts_by_status().items():
            jobs.add_metric([status], float(n))
        yield jobs

        up = GaugeMetricFamily(
            "pinnbot_service_up",
            "1 while the service's liveliness token is present",
            labels=["service"],
        )
        for service, alive in self.bus.services_alive().items():
            up.add_metric([service], 1.0 if alive else 0.0)
        yield up


class ApiMetrics:
    """The app's registry: the gateway's own counters and the stack collector."""

    def __init__(self, bus: BusClient, store: JobStore, robots: list[str]) -> None:
        self.registry = CollectorRegistry(auto_describe=False)
        self.ik_calls = Counter(
            "pinnbot_gateway_ik_calls", "POST /infer calls answered by pinn", registry=self.registry
        )
        self.ik_targets = Counter(
            "pinnbot_gateway_ik_targets", "Targets in POST /infer calls", registry=self.registry
        )
        self.ik_rejected = Counter(
            "pinnbot_gateway_ik_rejected", "POST /infer calls pinn refused", registry=self.registry
        )
        self.registry.register(StackCollector(bus, store, robots))

    def render(self) -> bytes:
        return generate_latest(self.registry)


@router.get(
    "/metrics",
    response_class=Response,
    responses={
        200: {"content": {"text/plain": {}}, "description": "Prometheus text exposition format"}
    },
    summary="Prometheus metrics of the whole stack",
)
def read_metrics(request: Request) -> Response:
    return Response(content=request.app.state.metrics.render(), media_type=CONTENT_TYPE_LATEST)
