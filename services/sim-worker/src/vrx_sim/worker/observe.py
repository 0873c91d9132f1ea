"""A worker's health and Prometheus metrics over HTTP (VRX_WORKER_METRICS_PORT; off unless set).

``GET /healthz``: 200 while the tick loop runs, 503 once it has stopped (a failed or finished worker: restart it).
``GET /readyz``: 200 while it accepts sessions; 503 while draining or full (its capacity, or its tick budget: see
vrx_sim.worker.budget), the body saying which.
``GET /metrics``: the Prometheus text format. Nothing is counted on the tick path for it: every value is read at
scrape time from what the worker keeps anyway (its load, the scheduler's counters, the spool's ready folder), so a
scrape costs the ticks nothing but the GIL for about a millisecond.

The server is one thread answering one request at a time (scrapes come every few seconds). Beside a real-time
tick thread it runs real-time one priority below it, as every helper that takes the GIL (vrx_sim.worker.cpu).
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Iterator
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, HTTPServer
from typing import TYPE_CHECKING

from prometheus_client import CollectorRegistry, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, InfoMetricFamily, Metric
from prometheus_client.registry import Collector

from vrx_sim.worker import cpu

if TYPE_CHECKING:
    from vrx_sim.storage import Spool
    from vrx_sim.worker.runtime import WorkerRuntime

log = logging.getLogger(__name__)

PROMETHEUS_CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"


def health(runtime: WorkerRuntime) -> tuple[int, dict[str, object]]:
    """/healthz: whether the tick loop runs."""
    body: dict[str, object] = {"worker_id": runtime.worker_id, "ticking": runtime.alive}
    if runtime.alive:
        return HTTPStatus.OK, {"status": "ok", **body}
    return HTTPStatus.SERVICE_UNAVAILABLE, {"status": "stopped", **body}


def readiness(runtime: WorkerRuntime) -> tuple[int, dict[str, object]]:
    """/readyz: whether the worker takes new sessions (ticking, not draining, below its capacity)."""
    load = runtime.load()
    body: dict[str, object] = {"worker_id": runtime.worker_id, "sessions": load.sessions, "capacity": load.capacity}
    if load.HasField("session_tick_us"):
        body["session_tick_us"] = round(load.session_tick_us, 1)
    if not runtime.alive:
        return HTTPStatus.SERVICE_UNAVAILABLE, {"status": "stopped", **body}
    if load.draining:
        return HTTPStatus.SERVICE_UNAVAILABLE, {"status": "draining", **body}
    if load.sessions >= load.capacity:
        return HTTPStatus.SERVICE_UNAVAILABLE, {"status": "full", **body}
    return HTTPStatus.OK, {"status": "ready", **body}


class WorkerCollector(Collector):
    """The worker's metrics, read from the runtime (and its spool) at each scrape."""

    def __init__(self, runtime: WorkerRuntime, spool: Spool | None = None) -> None:
        self.runtime = runtime
        self.spool = spool

    def collect(self) -> Iterator[Metric]:
        rt = self.runtime
        load, st = rt.load(), rt.stats()

        def gauge(name: str, doc: str, value: float) -> GaugeMetricFamily:
            return GaugeMetricFamily(f"vrx_worker_{name}", doc, value=value)

        def counter(name: str, doc: str, value: float) -> CounterMetricFamily:
            return CounterMetricFamily(f"vrx_worker_{name}", doc, value=value)

        yield InfoMetricFamily("vrx_worker", "The worker's identity.", value={"worker_id": rt.worker_id})
        yield gauge("up", "1 while the tick loop runs.", float(rt.alive))
        yield gauge("sessions", "Sessions hosted now.", load.sessions)
        yield gauge("capacity", "Sessions it accepts at most now (configured, or its tick budget).", load.capacity)
        if load.HasField("session_tick_us"):
            yield gauge(
                "session_tick_seconds",
                "Wall time of one session's tick, the median over the last second (it sets the tick budget).",
                load.session_tick_us / 1e6,
            )
        yield gauge("draining", "1 after SIGTERM: no new sessions.", float(load.draining))
        yield gauge("tick_rate_hz", "Ticks per second, over the last second.", st.tick_rate_hz)
        yield gauge("tick_busy_pct", "Share of the last second spent inside ticks.", st.busy_pct)
        yield gauge("tick_oncpu_pct", "Share of the last second's tick time the tick thread ran.", st.oncpu_pct)
        yield gauge("tick_backlog", "Ticks due now and not yet run.", st.backlog)
        yield gauge(
            "tick_lateness_max_ms", "The latest a tick started after its deadline, since start.", st.max_lateness_ms
        )
        yield gauge("tick_duration_max_us", "The longest tick, since start.", st.max_tick_us)
        yield counter("ticks", "Ticks run.", st.ticks)
        yield counter("working_ticks", "Ticks that simulated an episode.", st.working_ticks)
        yield counter("late_ticks", "Working ticks that started after their deadline and its tolerance.", st.late_ticks)
        yield counter("late_ticks_host", "Of the late ticks, those the host's steal made late.", st.late_host_ticks)
        yield counter(
            "late_ticks_behind", "Of the other late ticks, those the tick before ran past.", st.late_behind_ticks
        )
        yield counter("tick_stolen_seconds", "Wall time the host took from the tick threads.", st.stolen_ms / 1e3)
        stages = GaugeMetricFamily(
            "vrx_worker_tick_stage_us", "Mean time per call of each stage of a tick, since start.", labels=["stage"]
        )
        for name, us in st.stages_us.items():
            stages.add_metric([name], us)
        yield stages
        yield counter("inputs_received", "Operator inputs received, every session.", rt.inputs_received)
        yield counter("inputs_malformed", "Operator inputs that did not parse (dropped).", rt.malformed_inputs)
        yield counter("episodes_started", "Episodes started.", rt.episodes_started)
        yield counter("episodes_ended", "Episodes ended (any outcome).", rt.episodes_ended)
        yield gauge("realtime", "1 when the tick thread runs real-time.", float(load.realtime))
        if load.HasField("realtime_cap_pct"):
            yield gauge(
                "realtime_cap_pct",
                "The kernel's cap on real-time threads, percent of each period (kernel.sched_rt_runtime_us).",
                load.realtime_cap_pct,
            )
        if self.spool is not None:
            yield gauge(
                "spool_ready", "Closed trajectories awaiting upload or registration.", len(self.spool.ready_names())
            )


