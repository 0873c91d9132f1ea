"""Datasets (a selection of trajectories with deterministic splits) and their exports (enqueued for the
replay workers through the outbox; files downloaded from the object store once done)."""

from __future__ import annotations

import re
from typing import Annotated

import sqlalchemy as sa
from fastapi import APIRouter, HTTPException, Query
from fastapi import Path as PathParam
from fastapi.responses import Response
from sqlalchemy.orm import Session

from vrx_api.db import new_id
from vrx_api.deps import Admin, ContextDep, IdPath, Reader, Service, SessionDep
from vrx_api.errors import FORBIDDEN, not_found
from vrx_api.pagination import before, encode
from vrx_api.schemas import (
    DatasetDetail,
    DatasetIn,
    DatasetOut,
    ExportIn,
    ExportOut,
    ExportPatch,
    Page,
    Selection,
)
from vrx_api.store import download_response
from vrx_schemas.db import utcnow
from vrx_schemas.db.models import Dataset, DatasetMember, Export, OutboxTask, Trajectory
from vrx_schemas.tasks import EXPORT_DATASET, ExportDataset, ExportMember, assign_split, export_prefix

router = APIRouter(prefix="/api/v1")
_FILE_PATH = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]*(/[A-Za-z0-9_][A-Za-z0-9_.\-]*)*$")


def selected(selection: Selection) -> sa.Select[tuple[str]]:
    query = sa.select(Trajectory.id)
    if selection.campaign_ids is not None:
        query = query.where(Trajectory.campaign_id.in_(selection.campaign_ids))
    if selection.operator_ids is not None:
        query = query.where(Trajectory.operator_id.in_(selection.operator_ids))
    if selection.tasks is not None:
        query = query.where(Trajectory.task.in_(selection.tasks))
    if selection.only_success:
        query = query.where(Trajectory.success.is_(True))
    if selection.only_accepted:
        query = query.where(Trajectory.qa_label == "accept")
    elif selection.exclude_rejected:
        query = query.where(sa.or_(Trajectory.qa_label.is_(None), Trajectory.qa_label != "reject"))
    return query.order_by(Trajectory.id)


def dataset_detail(session: Session, dataset: Dataset) -> DatasetDetail:
    per_split = dict(
        session.execute(
            sa.select(DatasetMember.split, sa.func.count())
            .where(DatasetMember.dataset_id == dataset.id)
            .group_by(DatasetMember.split)
        )
        .tuples()
        .all()
    )
    per_operator = dict(
        session.execute(
            sa.select(Trajectory.operator_id, sa.func.count())
            .join(DatasetMember, DatasetMember.trajectory_id == Trajectory.id)
            .where(DatasetMember.dataset_id == dataset.id)
            .group_by(Trajectory.operator_id)
        )
        .tuples()
        .all()
    )
    return DatasetDetail(
        **DatasetOut.model_validate(dataset).model_dump(),
        members=sum(per_split.values()),
        per_split={"train": per_split.get("train", 0), "validation": per_split.get("validation", 0)},
        per_operator=per_operator,
    )


@router.post(
    "/datasets",
    tags=["datasets"],
    status_code=201,
    summary="Create a dataset from a selection of trajectories, split deterministically by seed",
    response_model=DatasetDetail,
    responses=FORBIDDEN | {409: {"description": "A dataset of that name exists."}},
)
def create_dataset(body: DatasetIn, session: SessionDep, principal: Admin) -> DatasetDetail:
    dataset = Dataset(
        id=new_id("ds"), name=body.name, selection=body.selection.model_dump(mode="json"),
        validation_fraction=body.validation_fraction, seed=body.seed, created_by=principal.operator_id,
        created_at=utcnow(),
    )  # fmt: skip
    session.add(dataset)
    session.flush()
    ids = session.scalars(selected(body.selection)).all()
    if ids:
        session.execute(
            sa.insert(DatasetMember),
            [
                {
                    "dataset_id": dataset.id,
                    "trajectory_id": t,
                    "split": assign_split(t, body.seed, body.validation_fraction),
                }
                for t in ids
            ],
        )
    session.commit()
    return dataset_detail(session, dataset)


@router.get("/datasets", tags=["datasets"], summary="List datasets, newest first", response_model=Page[DatasetOut])
def list_datasets(
    session: SessionDep,
    _: Reader,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
    cursor: Annotated[str | None, Query(max_length=512)] = None,
) -> Page[DatasetOut]:
    query = sa.select(Dataset).order_by(Dataset.created_at.desc(), Dataset.id.desc()).limit(limit + 1)
    if cursor:
        query = query.where(before(Dataset.created_at, Dataset.id, cursor))
    rows = list(session.scalars(query))
    more = len(rows) > limit
    rows = rows[:limit]
    return Page[DatasetOut](
        items=[DatasetOut.model_validate(r) for r in rows],
        next_cursor=encode(rows[-1].created_at, rows[-1].id) if more else None,
    )


