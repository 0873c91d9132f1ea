"""Lighter visual meshes: the meshes a robot only shows (no contact, no mass) decimated to a face budget.

The Panda that gymnasium-robotics ships draws each link with 7-22 k triangles (133 k in all) beside collision
meshes of 200-300. Those visual triangles are most of the compiled model: 24.8 MB of MJB, 17 MB of it the
bounding-volume hierarchy MuJoCo builds over every mesh face, 11.6 MB compressed as every trajectory carries
it. Every episode wrote that to its spool file and the object store, five episodes a second at 40 operators,
and the block I/O beside the real-time workers doubled their late ticks (three alternating pairs with the
model cut down: late ticks 0.8 / 2.9 / 2.6 % against 2.8 / 4.1 / 5.2 %). At 3000 faces a link (quadric
decimation) the model is 5.5 MB, 2.6 MB compressed, and a 640x480 view of the arm looks the same but for the
faceting of close-ups; the replay renders faster too (`vrobotix bench replay`, 256x256 on this machine's CPU:
the bare renderer 93 against 33 frames/s, the whole replay-render-export pipeline 125 against 69).

Only meshes whose every geom collides with nothing (contype and conaffinity 0) and adds no mass (mass 0, or
its body's inertia given explicitly) are touched, so the physics is the same to the bit: the collision
meshes, masses and inertias are the model's. STL files (binary or ASCII) are read here; other formats stay
as they are.
"""

from __future__ import annotations

import re
from pathlib import Path

import mujoco
import numpy as np

from vrx_sim.errors import RobotDescriptionError

_STL_RECORD = np.dtype([("normal", "<f4", 3), ("vertices", "<f4", (3, 3)), ("attribute", "<u2")])
_ASCII_VERTEX = re.compile(rb"vertex\s+(\S+)\s+(\S+)\s+(\S+)")


def read_stl(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The triangles of an STL file (binary or ASCII) as shared vertices (n, 3) and faces (m, 3) indexing them:
    STL repeats each vertex in every triangle it belongs to, decimation needs them joined."""
    data = path.read_bytes()
    count = int.from_bytes(data[80:84], "little") if len(data) >= 84 else -1
    if count >= 0 and len(data) == 84 + _STL_RECORD.itemsize * count:
        corners = np.frombuffer(data, dtype=_STL_RECORD, count=count, offset=84)["vertices"].reshape(-1, 3)
    elif data.lstrip().startswith(b"solid"):
        corners = np.array(_ASCII_VERTEX.findall(data), dtype=np.float64).reshape(-1, 3)
    else:
        raise RobotDescriptionError(f"{path}: not an STL file (neither binary nor ASCII STL)")
    if len(corners) == 0 or len(corners) % 3:
        raise RobotDescriptionError(f"{path}: an STL file without whole triangles")
    vertices, index = np.unique(corners.astype(np.float64), axis=0, return_inverse=True)
    return vertices, index.reshape(-1, 3).astype(np.int32)


def decimate(vertices: np.ndarray, faces: np.ndarray, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """The mesh with at most about max_faces triangles (quadric error decimation); as it is when within."""
    if len(faces) <= max_faces:
        return vertices, faces
    import fast_simplification  # imported here: only descriptions that ask for it pay for the import

    out_v, out_f = fast_simplification.simplify(
        vertices.astype(np.float32), faces.astype(np.int32), target_reduction=1.0 - max_faces / len(faces)
    )
    return np.asarray(out_v, dtype=np.float64), np.asarray(out_f, dtype=np.int32)


def _massless(geom: mujoco.MjsGeom, body: mujoco.MjsBody, from_geoms: mujoco.mjtInertiaFromGeom) -> bool:
    if geom.mass == 0:
        return True
    return bool(body.explicitinertial) and from_geoms != mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_TRUE


def visual_meshes(spec: mujoco.MjSpec) -> list[mujoco.MjsMesh]:
    """The meshes of the spec that only its visual geoms use: no geom that uses one collides or has mass."""
    from_geoms = spec.compiler.inertiafromgeom
    visual: dict[str, bool] = {}
    for body in spec.bodies:
        for geom in body.geoms:
            if geom.type != mujoco.mjtGeom.mjGEOM_MESH:
                continue
            shows_only = not (geom.contype or geom.conaffinity) and _massless(geom, body, from_geoms)
            visual[geom.meshname] = visual.get(geom.meshname, True) and shows_only
    return [mesh for mesh in spec.meshes if visual.get(mesh.name, False)]


def lighten_visual_meshes(spec: mujoco.MjSpec, max_faces: int, where: str) -> None:
    """Decimates every visual mesh of the spec (`visual_meshes`) read from an STL file to at most about
    max_faces triangles, in place (the mesh's file becomes its vertices and faces; its scale and frame
    stay); where names the robot in errors."""
    for mesh in visual_meshes(spec):
        if not mesh.file.lower().endswith(".stl"):
            continue
        path = Path(spec.meshdir) / mesh.file if spec.meshdir else Path(mesh.file)
        if not path.is_file():
            raise RobotDescriptionError(f"{where}: mesh {mesh.name!r}: file {path} is missing")
        vertices, faces = read_stl(path)
        if len(faces) <= max_faces:
            continue
        vertices, faces = decimate(vertices, faces, max_faces)
        mesh.file = ""
        mesh.uservert = vertices.ravel().tolist()
        mesh.userface = faces.ravel().tolist()