class _Handler(BaseHTTPRequestHandler):
    server: ObserveServer

    def do_GET(self) -> None:
        path = self.path.split("?", 1)[0]
        srv = self.server
        try:
            if path == "/healthz":
                self._json(*health(srv.runtime))
            elif path == "/readyz":
                self._json(*readiness(srv.runtime))
            elif path == "/metrics":
                self._send(HTTPStatus.OK, generate_latest(srv.registry), PROMETHEUS_CONTENT_TYPE)
            else:
                self._json(HTTPStatus.NOT_FOUND, {"error": f"no {path}: try /healthz, /readyz or /metrics"})
        except Exception:  # a bug here must not take the worker down: say so and go on
            log.exception("answering %s failed", path)
            self._json(HTTPStatus.INTERNAL_SERVER_ERROR, {"error": "internal error (logged)"})

    def _json(self, status: int, body: dict[str, object]) -> None:
        self._send(status, json.dumps(body).encode(), "application/json")

    def _send(self, status: int, body: bytes, content_type: str) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, format: str, *args: object) -> None:
        log.debug("http: " + format, *args)


class ObserveServer(HTTPServer):
    """The worker's /healthz, /readyz and /metrics on (host, port); port 0 takes a free one (see `port`)."""

    def __init__(self, runtime: WorkerRuntime, host: str, port: int, spool: Spool | None = None) -> None:
        super().__init__((host, port), _Handler)
        self.runtime = runtime
        self.registry = CollectorRegistry()
        self.registry.register(WorkerCollector(runtime, spool))
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        return int(self.server_address[1])

    def start(self) -> None:
        priority = self.runtime.worker_settings.realtime_priority

        def run() -> None:
            cpu.helper_thread(priority, "the metrics thread")
            self.serve_forever(poll_interval=0.5)

        self._thread = threading.Thread(target=run, name=f"vrx-observe-{self.runtime.worker_id}", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        if self._thread is not None:
            self.shutdown()
            self._thread.join()
            self._thread = None
        self.server_close()
