"""Prometheus metrics of one app (a registry of its own, so several apps can live in one process)."""

from __future__ import annotations

from collections.abc import Callable

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram


class ApiMetrics:
    def __init__(self, outbox_backlog: Callable[[], float]) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "vrx_api_requests", "HTTP requests by route template, method and status.",
            ["route", "method", "status"], registry=self.registry,
        )  # fmt: skip
        self.latency = Histogram(
            "vrx_api_request_seconds", "Request latency by route template.", ["route"], registry=self.registry,
            buckets=(0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0),
        )  # fmt: skip
        self.registrations = Counter(
            "vrx_api_registrations", "Trajectory registrations by result (new, duplicate, conflict).",
            ["result"], registry=self.registry,
        )  # fmt: skip
        self.outbox_sent = Counter("vrx_api_outbox_sent", "Outbox tasks sent to the broker.", registry=self.registry)
        self.outbox_failures = Counter(
            "vrx_api_outbox_send_failures", "Failed sends (retried with back-off).", registry=self.registry
        )
        backlog = Gauge("vrx_api_outbox_backlog", "Outbox tasks not sent yet.", registry=self.registry)
        backlog.set_function(outbox_backlog)
