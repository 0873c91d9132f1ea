"""The FastAPI app: routes, request logging and metrics, error mapping, and the start-up steps (migrate to head,
install the bootstrap tokens, start the outbox dispatcher)."""

from __future__ import annotations

import logging
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DataError, IntegrityError, OperationalError
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from vrx_api import auth, dashboard
from vrx_api.context import ApiContext
from vrx_api.db import make_engine, make_sessionmaker, transaction
from vrx_api.metrics import ApiMetrics
from vrx_api.queue import OutboxDispatcher, Sender, celery_app, celery_sender
from vrx_api.routes import campaigns, datasets, jobs, operators, sessions, stats, system, trajectories
from vrx_api.settings import ApiSettings
from vrx_schemas.db import upgrade
from vrx_sim.storage.store import TrajectoryStore

log = logging.getLogger("vrx_api")

ADMIN_ID = "op-admin"
SERVICE_ID = "op-service"

DESCRIPTION = """Operators, campaigns, sessions, trajectories (registration, QA, downloads), datasets, exports,
training runs and the worker pool of VRobotix. Every route under /api/v1 takes a bearer token
(`Authorization: Bearer <secret>`) whose role (admin, operator, consumer, service) it checks: 401 for a missing,
unknown, expired or revoked token, 403 naming the roles a route needs."""


def build_context(settings: ApiSettings) -> ApiContext:
    engine = make_engine(settings.resolved_database_url())
    return ApiContext(
        settings=settings,
        engine=engine,
        sessions=make_sessionmaker(engine),
        store=TrajectoryStore.from_url(settings.resolved_store_url()),
    )


def prepare(context: ApiContext) -> None:
    """Migrates the database to head and installs the configured admin and service secrets."""
    admin_secret, service_secret = context.settings.bootstrap_secrets()
    upgrade(context.settings.resolved_database_url())
    with transaction(context.sessions) as session:
        auth.ensure_bootstrap(session, ADMIN_ID, "admin", "admin", admin_secret)
        auth.ensure_bootstrap(session, SERVICE_ID, "services", "service", service_secret)


def create_app(settings: ApiSettings | None = None, *, sender: Sender | None = None, dispatch: bool = True) -> FastAPI:
    """The app for `settings`; `sender` replaces the Celery producer (None: Celery on settings.broker_url),
    `dispatch=False` leaves outbox rows unsent (tests of the outbox itself drive a dispatcher by hand)."""
    settings = settings or ApiSettings()
    settings.bootstrap_secrets()  # refuse to build an app without usable secrets, before touching anything
    context = build_context(settings)
    dispatcher_box: list[OutboxDispatcher] = []

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        prepare(context)
        if dispatch:
            send = sender if sender is not None else celery_sender(celery_app(settings.resolved_broker_url()))
            dispatcher = OutboxDispatcher(
                context.sessions, send, wakeup=context.outbox_wakeup, interval_s=settings.dispatch_interval_s,
                on_sent=metrics.outbox_sent.inc, on_failure=metrics.outbox_failures.inc,
            )  # fmt: skip
            dispatcher.start()
            dispatcher_box.append(dispatcher)
        log.info("api ready", extra={"database": context.engine.url.render_as_string(hide_password=True)})
        try:
            yield
        finally:
            for d in dispatcher_box:
                d.stop()
            context.engine.dispose()

    app = FastAPI(
        title="VRobotix API", version="1", description=DESCRIPTION, lifespan=lifespan,
        openapi_tags=[
            {"name": "system", "description": "Health, readiness, metrics."},
            {"name": "auth", "description": "Token verification and the caller."},
            {"name": "operators", "description": "Operators, their tokens and stats."},
            {"name": "campaigns", "description": "Collection campaigns and their progress."},
            {"name": "sessions", "description": "Teleoperation sessions."},
            {"name": "trajectories", "description": "Registered trajectories, QA, downloads."},
            {"name": "datasets", "description": "Selections of trajectories with splits."},
            {"name": "exports", "description": "Dataset exports and their files."},
            {"name": "training", "description": "Training runs and evaluations."},
            {"name": "workers", "description": "The sim-worker pool."},
            {"name": "stats", "description": "The dashboard's summary."},
        ],
    )  # fmt: skip
    app.state.context = context

    def backlog() -> float:
        try:
            return float(OutboxDispatcher(context.sessions, lambda n, p: None).pending())
        except Exception:
            return float("nan")

    metrics = ApiMetrics(backlog)
    app.state.metrics = metrics
    for module in (system, operators, campaigns, sessions, trajectories, datasets, jobs, stats):
        app.include_router(module.router)
    dashboard.mount(app)
    app.add_middleware(ObserveMiddleware, metrics=metrics)
    _install_error_handlers(app)
    return app


class ObserveMiddleware:
    """One JSON log line and the Prometheus counters per request (route template, method, status, ms); a pure
    ASGI middleware, so it adds no task or stream per request."""

    def __init__(self, app: ASGIApp, metrics: ApiMetrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = 500

        async def observed_send(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, observed_send)
        finally:
            elapsed = time.perf_counter() - start
            route = getattr(scope.get("route"), "path", "unmatched")
            method = scope.get("method", "")
            self.metrics.requests.labels(route, method, str(status)).inc()
            self.metrics.latency.labels(route).observe(elapsed)
            if log.isEnabledFor(logging.INFO):
                log.info(
                    "request", extra={"method": method, "route": route, "status": status,
                                      "ms": round(elapsed * 1000, 2)},
                )  # fmt: skip


def _install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(IntegrityError)
    async def integrity(_: Request, exc: IntegrityError) -> JSONResponse:
        return JSONResponse({"detail": f"conflicts with a stored row: {exc.orig}"}, status_code=409)

    @app.exception_handler(DataError)
    async def data(_: Request, exc: DataError) -> JSONResponse:
        return JSONResponse({"detail": f"a value does not fit its column: {exc.orig}"}, status_code=422)

    @app.exception_handler(OperationalError)
    async def unavailable(_: Request, exc: OperationalError) -> JSONResponse:
        log.error("database unavailable", extra={"error": str(exc.orig)})
        return JSONResponse({"detail": "the database is unavailable: try again later"}, status_code=503)
