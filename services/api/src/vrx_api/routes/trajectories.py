"""Trajectories: registration by sim-workers (idempotent by content hash, automatic QA, replay enqueued in the
same transaction), filtered keyset listing, replay results, human QA labels, and downloads."""

from __future__ import annotations

import functools
import math
from typing import Annotated, Any, cast

import sqlalchemy as sa
from fastapi import APIRouter, HTTPException, Query, Request, Response
from sqlalchemy.orm import Session

from vrx_api import qa
from vrx_api.context import ApiContext
from vrx_api.deps import Admin, ContextDep, IdPath, Service, SessionDep, TrajectoryReader
from vrx_api.errors import FORBIDDEN, Responses, conflict, forbidden, not_found
from vrx_api.metrics import ApiMetrics
from vrx_api.pagination import before, encode
from vrx_api.responses import json_response
from vrx_api.schemas import (
    Page,
    QaLabelIn,
    QaLabelOut,
    TrajectoryOut,
    TrajectoryPatch,
    TrajectoryRecordIn,
    UTCTime,
)
from vrx_api.store import download_response
from vrx_schemas.db import utcnow
from vrx_schemas.db.models import OutboxTask, QaLabel, Trajectory
from vrx_schemas.tasks import VERIFY_TRAJECTORY, VerifyTrajectory

router = APIRouter(prefix="/api/v1", tags=["trajectories"])
NOT_FOUND: Responses = {404: {"description": "No such trajectory (operators see their own only)."}}
TRAJECTORIES = cast(sa.Table, Trajectory.__table__)
OUTBOX = cast(sa.Table, OutboxTask.__table__)
IdQuery = Annotated[str | None, Query(max_length=128, pattern=r"^[A-Za-z0-9_.\-]+$")]


def _existing(session: Session, body: TrajectoryRecordIn) -> Trajectory | None:
    """The registered trajectory this record repeats; 409 when it clashes with one (naming which way)."""
    rows = session.scalars(
        sa.select(Trajectory).where(sa.or_(Trajectory.id == body.episode_id, Trajectory.sha256 == body.sha256))
    ).all()
    for row in rows:
        if row.id == body.episode_id and row.sha256 == body.sha256:
            return row
    for row in rows:
        if row.id == body.episode_id:
            raise conflict(f"episode {body.episode_id} is registered with sha256 {row.sha256}, not {body.sha256}")
        raise conflict(f"content {body.sha256} is registered as episode {row.id}, not {body.episode_id}")
    return None


@router.post(
    "/trajectories",
    status_code=201,
    summary="Register an uploaded trajectory (sim-workers; idempotent by episode id and sha256)",
    response_model=TrajectoryOut,
    responses=FORBIDDEN
    | {
        200: {"description": "Already registered with the same content: nothing changed."},
        409: {"description": "The episode id is registered with other content, or the content under another id."},
    },
)
def register(body: TrajectoryRecordIn, context: ContextDep, request: Request, _: Service) -> Response:
    # The session is opened here, not by a dependency: one thread hop per registration, not three.
    with context.sessions() as session:
        return _register(session, body, context, request.app.state.metrics)


def _register(session: Session, body: TrajectoryRecordIn, context: ApiContext, metrics: ApiMetrics) -> Response:
    record = body.model_dump()
    problems = qa.record_problems(record)
    record["id"] = record.pop("episode_id")
    if not math.isfinite(record["duration_s"]):
        record["duration_s"] = 0.0
    now = utcnow()
    row: dict[str, Any] = record | {
        "registered_at": now, "metrics": None, "qa_auto": qa.verdict(problems), "qa_problems": problems,
        "qa_file_checked_at": None, "qa_label": None, "qa_reason": None, "replay_state": "pending",
        "replay_detail": None,
    }  # fmt: skip
    # The common case in one statement per table: insert unless the id or the content is there already. The
    # statements are built once and take their values as parameters, so SQLAlchemy compiles each only once.
    insert_trajectory, insert_task = _statements(tuple(row))
    if session.execute(insert_trajectory, row).first() is not None:
        task = VerifyTrajectory(
            trajectory_id=row["id"], object_key=row["object_key"], sha256=row["sha256"], campaign_id=row["campaign_id"]
        )
        session.execute(
            insert_task,
            {"task_name": VERIFY_TRAJECTORY, "payload": task.model_dump(mode="json"), "created_at": now, "attempts": 0,
             "next_attempt_at": now},
        )  # fmt: skip
        session.commit()
        context.outbox_written()
        metrics.registrations.labels("new").inc()
        return json_response(TrajectoryOut.model_validate(row), 201)
    session.rollback()
    try:
        existing = _existing(session, body)
    except HTTPException:
        metrics.registrations.labels("conflict").inc()
        raise
    if existing is None:  # it was there a moment ago: deleted since (no route deletes): let the worker retry
        raise HTTPException(503, f"episode {body.episode_id} could not be registered: try again")
    metrics.registrations.labels("duplicate").inc()
    return json_response(TrajectoryOut.model_validate(existing), 200)