@router.get(
    "/datasets/{dataset_id}",
    tags=["datasets"],
    summary="A dataset with its member counts per split and per operator",
    response_model=DatasetDetail,
    responses=FORBIDDEN | {404: {"description": "No such dataset."}},
)
def get_dataset(dataset_id: IdPath, session: SessionDep, _: Reader) -> DatasetDetail:
    dataset = session.get(Dataset, dataset_id)
    if dataset is None:
        raise not_found("dataset", dataset_id)
    return dataset_detail(session, dataset)


@router.post(
    "/datasets/{dataset_id}/exports",
    tags=["exports"],
    status_code=201,
    summary="Export a dataset in some formats (queued for the replay workers)",
    response_model=ExportOut,
    responses=FORBIDDEN | {404: {"description": "No such dataset."}},
)
def create_export(
    dataset_id: IdPath, body: ExportIn, session: SessionDep, context: ContextDep, principal: Admin
) -> ExportOut:
    dataset = session.get(Dataset, dataset_id)
    if dataset is None:
        raise not_found("dataset", dataset_id)
    export_id = new_id("exp")
    formats = list(dict.fromkeys(body.formats))
    export = Export(
        id=export_id, dataset_id=dataset_id, formats=formats, cameras=body.cameras, fps=body.fps, width=body.width,
        height=body.height, state="queued", progress=0.0, files=[], output_prefix=export_prefix(export_id),
        created_by=principal.operator_id, created_at=utcnow(), updated_at=utcnow(),
    )  # fmt: skip
    members = session.execute(
        sa.select(DatasetMember.trajectory_id, Trajectory.object_key, DatasetMember.split)
        .join(Trajectory, Trajectory.id == DatasetMember.trajectory_id)
        .where(DatasetMember.dataset_id == dataset_id)
        .order_by(DatasetMember.trajectory_id)
    ).all()
    payload = ExportDataset(
        export_id=export_id, dataset_id=dataset_id, formats=formats, cameras=body.cameras, fps=body.fps,
        width=body.width, height=body.height, output_prefix=export.output_prefix,
        members=[ExportMember(trajectory_id=t, object_key=k, split=s) for t, k, s in members],
    )  # fmt: skip
    session.add(export)
    session.add(OutboxTask(task_name=EXPORT_DATASET, payload=payload.model_dump(mode="json")))
    session.commit()
    context.outbox_written()
    return ExportOut.model_validate(export)


def _export(session: Session, export_id: str) -> Export:
    export = session.get(Export, export_id)
    if export is None:
        raise not_found("export", export_id)
    return export


@router.get(
    "/exports/{export_id}",
    tags=["exports"],
    summary="An export's state, progress and files",
    response_model=ExportOut,
    responses=FORBIDDEN | {404: {"description": "No such export."}},
)
def get_export(export_id: IdPath, session: SessionDep, _: Reader) -> ExportOut:
    return ExportOut.model_validate(_export(session, export_id))


@router.patch(
    "/exports/{export_id}",
    tags=["exports"],
    summary="Report an export's progress, state, error and files (replay workers)",
    response_model=ExportOut,
    responses=FORBIDDEN | {404: {"description": "No such export."}},
)
def patch_export(export_id: IdPath, body: ExportPatch, session: SessionDep, _: Service) -> ExportOut:
    export = _export(session, export_id)
    if body.state is not None:
        export.state = body.state
    if body.progress is not None:
        export.progress = body.progress
    if body.error is not None:
        export.error = body.error
    if body.files is not None:
        export.files = [f.model_dump() for f in body.files]
    if export.state == "done":
        export.progress = 1.0
    export.updated_at = utcnow()
    session.commit()
    return ExportOut.model_validate(export)


@router.get(
    "/exports/{export_id}/files/{path:path}",
    tags=["exports"],
    summary="Download one file of a finished export (streamed, or a presigned redirect on S3)",
    response_class=Response,
    responses=FORBIDDEN
    | {
        200: {"content": {"application/octet-stream": {}}, "description": "The file."},
        307: {"description": "Presigned URL."},
        404: {"description": "No such export or file, or the export is not done yet."},
    },
)
def download_file(
    export_id: IdPath,
    path: Annotated[str, PathParam(max_length=512, description="A path listed in the export's files.")],
    session: SessionDep,
    context: ContextDep,
    _: Reader,
) -> Response:
    export = _export(session, export_id)
    if export.state != "done":
        raise HTTPException(404, f"export {export_id} is {export.state}, not done: its files are not published yet")
    if not _FILE_PATH.match(path) or ".." in path.split("/"):
        raise HTTPException(404, f"no file {path!r} in export {export_id}")
    if export.files and path not in {f.get("path") for f in export.files}:
        raise HTTPException(404, f"no file {path!r} in export {export_id}: see its files")
    key = f"{export.output_prefix}/{path}"
    session.close()
    return download_response(context, key, filename=path.rsplit("/", 1)[-1], media_type="application/octet-stream")
