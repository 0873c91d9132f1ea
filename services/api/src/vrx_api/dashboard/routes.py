"""The dashboard's HTTP side: its pages and static files, and the JSON it needs that the resource routes lack:
the 3D scene of a trajectory and the list of exports.

The scene is the heaviest call of the pages: reading a trajectory, loading its model, decimating the meshes
and running kinematics takes about a second, so the encoded answer (plain and gzip) is cached per trajectory
content (sha256) and replay rate, and the model and its geometry per model hash (a new trajectory of a known
scene costs only its read); a cached scene costs no work beyond the token and row lookups, and carries an ETag
so a browser that has it gets a 304.
"""

from __future__ import annotations

import gzip
import hashlib
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Final

import mujoco
import sqlalchemy as sa
from fastapi import APIRouter, HTTPException, Query, Request, Response
from fastapi.responses import FileResponse, RedirectResponse

from vrx_api.context import ApiContext
from vrx_api.dashboard.cache import LruCache
from vrx_api.dashboard.geometry import ModelGeometry, model_geometry
from vrx_api.dashboard.scene import DEFAULT_HZ, build_scene
from vrx_api.dashboard.schemas import SceneOut
from vrx_api.deps import ContextDep, IdPath, Reader, SessionDep, TrajectoryReader
from vrx_api.errors import FORBIDDEN, not_found
from vrx_api.pagination import before, encode
from vrx_api.responses import json_response
from vrx_api.schemas import ExportOut, Page
from vrx_schemas.db.models import Export, Trajectory
from vrx_sim.recording import TrajectoryError, read_trajectory
from vrx_sim.replay import replay_model
from vrx_sim.storage.store import StoreError

STATIC: Final = Path(__file__).parent / "static"
PAGE_HEADERS: Final = {
    "Content-Security-Policy": (
        "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; connect-src 'self'; "
        "frame-ancestors 'none'; base-uri 'none'; form-action 'self'"
    ),
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-cache",
}

api = APIRouter(prefix="/api/v1")
pages = APIRouter(include_in_schema=False)


@dataclass(frozen=True)
class EncodedScene:
    etag: str
    plain: bytes
    gzipped: bytes


@dataclass
class DashboardState:
    """What the dashboard keeps for the app's lifetime (app.state.dashboard)."""

    scenes: LruCache[tuple[str, str, int], EncodedScene] = field(default_factory=lambda: LruCache(32))
    models: LruCache[str, mujoco.MjModel] = field(default_factory=lambda: LruCache(4))
    geometry: LruCache[str, ModelGeometry] = field(default_factory=lambda: LruCache(8))


def _state(request: Request) -> DashboardState:
    """The app's dashboard state (made on first use where the router was included without ``mount``)."""
    state: DashboardState | None = getattr(request.app.state, "dashboard", None)
    if state is None:
        state = request.app.state.dashboard = DashboardState()
    return state


def _unprocessable(trajectory_id: str, why: str) -> HTTPException:
    return HTTPException(422, f"trajectory {trajectory_id!r} cannot be replayed: {why}")


def _load_scene(context: ApiContext, state: DashboardState, row: Trajectory, hz: int) -> SceneOut:
    """Reads the trajectory from the object store and builds its scene; HTTP errors name what is wrong."""
    try:
        data = context.store.read(row.object_key)
    except FileNotFoundError as exc:
        raise HTTPException(404, f"trajectory {row.id!r}: object {row.object_key!r} is not in the store") from exc
    except ValueError as exc:  # obstore refuses keys with '..', '.' or empty segments before any I/O
        raise HTTPException(404, f"trajectory {row.id!r}: {row.object_key!r} is not an object-store key") from exc
    except StoreError as exc:
        raise HTTPException(503, f"object store: cannot read {row.object_key!r}: {exc}; try again later") from exc
    with tempfile.TemporaryDirectory(prefix="vrx-scene-") as folder:
        path = Path(folder) / "trajectory.mcap"
        path.write_bytes(data)
        del data
        try:
            traj = read_trajectory(path)
        except TrajectoryError as exc:
            raise _unprocessable(row.id, str(exc).replace(str(path), row.object_key)) from exc
    if len(traj) == 0:
        raise _unprocessable(row.id, "it holds no recorded tick")
    if not traj.model_mjb:
        raise _unprocessable(row.id, "the file was cut before its model attachment")
    model_sha = traj.header.model_sha256

    def load_model() -> mujoco.MjModel:
        if hashlib.sha256(traj.model_mjb).hexdigest() != model_sha:
            raise _unprocessable(row.id, "its model does not hash to the header's model_sha256 (corrupted file)")
        try:
            return replay_model(traj)
        except Exception as exc:  # MuJoCo raises plain ValueError/RuntimeError for a model it cannot load
            raise _unprocessable(row.id, f"MuJoCo cannot load its model: {exc}") from exc

    # Models are keyed by the header's hash, checked on first load: later files of the same scene reuse the
    # checked model (a file whose own copy is damaged still replays right; its QA is the replay worker's job).
    model = state.models.get_or_build(model_sha, load_model)
    geometry = state.geometry.get_or_build(model_sha, lambda: model_geometry(model))
    return build_scene(row.id, traj, model, hz, geometry)


