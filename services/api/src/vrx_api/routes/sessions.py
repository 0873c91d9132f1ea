"""Teleoperation sessions as the session service reports them, and the live pool view of sim-workers."""

from __future__ import annotations

from datetime import timedelta
from typing import Annotated

import sqlalchemy as sa
from fastapi import APIRouter, Query, Response

from vrx_api.deps import Admin, ContextDep, IdPath, Service, SessionDep
from vrx_api.errors import FORBIDDEN, not_found
from vrx_api.pagination import before, encode
from vrx_api.schemas import Page, SessionIn, SessionOut, SessionPatch, WorkerHeartbeat, WorkerOut
from vrx_schemas.db import utcnow
from vrx_schemas.db.models import Session as SessionRow
from vrx_schemas.db.models import Worker

router = APIRouter(prefix="/api/v1")
FINAL_STATES = ("ended", "lost", "reassigned")


@router.post(
    "/sessions",
    tags=["sessions"],
    summary="Report a session assignment (idempotent: the same id updates the row)",
    response_model=SessionOut,
    responses=FORBIDDEN | {201: {"description": "Created."}, 200: {"description": "Already known: updated."}},
    status_code=201,
)
def report_session(body: SessionIn, session: SessionDep, _: Service, response: Response) -> SessionOut:
    row = session.get(SessionRow, body.id)
    if row is None:
        row = SessionRow(**body.model_dump())
        session.add(row)
    else:
        response.status_code = 200
        for key, value in body.model_dump().items():
            setattr(row, key, value)
    if body.state in FINAL_STATES and row.ended_at is None:
        row.ended_at = utcnow()
    session.commit()
    return SessionOut.model_validate(row)


@router.patch(
    "/sessions/{session_id}",
    tags=["sessions"],
    summary="Change a session's state",
    response_model=SessionOut,
    responses=FORBIDDEN | {404: {"description": "No such session."}},
)
def patch_session(session_id: IdPath, body: SessionPatch, session: SessionDep, _: Service) -> SessionOut:
    row = session.get(SessionRow, session_id)
    if row is None:
        raise not_found("session", session_id)
    row.state = body.state
    if body.worker_id:
        row.worker_id = body.worker_id
    if body.state in FINAL_STATES and row.ended_at is None:
        row.ended_at = utcnow()
    session.commit()
    return SessionOut.model_validate(row)


@router.get(
    "/sessions",
    tags=["sessions"],
    summary="List sessions, newest first; state=live for assigned and active ones",
    response_model=Page[SessionOut],
)
def list_sessions(
    session: SessionDep,
    _: Admin,
    state: Annotated[str | None, Query(pattern="^(live|assigned|active|ended|lost|reassigned)$")] = None,
    operator_id: Annotated[str | None, Query(max_length=128, pattern=r"^[A-Za-z0-9_.\-]+$")] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
    cursor: Annotated[str | None, Query(max_length=512)] = None,
) -> Page[SessionOut]:
    query = sa.select(SessionRow).order_by(SessionRow.started_at.desc(), SessionRow.id.desc()).limit(limit + 1)
    if state == "live":
        query = query.where(SessionRow.state.in_(("assigned", "active")))
    elif state:
        query = query.where(SessionRow.state == state)
    if operator_id:
        query = query.where(SessionRow.operator_id == operator_id)
    if cursor:
        query = query.where(before(SessionRow.started_at, SessionRow.id, cursor))
    rows = list(session.scalars(query))
    more = len(rows) > limit
    rows = rows[:limit]
    return Page[SessionOut](
        items=[SessionOut.model_validate(r) for r in rows],
        next_cursor=encode(rows[-1].started_at, rows[-1].id) if more else None,
    )


@router.put(
    "/workers/{worker_id}",
    tags=["workers"],
    summary="A sim-worker's heartbeat (robots, scenes, load, tick stats)",
    response_model=WorkerOut,
    responses=FORBIDDEN,
)
def heartbeat(
    worker_id: IdPath, body: WorkerHeartbeat, session: SessionDep, context: ContextDep, _: Service
) -> WorkerOut:
    row = session.get(Worker, worker_id)
    if row is None:
        row = Worker(id=worker_id)
        session.add(row)
    for key, value in body.model_dump().items():
        setattr(row, key, value)
    row.last_seen_at = utcnow()
    session.commit()
    return WorkerOut(**_worker_fields(row), live=True)


def _worker_fields(row: Worker) -> dict[str, object]:
    return {
        k: getattr(row, k) for k in ("id", "robots", "scenes", "sessions", "capacity", "tick_stats", "last_seen_at")
    }


@router.get(
    "/workers",
    tags=["workers"],
    summary="The sim-worker pool (live: a heartbeat within the last 10 s)",
    response_model=list[WorkerOut],
)
def list_workers(
    session: SessionDep, context: ContextDep, _: Admin, live: Annotated[bool | None, Query()] = None
) -> list[WorkerOut]:
    horizon = utcnow() - timedelta(seconds=context.settings.worker_live_s)
    query = sa.select(Worker).order_by(Worker.id).limit(1000)
    if live is True:
        query = query.where(Worker.last_seen_at >= horizon)
    elif live is False:
        query = query.where(Worker.last_seen_at < horizon)
    return [WorkerOut(**_worker_fields(r), live=r.last_seen_at >= horizon) for r in session.scalars(query)]
