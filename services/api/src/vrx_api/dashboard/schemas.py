"""Bodies of the dashboard's own JSON routes (the 3D scene of a trajectory)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from vrx_api.dashboard.geometry import GeomKind


class SceneGeom(BaseModel):
    body: int = Field(description="Index into `bodies`; -1 for the world body (never moves).")
    kind: GeomKind
    size: list[float] = Field(description="MuJoCo's geom size: half sizes, or radius and half length along z.")
    pos: list[float] = Field(description="Position in the body frame, m.")
    quat: list[float] = Field(description="Orientation in the body frame (w, x, y, z).")
    rgba: list[float]
    mesh: int | None = Field(description="Index into `meshes` for kind mesh.")


class SceneMesh(BaseModel):
    vertices: list[float] = Field(description="x, y, z per vertex, mesh frame, m (0.1 mm resolution).")
    faces: list[int] = Field(description="Three vertex indices per triangle.")


class SceneEvent(BaseModel):
    time_s: float
    kind: str
    detail: str


class SceneOut(BaseModel):
    """A trajectory as the browser replays it: the visible geoms once, body poses per frame."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "trajectory_id": "ep-0001", "task": "push", "hz": 20.0, "tick_hz": 100, "frames": 2,
                    "time_s": [0.0, 0.05], "bodies": ["cube"],
                    "geoms": [{"body": 0, "kind": "box", "size": [0.025, 0.025, 0.025], "pos": [0, 0, 0],
                               "quat": [1, 0, 0, 0], "rgba": [0.85, 0.2, 0.2, 1], "mesh": None}],
                    "meshes": [], "poses": [0.5, 0, 0.045, 1, 0, 0, 0, 0.5, 0.001, 0.045, 1, 0, 0, 0],
                    "phase": ["reach", "reach"], "grasped": [False, False], "events": [],
                    "triangles": 0, "source_triangles": 0,
                }
            ]
        }
    )  # fmt: skip

    trajectory_id: str
    task: str
    hz: float = Field(description="Frames per second of the replay (the recording is subsampled to it).")
    tick_hz: int
    frames: int
    time_s: list[float] = Field(description="Episode time of each frame.")
    bodies: list[str] = Field(description="The moving bodies drawn, by name (or body<id>).")
    geoms: list[SceneGeom]
    meshes: list[SceneMesh]
    poses: list[float] = Field(description="Per frame, per body: x, y, z, qw, qx, qy, qz (world frame).")
    phase: list[str] = Field(description="The task phase of each frame.")
    grasped: list[bool] = Field(description="Whether the cube is held in each frame.")
    events: list[SceneEvent]
    triangles: int = Field(description="Triangles of the meshes sent (after decimation).")
    source_triangles: int = Field(description="Triangles of the same meshes in the model.")