@functools.cache
def _statements(columns: tuple[str, ...]) -> tuple[Any, Any]:
    """The registration's two INSERTs: the trajectory (`columns`) unless its id or content exists, returning its
    id when inserted; and its outbox task. Text with typed parameters, because SQLAlchemy does not cache the
    compiled form of a dialect's ``on_conflict_do_nothing`` insert (it would compile it on every request);
    ``ON CONFLICT DO NOTHING ... RETURNING`` reads the same on PostgreSQL and SQLite."""
    names = ", ".join(columns)
    values = ", ".join(f":{c}" for c in columns)
    insert_trajectory = sa.text(
        f"INSERT INTO {TRAJECTORIES.name} ({names}) VALUES ({values}) ON CONFLICT DO NOTHING RETURNING id"
    ).bindparams(*(sa.bindparam(c, type_=TRAJECTORIES.c[c].type) for c in columns))
    return insert_trajectory, sa.insert(OUTBOX)


@router.get(
    "/trajectories",
    summary="List trajectories, newest first, with filters (operators: their own)",
    response_model=Page[TrajectoryOut],
)
def list_trajectories(
    session: SessionDep,
    principal: TrajectoryReader,
    campaign_id: IdQuery = None,
    operator_id: IdQuery = None,
    task: IdQuery = None,
    status: Annotated[str | None, Query(pattern="^(succeeded|failed|ended|interrupted)$")] = None,
    success: bool | None = None,
    qa_label: Annotated[str | None, Query(pattern="^(accept|reject|none)$")] = None,
    qa_auto: Annotated[str | None, Query(pattern="^(passed|failed)$")] = None,
    registered_after: Annotated[UTCTime | None, Query()] = None,
    registered_before: Annotated[UTCTime | None, Query()] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    cursor: Annotated[str | None, Query(max_length=512)] = None,
) -> Response:
    if principal.role == "operator":
        if operator_id not in (None, principal.operator_id):
            raise forbidden(("admin", "consumer"), "operator (who sees only their own trajectories)")
        operator_id = principal.operator_id
    # Core rows, not ORM objects: a page is read-only, and skipping the identity map halves its Python cost.
    t = TRAJECTORIES.c
    query = sa.select(TRAJECTORIES).order_by(t.registered_at.desc(), t.id.desc())
    equal: dict[str, Any] = {
        "campaign_id": campaign_id, "operator_id": operator_id, "task": task, "status": status, "success": success,
        "qa_auto": qa_auto,
    }  # fmt: skip
    for name, value in equal.items():
        if value is not None:
            query = query.where(t[name] == value)
    if qa_label == "none":
        query = query.where(t.qa_label.is_(None))
    elif qa_label:
        query = query.where(t.qa_label == qa_label)
    if registered_after is not None:
        query = query.where(t.registered_at >= registered_after)
    if registered_before is not None:
        query = query.where(t.registered_at < registered_before)
    if cursor:
        query = query.where(before(t.registered_at, t.id, cursor))
    rows = session.execute(query.limit(limit + 1)).mappings().all()
    more = len(rows) > limit
    rows = rows[:limit]
    page = Page[TrajectoryOut](
        items=[TrajectoryOut.model_validate(dict(r)) for r in rows],
        next_cursor=encode(rows[-1]["registered_at"], rows[-1]["id"]) if more else None,
    )
    return json_response(page)


