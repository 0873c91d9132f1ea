"""Visual meshes decimated to the description's face budget: a lighter model, the same physics."""

from __future__ import annotations

import dataclasses
import struct
from pathlib import Path

import mujoco
import numpy as np
import pytest

from vrx_schemas import trajectory
from vrx_sim.collect import scripted_operator
from vrx_sim.errors import RobotDescriptionError
from vrx_sim.robots.description import load_description
from vrx_sim.robots.meshes import decimate, lighten_visual_meshes, read_stl, visual_meshes
from vrx_sim.session import SimSession
from vrx_sim.world import World, build_world

TETRA_VERTICES = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
TETRA_FACES = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def binary_stl(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    out = bytearray(b"\0" * 80) + struct.pack("<I", len(faces))
    for face in faces:
        out += struct.pack("<3f", 0, 0, 0) + struct.pack("<9f", *vertices[face].ravel()) + b"\0\0"
    return bytes(out)


def ascii_stl(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    lines = ["solid tetra"]
    for face in faces:
        lines += ["facet normal 0 0 0", "outer loop"]
        lines += [f"vertex {x:.6e} {y:.6e} {z:.6e}" for x, y, z in vertices[face]]
        lines += ["endloop", "endfacet"]
    return ("\n".join([*lines, "endsolid tetra"]) + "\n").encode()


def sphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    """A UV sphere of radius 1: 2 * n * (n - 1) triangles."""
    n = subdivisions
    theta, phi = np.meshgrid(np.linspace(0, np.pi, n + 1)[1:-1], np.linspace(0, 2 * np.pi, n, endpoint=False))
    ring = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
    vertices = np.concatenate([[[0, 0, 1]], ring.transpose(1, 0, 2).reshape(-1, 3), [[0, 0, -1]]])
    faces = []
    rings = n - 1
    for j in range(n):
        k = (j + 1) % n
        faces.append([0, 1 + j, 1 + k])
        faces.append([len(vertices) - 1, 1 + (rings - 1) * n + k, 1 + (rings - 1) * n + j])
        for r in range(rings - 1):
            a, b = 1 + r * n + j, 1 + r * n + k
            faces += [[a, a + n, b], [b, a + n, b + n]]
    return vertices, np.array(faces, dtype=np.int32)


@pytest.mark.parametrize("encode", [binary_stl, ascii_stl], ids=["binary", "ascii"])
def test_an_stl_file_reads_as_shared_vertices_and_faces(tmp_path: Path, encode: object) -> None:
    path = tmp_path / "tetra.stl"
    path.write_bytes(encode(TETRA_VERTICES, TETRA_FACES))  # type: ignore[operator]
    vertices, faces = read_stl(path)
    assert vertices.shape == (4, 3) and faces.shape == (4, 3)
    assert np.array_equal(np.sort(vertices, axis=0), np.sort(TETRA_VERTICES, axis=0))
    triangles = {tuple(map(tuple, vertices[f])) for f in faces}
    assert triangles == {tuple(map(tuple, TETRA_VERTICES[f])) for f in TETRA_FACES}


@pytest.mark.parametrize("content", [b"", b"not a mesh at all", b"solid nothing\nendsolid\n"])
def test_a_file_that_is_not_stl_is_an_error_naming_it(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "broken.stl"
    path.write_bytes(content)
    with pytest.raises(RobotDescriptionError, match=r"broken\.stl"):
        read_stl(path)


def test_decimation_keeps_the_shape_within_the_face_budget() -> None:
    vertices, faces = sphere(60)
    assert len(faces) > 5000
    out_v, out_f = decimate(vertices, faces, 500)
    assert 250 <= len(out_f) <= 500
    assert out_f.max() < len(out_v)
    radii = np.linalg.norm(out_v, axis=1)
    assert np.all(np.abs(radii - 1.0) < 0.02)  # the surface stays where it was
    assert np.allclose(out_v.min(0), -1, atol=0.05) and np.allclose(out_v.max(0), 1, atol=0.05)
    same_v, same_f = decimate(vertices, faces, len(faces))
    assert same_v is vertices and same_f is faces


def test_only_meshes_that_neither_collide_nor_weigh_are_visual() -> None:
    spec = mujoco.MjSpec()
    for name in ("shown", "touched", "both", "heavy", "braced"):
        mesh = spec.add_mesh()
        mesh.name = name
        mesh.uservert, mesh.userface = TETRA_VERTICES.ravel().tolist(), TETRA_FACES.ravel().tolist()
    body = spec.worldbody.add_body(name="b")
    braced = spec.worldbody.add_body(name="braced", mass=1.0, inertia=[0.1, 0.1, 0.1], explicitinertial=True)
    mesh_type = mujoco.mjtGeom.mjGEOM_MESH
    body.add_geom(type=mesh_type, meshname="shown", contype=0, conaffinity=0, mass=0)
    body.add_geom(type=mesh_type, meshname="touched")
    body.add_geom(type=mesh_type, meshname="both", contype=0, conaffinity=0, mass=0)
    body.add_geom(type=mesh_type, meshname="both", contype=1, conaffinity=0)
    body.add_geom(type=mesh_type, meshname="heavy", contype=0, conaffinity=0)  # weighs by its density
    braced.add_geom(type=mesh_type, meshname="braced", contype=0, conaffinity=0)  # the body's inertia is given
    assert sorted(m.name for m in visual_meshes(spec)) == ["braced", "shown"]


def _panda_worlds() -> tuple[World, World]:
    desc = load_description("panda")
    assert desc.visual_max_faces == 3000
    return build_world(desc, "place"), build_world(dataclasses.replace(desc, visual_max_faces=None), "place")


@pytest.fixture(scope="module")
def panda_worlds() -> tuple[World, World]:
    return _panda_worlds()


def test_the_panda_draws_lighter_visual_meshes_and_collides_with_the_same_ones(
    panda_worlds: tuple[World, World],
) -> None:
    light, full = (w.model for w in panda_worlds)
    assert light.nmesh == full.nmesh
    lightened = 0
    for i in range(full.nmesh):
        geoms = np.flatnonzero(full.geom_dataid == i)
        colliding = bool(np.any(full.geom_contype[geoms] | full.geom_conaffinity[geoms]))
        if colliding or full.mesh_facenum[i] <= 3000:
            n = full.mesh_vertnum[i]
            assert light.mesh_facenum[i] == full.mesh_facenum[i] and light.mesh_vertnum[i] == n
            here, there = light.mesh_vertadr[i], full.mesh_vertadr[i]
            assert np.array_equal(light.mesh_vert[here : here + n], full.mesh_vert[there : there + n])
        else:
            assert 1500 <= light.mesh_facenum[i] <= 3000 < full.mesh_facenum[i]
            lightened += 1
    assert lightened == 9  # the seven links, the base and the hand
    for field in ("body_mass", "body_inertia", "body_ipos", "body_iquat", "dof_armature"):
        assert np.array_equal(getattr(light, field), getattr(full, field)), field
    colliding = (full.geom_contype | full.geom_conaffinity) > 0
    for field in ("geom_size", "geom_pos", "geom_quat", "geom_rbound", "geom_friction"):
        assert np.array_equal(getattr(light, field)[colliding], getattr(full, field)[colliding]), field
    light_mjb, full_mjb = (w.model_mjb for w in panda_worlds)
    assert len(light_mjb) < len(full_mjb) / 3
    assert len(trajectory.compress_model(light_mjb)) < 4_000_000  # what every trajectory carries


def test_the_lighter_panda_simulates_an_episode_to_the_bit(panda_worlds: tuple[World, World]) -> None:
    runs = []
    for world in panda_worlds:
        session = SimSession(world, mode="controller")
        session.start_episode(3)
        operator = scripted_operator(session, 3)
        states = []
        for _ in range(600):  # the reach, the grasp and the lift of the cube: contacts of fingers and cube
            msg = operator.act(session.tick_count / world.physics.tick_hz)
            if msg is not None:
                session.offer_input(msg)
            if session.tick().done:
                break
            states.append(np.concatenate([session.data.qpos, session.data.qvel]))
        assert session.data.ncon > 0 or session.task.grasp_succeeded
        runs.append(np.array(states))
    assert runs[0].shape == runs[1].shape
    assert np.array_equal(runs[0], runs[1])


def test_decimation_is_deterministic() -> None:
    desc = load_description("panda")
    spec_a, spec_b = (build_world(desc, "push").model_mjb for _ in range(2))
    assert spec_a == spec_b


def test_a_missing_visual_mesh_file_is_an_error_naming_it(tmp_path: Path) -> None:
    spec = mujoco.MjSpec()
    spec.meshdir = str(tmp_path)
    mesh = spec.add_mesh()
    mesh.name, mesh.file = "gone", "gone.stl"
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="gone", contype=0, conaffinity=0, mass=0)
    with pytest.raises(RobotDescriptionError, match=r"gone\.stl"):
        lighten_visual_meshes(spec, 100, "robot 'test'")
