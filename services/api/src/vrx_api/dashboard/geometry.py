"""What the browser draws of a compiled MuJoCo model: its visible geoms as primitives and its meshes decimated.

Primitives (plane, sphere, capsule, ellipsoid, cylinder, box) keep MuJoCo's own size convention (half sizes,
radius and half length along z), so the client builds each from three numbers. Meshes are decimated to their
triangle budget by the sim-worker's quadric decimation (`vrx_sim.robots.meshes.decimate`, which also lightens
the robots' visual meshes when a scene is compiled): the Panda's visual meshes (3000 triangles a link in the
compiled model) come down to 1500 that still read as the robot, at a few hundred kB of JSON.

Only geoms of the groups MuJoCo's viewer shows by default (0-2) and with some opacity are drawn: collision
geoms (group 3 in the robot descriptions) would hide the visual ones.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Final, Literal

import mujoco
import numpy as np

from vrx_sim.robots.meshes import decimate

GeomKind = Literal["plane", "sphere", "capsule", "ellipsoid", "cylinder", "box", "mesh"]

VISIBLE_GROUPS: Final = (0, 1, 2)
MAX_TRIANGLES_PER_MESH: Final = 1500
INFINITE_PLANE_HALF_M: Final = 2.0

GEOM_KINDS: Final[dict[int, GeomKind]] = {
    int(mujoco.mjtGeom.mjGEOM_PLANE): "plane",
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoid",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
    int(mujoco.mjtGeom.mjGEOM_MESH): "mesh",
}

Floats = np.ndarray[Any, np.dtype[np.float64]]
Ints = np.ndarray[Any, np.dtype[np.int64]]


@dataclass(frozen=True)
class Mesh:
    vertices: Floats  # (V, 3), mesh frame
    faces: Ints  # (F, 3) indices into vertices

    @property
    def triangles(self) -> int:
        return int(self.faces.shape[0])


@dataclass(frozen=True)
class Geom:
    body: int  # MuJoCo body id
    kind: GeomKind
    size: tuple[float, float, float]
    pos: tuple[float, float, float]  # in the body frame
    quat: tuple[float, float, float, float]  # (w, x, y, z), in the body frame
    rgba: tuple[float, float, float, float]
    mesh: int | None  # index into ModelGeometry.meshes


@dataclass(frozen=True)
class ModelGeometry:
    geoms: list[Geom]
    meshes: list[Mesh]
    source_triangles: int  # of the meshes drawn, before decimation

    @property
    def bodies(self) -> list[int]:
        """The bodies that carry something drawn, in id order (the world body included when it does)."""
        return sorted({g.body for g in self.geoms})


def fit_mesh(vertices: Floats, faces: Ints, max_triangles: int = MAX_TRIANGLES_PER_MESH) -> Mesh:
    """The mesh itself when small enough, else decimated to at most about `max_triangles`."""
    fitted_vertices, fitted_faces = decimate(vertices, faces, max_triangles)
    return Mesh(vertices=fitted_vertices.astype(np.float64), faces=fitted_faces.astype(np.int64))


def _mesh_arrays(model: mujoco.MjModel, mesh_id: int) -> tuple[Floats, Ints]:
    v0, nv = int(model.mesh_vertadr[mesh_id]), int(model.mesh_vertnum[mesh_id])
    f0, nf = int(model.mesh_faceadr[mesh_id]), int(model.mesh_facenum[mesh_id])
    vertices = np.asarray(model.mesh_vert[v0 : v0 + nv], dtype=np.float64)
    faces = np.asarray(model.mesh_face[f0 : f0 + nf], dtype=np.int64)
    return vertices, faces


def _rgba(model: mujoco.MjModel, geom: int) -> tuple[float, float, float, float]:
    material = int(model.geom_matid[geom])
    source = model.mat_rgba[material] if material >= 0 else model.geom_rgba[geom]
    r, g, b, a = (float(x) for x in source)
    return (r, g, b, a)


def _size(model: mujoco.MjModel, geom: int, kind: str) -> tuple[float, float, float]:
    x, y, z = (float(s) for s in model.geom_size[geom])
    if kind == "plane":
        x, y = x or INFINITE_PLANE_HALF_M, y or INFINITE_PLANE_HALF_M
    return (x, y, z)


def model_geometry(model: mujoco.MjModel, max_triangles: int = MAX_TRIANGLES_PER_MESH) -> ModelGeometry:
    """The visible geoms of `model` with their meshes fitted to `max_triangles` each (see the module docstring).
    Geom types without a browser shape (height fields, SDFs) are left out."""
    geoms: list[Geom] = []
    meshes: list[Mesh] = []
    mesh_index: dict[int, int] = {}
    source_triangles = 0
    for g in range(model.ngeom):
        kind = GEOM_KINDS.get(int(model.geom_type[g]))
        rgba = _rgba(model, g)
        if kind is None or int(model.geom_group[g]) not in VISIBLE_GROUPS or rgba[3] <= 0.0:
            continue
        mesh: int | None = None
        if kind == "mesh":
            mesh_id = int(model.geom_dataid[g])
            if mesh_id not in mesh_index:
                vertices, faces = _mesh_arrays(model, mesh_id)
                source_triangles += int(faces.shape[0])
                mesh_index[mesh_id] = len(meshes)
                meshes.append(fit_mesh(vertices, faces, max_triangles))
            mesh = mesh_index[mesh_id]
        px, py, pz = (float(v) for v in model.geom_pos[g])
        qw, qx, qy, qz = (float(v) for v in model.geom_quat[g])
        geoms.append(
            Geom(
                body=int(model.geom_bodyid[g]), kind=kind, size=_size(model, g, kind), pos=(px, py, pz),
                quat=(qw, qx, qy, qz), rgba=rgba, mesh=mesh,
            )
        )  # fmt: skip
    return ModelGeometry(geoms=geoms, meshes=meshes, source_triangles=source_triangles)