@api.get(
    "/trajectories/{trajectory_id}/scene",
    tags=["trajectories"],
    summary="A trajectory's 3D replay for the dashboard: visible geoms (meshes decimated), body poses per frame",
    response_model=SceneOut,
    responses=FORBIDDEN
    | {
        304: {"description": "Not modified (If-None-Match matched the ETag)."},
        404: {"description": "No such trajectory, or its file is not in the object store."},
        422: {"description": "The file cannot be replayed (corrupted, no model, no tick); the detail says why."},
    },
)
def trajectory_scene(
    trajectory_id: IdPath,
    request: Request,
    session: SessionDep,
    context: ContextDep,
    principal: TrajectoryReader,
    hz: Annotated[int, Query(ge=1, le=100, description="Replay frames per second (subsampled).")] = DEFAULT_HZ,
) -> Response:
    row = session.get(Trajectory, trajectory_id)
    if row is None or (principal.role == "operator" and row.operator_id != principal.operator_id):
        raise not_found("trajectory", trajectory_id)
    session.close()  # the first read of a file takes a while: hold no connection meanwhile
    state = _state(request)

    def encoded() -> EncodedScene:
        plain = _load_scene(context, state, row, hz).model_dump_json().encode()
        etag = f'"scene-{row.sha256[:32]}-{hz}"'
        return EncodedScene(etag=etag, plain=plain, gzipped=gzip.compress(plain, compresslevel=5))

    scene = state.scenes.get_or_build((row.id, row.sha256, hz), encoded)
    headers = {"ETag": scene.etag, "Cache-Control": "private, max-age=3600", "Vary": "Accept-Encoding"}
    if request.headers.get("if-none-match") == scene.etag:
        return Response(status_code=304, headers=headers)
    if "gzip" in request.headers.get("accept-encoding", ""):
        headers["Content-Encoding"] = "gzip"
        return Response(scene.gzipped, media_type="application/json", headers=headers)
    return Response(scene.plain, media_type="application/json", headers=headers)


@api.get(
    "/exports",
    tags=["exports"],
    summary="List exports, newest first (filter by state or dataset)",
    response_model=Page[ExportOut],
    responses=FORBIDDEN,
)
def list_exports(
    session: SessionDep,
    _: Reader,
    state: Annotated[str | None, Query(pattern="^(queued|running|done|failed)$")] = None,
    dataset_id: Annotated[str | None, Query(max_length=128, pattern=r"^[A-Za-z0-9_.\-]+$")] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    cursor: Annotated[str | None, Query(max_length=512)] = None,
) -> Response:
    query = sa.select(Export).order_by(Export.created_at.desc(), Export.id.desc()).limit(limit + 1)
    if state:
        query = query.where(Export.state == state)
    if dataset_id:
        query = query.where(Export.dataset_id == dataset_id)
    if cursor:
        query = query.where(before(Export.created_at, Export.id, cursor))
    rows = list(session.scalars(query))
    more = len(rows) > limit
    rows = rows[:limit]
    return json_response(
        Page[ExportOut](
            items=[ExportOut.model_validate(r) for r in rows],
            next_cursor=encode(rows[-1].created_at, rows[-1].id) if more else None,
        )
    )


@pages.get("/dashboard")
def dashboard_root() -> RedirectResponse:
    return RedirectResponse("/dashboard/", status_code=307)


@pages.get("/dashboard/")
def dashboard_page() -> FileResponse:
    """The single page of the dashboard; it routes by URL fragment (#/overview, #/trajectories, ...)."""
    return FileResponse(STATIC / "index.html", media_type="text/html", headers=PAGE_HEADERS)
