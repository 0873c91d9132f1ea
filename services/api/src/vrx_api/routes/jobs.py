"""Training runs and evaluations: created by admins, their state and metrics reported by the trainer."""

from __future__ import annotations

from typing import Annotated, Any

import sqlalchemy as sa
from fastapi import APIRouter, Query
from pydantic import BaseModel

from vrx_api.db import new_id
from vrx_api.deps import Admin, AdminOrService, IdPath, Service, SessionDep
from vrx_api.errors import FORBIDDEN, not_found
from vrx_api.pagination import before, encode
from vrx_api.schemas import EvaluationIn, EvaluationOut, JobPatch, Page, TrainingRunIn, TrainingRunOut
from vrx_schemas.db import utcnow
from vrx_schemas.db.models import Evaluation, Export, TrainingRun

router = APIRouter(prefix="/api/v1")
Limit = Annotated[int, Query(ge=1, le=500)]
Cursor = Annotated[str | None, Query(max_length=512)]


def _apply(row: TrainingRun | Evaluation, body: JobPatch) -> None:
    if body.state is not None:
        row.state = body.state
    if body.metrics is not None:
        row.metrics = {**row.metrics, **body.metrics}
    if body.error is not None:
        row.error = body.error
    row.updated_at = utcnow()


def _page(session: Any, model: Any, out: type[BaseModel], limit: int, cursor: str | None) -> dict[str, Any]:
    query = sa.select(model).order_by(model.created_at.desc(), model.id.desc()).limit(limit + 1)
    if cursor:
        query = query.where(before(model.created_at, model.id, cursor))
    rows = list(session.scalars(query))
    more = len(rows) > limit
    rows = rows[:limit]
    return {
        "items": [out.model_validate(r) for r in rows],
        "next_cursor": encode(rows[-1].created_at, rows[-1].id) if more else None,
    }


@router.post(
    "/training-runs",
    tags=["training"],
    status_code=201,
    summary="Create a training run (on an export)",
    response_model=TrainingRunOut,
    responses=FORBIDDEN | {404: {"description": "No such export."}},
)
def create_run(body: TrainingRunIn, session: SessionDep, _: Admin) -> TrainingRunOut:
    if body.export_id is not None and session.get(Export, body.export_id) is None:
        raise not_found("export", body.export_id)
    now = utcnow()
    row = TrainingRun(
        id=new_id("run"), name=body.name, export_id=body.export_id, config=body.config, state="queued", metrics={},
        created_at=now, updated_at=now,
    )  # fmt: skip
    session.add(row)
    session.commit()
    return TrainingRunOut.model_validate(row)


@router.get("/training-runs", tags=["training"], summary="List training runs", response_model=Page[TrainingRunOut])
def list_runs(session: SessionDep, _: AdminOrService, limit: Limit = 100, cursor: Cursor = None) -> Any:
    return _page(session, TrainingRun, TrainingRunOut, limit, cursor)


@router.get(
    "/training-runs/{run_id}",
    tags=["training"],
    summary="One training run",
    response_model=TrainingRunOut,
    responses=FORBIDDEN | {404: {"description": "No such run."}},
)
def get_run(run_id: IdPath, session: SessionDep, _: AdminOrService) -> TrainingRunOut:
    row = session.get(TrainingRun, run_id)
    if row is None:
        raise not_found("training run", run_id)
    return TrainingRunOut.model_validate(row)


@router.patch(
    "/training-runs/{run_id}",
    tags=["training"],
    summary="Report a training run's state and metrics (the trainer)",
    response_model=TrainingRunOut,
    responses=FORBIDDEN | {404: {"description": "No such run."}},
)
def patch_run(run_id: IdPath, body: JobPatch, session: SessionDep, _: Service) -> TrainingRunOut:
    row = session.get(TrainingRun, run_id)
    if row is None:
        raise not_found("training run", run_id)
    _apply(row, body)
    session.commit()
    return TrainingRunOut.model_validate(row)


@router.post(
    "/evaluations",
    tags=["training"],
    status_code=201,
    summary="Create an evaluation (of a training run's policy)",
    response_model=EvaluationOut,
    responses=FORBIDDEN | {404: {"description": "No such training run."}},
)
def create_evaluation(body: EvaluationIn, session: SessionDep, _: Admin) -> EvaluationOut:
    if body.training_run_id is not None and session.get(TrainingRun, body.training_run_id) is None:
        raise not_found("training run", body.training_run_id)
    now = utcnow()
    row = Evaluation(
        id=new_id("eval"), training_run_id=body.training_run_id, config=body.config, state="queued", metrics={},
        created_at=now, updated_at=now,
    )  # fmt: skip
    session.add(row)
    session.commit()
    return EvaluationOut.model_validate(row)


@router.get("/evaluations", tags=["training"], summary="List evaluations", response_model=Page[EvaluationOut])
def list_evaluations(session: SessionDep, _: AdminOrService, limit: Limit = 100, cursor: Cursor = None) -> Any:
    return _page(session, Evaluation, EvaluationOut, limit, cursor)


@router.get(
    "/evaluations/{evaluation_id}",
    tags=["training"],
    summary="One evaluation",
    response_model=EvaluationOut,
    responses=FORBIDDEN | {404: {"description": "No such evaluation."}},
)
def get_evaluation(evaluation_id: IdPath, session: SessionDep, _: AdminOrService) -> EvaluationOut:
    row = session.get(Evaluation, evaluation_id)
    if row is None:
        raise not_found("evaluation", evaluation_id)
    return EvaluationOut.model_validate(row)


@router.patch(
    "/evaluations/{evaluation_id}",
    tags=["training"],
    summary="Report an evaluation's state and metrics",
    response_model=EvaluationOut,
    responses=FORBIDDEN | {404: {"description": "No such evaluation."}},
)
def patch_evaluation(evaluation_id: IdPath, body: JobPatch, session: SessionDep, _: Service) -> EvaluationOut:
    row = session.get(Evaluation, evaluation_id)
    if row is None:
        raise not_found("evaluation", evaluation_id)
    _apply(row, body)
    session.commit()
    return EvaluationOut.model_validate(row)
