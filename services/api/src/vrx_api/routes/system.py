"""Liveness, readiness and Prometheus metrics (no auth, not under /api/v1)."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from vrx_api.deps import ContextDep
from vrx_schemas.db import current_revision, head_revision

router = APIRouter(tags=["system"])


@router.get("/healthz", summary="Liveness: the process answers")
def healthz() -> dict[str, str]:
    return {"status": "ok"}


@router.get(
    "/readyz",
    summary="Readiness: the database answers and its schema is at the head migration",
    responses={503: {"description": "Not ready; `detail` says why."}},
)
def readyz(context: ContextDep) -> JSONResponse:
    try:
        revision = current_revision(context.engine)
    except Exception as exc:  # any driver error means: not ready
        return JSONResponse({"status": "unavailable", "detail": f"database: {exc}"}, status_code=503)
    head = head_revision()
    if revision != head:
        return JSONResponse(
            {"status": "unavailable", "detail": f"database at migration {revision}, head is {head}"}, status_code=503
        )
    return JSONResponse({"status": "ready", "migration": revision})


@router.get("/metrics", summary="Prometheus metrics", response_class=Response)
def metrics(request: Request) -> Response:
    return Response(generate_latest(request.app.state.metrics.registry), media_type=CONTENT_TYPE_LATEST)