def _visible(session: Session, trajectory_id: str, operator_id: str | None) -> Trajectory:
    row = session.get(Trajectory, trajectory_id)
    if row is None or (operator_id is not None and row.operator_id != operator_id):
        raise not_found("trajectory", trajectory_id)
    return row


@router.get(
    "/trajectories/{trajectory_id}",
    summary="One trajectory with its metrics and QA",
    response_model=TrajectoryOut,
    responses=FORBIDDEN | NOT_FOUND,
)
def get_trajectory(trajectory_id: IdPath, session: SessionDep, principal: TrajectoryReader) -> TrajectoryOut:
    own = principal.operator_id if principal.role == "operator" else None
    return TrajectoryOut.model_validate(_visible(session, trajectory_id, own))


@router.patch(
    "/trajectories/{trajectory_id}",
    summary="Report what the replay worker found: replay state and detail, metrics, QA problems of the file",
    response_model=TrajectoryOut,
    responses=FORBIDDEN | NOT_FOUND,
)
def patch_trajectory(trajectory_id: IdPath, body: TrajectoryPatch, session: SessionDep, _: Service) -> TrajectoryOut:
    row = _visible(session, trajectory_id, None)
    if body.replay_state is not None:
        row.replay_state = body.replay_state
    if body.replay_detail is not None:
        row.replay_detail = body.replay_detail
    if body.metrics is not None:
        row.metrics = body.metrics
    if body.qa_problems is not None:
        from_record = [p for p in row.qa_problems if p.get("source", "record") == "record"]
        found = [p.model_dump() | {"source": p.source if p.source != "record" else "file"} for p in body.qa_problems]
        row.qa_problems = from_record + found
        row.qa_auto = qa.verdict(row.qa_problems)
        row.qa_file_checked_at = utcnow()
    session.commit()
    return TrajectoryOut.model_validate(row)


@router.post(
    "/trajectories/{trajectory_id}/qa",
    status_code=201,
    summary="Label a trajectory (accept or reject, with a reason); the history is kept",
    response_model=QaLabelOut,
    responses=FORBIDDEN | NOT_FOUND,
)
def label(trajectory_id: IdPath, body: QaLabelIn, session: SessionDep, principal: Admin) -> QaLabelOut:
    row = _visible(session, trajectory_id, None)
    entry = QaLabel(
        trajectory_id=row.id, label=body.label, reason=body.reason, labeled_by=principal.operator_id,
        created_at=utcnow(),
    )  # fmt: skip
    row.qa_label, row.qa_reason = body.label, body.reason
    session.add(entry)
    session.commit()
    return QaLabelOut.model_validate(entry)


@router.get(
    "/trajectories/{trajectory_id}/qa",
    summary="The labelling history of a trajectory, oldest first",
    response_model=list[QaLabelOut],
    responses=FORBIDDEN | NOT_FOUND,
)
def label_history(trajectory_id: IdPath, session: SessionDep, _: Admin) -> list[QaLabelOut]:
    _visible(session, trajectory_id, None)
    rows = session.scalars(
        sa.select(QaLabel).where(QaLabel.trajectory_id == trajectory_id).order_by(QaLabel.created_at, QaLabel.id)
    )
    return [QaLabelOut.model_validate(r) for r in rows]


@router.get(
    "/trajectories/{trajectory_id}/download",
    summary="The MCAP file: streamed from the object store, or a redirect to a presigned URL (S3)",
    response_class=Response,
    responses=FORBIDDEN
    | NOT_FOUND
    | {
        200: {"content": {"application/x-mcap": {}}, "description": "The file."},
        307: {"description": "Presigned URL."},
    },
)
def download(trajectory_id: IdPath, session: SessionDep, context: ContextDep, principal: TrajectoryReader) -> Response:
    own = principal.operator_id if principal.role == "operator" else None
    row = _visible(session, trajectory_id, own)
    session.close()  # the stream may take long: hold no connection meanwhile
    return download_response(context, row.object_key, filename=f"{row.id}.mcap", media_type="application/x-mcap")
