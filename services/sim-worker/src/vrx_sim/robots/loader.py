"""Turn a robot description into an MjSpec: MJCF or URDF in, with what URDF lacks added through MjSpec."""

from __future__ import annotations

import re

import mujoco
import numpy as np

from vrx_sim.errors import RobotDescriptionError
from vrx_sim.robots.description import GEOM_TYPES, OVERRIDE_SETTINGS, RobotDescription
from vrx_sim.robots.meshes import lighten_visual_meshes

_COMMENT = re.compile(r"<!--.*?-->", re.S)
_INCLUDE_TAG = re.compile(r"</?mujocoinclude>")


def _fragment(text: str) -> str:
    return _INCLUDE_TAG.sub("", _COMMENT.sub("", text))


def _mjcf_from_includes(desc: RobotDescription) -> mujoco.MjSpec:
    """Concatenate MJCF include fragments (assets, kinematic chain, actuators) into one model."""
    parts = {}
    for name in desc.source.files:
        path = desc.source.root / name
        if not path.is_file():
            raise RobotDescriptionError(f"robot {desc.name!r}: model file {path} is missing")
        parts[name] = _fragment(path.read_text())
    chain_files = [n for n in desc.source.files if "<body" in parts[n] and "<asset>" not in parts[n]]
    other = [n for n in desc.source.files if n not in chain_files]
    body = "".join(parts[n] for n in other if "<actuator>" not in parts[n])
    actuators = "".join(parts[n] for n in other if "<actuator>" in parts[n])
    chain = "".join(parts[n] for n in chain_files)
    xml = f'<mujoco model="{desc.name}">{body}<worldbody>{chain}</worldbody>{actuators}</mujoco>'
    return mujoco.MjSpec.from_string(xml)


def _add_urdf_extras(spec: mujoco.MjSpec, desc: RobotDescription) -> None:
    for act in desc.added_actuators:
        if spec.joint(act.joint) is None:
            raise RobotDescriptionError(f"robot {desc.name!r}: actuator for unknown joint {act.joint!r}")
        a = spec.add_actuator()
        a.name = act.joint
        a.target = act.joint
        a.trntype = mujoco.mjtTrn.mjTRN_JOINT
        a.set_to_position(kp=act.kp, kv=act.kv)
        a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        a.forcerange = [-act.force_limit, act.force_limit]
        joint = spec.joint(act.joint)
        if joint.range[0] < joint.range[1]:
            a.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
            a.ctrlrange = joint.range


def _add_sites(spec: mujoco.MjSpec, desc: RobotDescription) -> None:
    for site in desc.added_sites:
        body = spec.body(site.body)
        if body is None:
            raise RobotDescriptionError(f"robot {desc.name!r}: site {site.name!r} on unknown body {site.body!r}")
        body.add_site(name=site.name, pos=list(site.pos), quat=list(site.quat), size=[0.01, 0.01, 0.01])


_GEOM_TYPE = {name: getattr(mujoco.mjtGeom, f"mjGEOM_{name.upper()}") for name in GEOM_TYPES}
# What a replacing geom takes over from the geoms it replaces: how it collides and how it looks.
_COLLIDES = ("contype", "conaffinity", "condim", "friction", "solref", "solimp", "solmix", "priority", "margin", "gap")
_INHERITED = (*_COLLIDES, "group", "rgba")


def _colliding(body: mujoco.MjsBody) -> list[mujoco.MjsGeom]:
    return [g for g in body.geoms if g.contype or g.conaffinity]


def _edited_body(spec: mujoco.MjSpec, desc: RobotDescription, name: str, what: str) -> mujoco.MjsBody:
    body = spec.body(name)
    if body is None:
        raise RobotDescriptionError(f"robot {desc.name!r}: {what} names body {name!r}, which the model lacks")
    return body


def _replace_geoms(spec: mujoco.MjSpec, desc: RobotDescription) -> None:
    for rep in desc.geom_replacements:
        body = _edited_body(spec, desc, rep.body, "geom_replace")
        old = [g for g in _colliding(body) if g.type == _GEOM_TYPE[rep.type]]
        if not old:
            raise RobotDescriptionError(
                f"robot {desc.name!r}: geom_replace finds no colliding {rep.type} on body {rep.body!r}"
            )
        inherited = {k: np.array(getattr(old[0], k), copy=True) for k in _INHERITED}
        for k, value in inherited.items():
            if any(not np.array_equal(getattr(g, k), value) for g in old[1:]):
                raise RobotDescriptionError(
                    f"robot {desc.name!r}: the {rep.type}s geom_replace removes from {rep.body!r} differ in {k}; "
                    "the geoms that replace them could not take theirs"
                )
        for g in old:
            spec.delete(g)
        for new in rep.geoms:
            g = body.add_geom(type=_GEOM_TYPE[new.type], size=[*new.size, 0.0, 0.0][:3])
            for k, value in inherited.items():
                setattr(g, k, value.item() if value.ndim == 0 else value)
            if new.fromto is not None:
                g.fromto = list(new.fromto)
            else:
                g.pos, g.quat = list(new.pos), list(new.quat)


def _override_geoms(spec: mujoco.MjSpec, desc: RobotDescription) -> None:
    for ov in desc.geom_overrides:
        for name in ov.bodies:
            geoms = _colliding(_edited_body(spec, desc, name, "geom_override"))
            if not geoms:
                raise RobotDescriptionError(f"robot {desc.name!r}: geom_override: body {name!r} has no colliding geom")
            for g in geoms:
                for k in OVERRIDE_SETTINGS:
                    value = getattr(ov, k)
                    if value is not None:
                        setattr(g, k, list(value) if isinstance(value, tuple) else value)


def edit_geoms(spec: mujoco.MjSpec, desc: RobotDescription) -> None:
    """The description's collision geom edits: its replacements first, then its contact overrides."""
    _replace_geoms(spec, desc)
    _override_geoms(spec, desc)


def robot_spec(desc: RobotDescription) -> mujoco.MjSpec:
    """The robot alone, compiled-ready, base placed at desc.base_pos, every name the description uses checked."""
    src = desc.source
    if src.format == "mjcf-include":
        spec = _mjcf_from_includes(desc)
    else:
        path = src.root / src.files[0]
        if not path.is_file():
            raise RobotDescriptionError(f"robot {desc.name!r}: model file {path} is missing")
        try:
            spec = mujoco.MjSpec.from_file(str(path))
        except ValueError as exc:
            raise RobotDescriptionError(f"robot {desc.name!r}: MuJoCo cannot parse {path}: {exc}") from exc
    if src.meshdir:
        spec.meshdir = str(src.root / src.meshdir)
    elif src.format != "mjcf-include":
        spec.meshdir = str(src.root)
    if src.format == "urdf":
        spec.compiler.discardvisual = False
        spec.compiler.fusestatic = False  # fused links would drop bodies the description names (IK geoms)
        _add_urdf_extras(spec, desc)
    _add_sites(spec, desc)
    edit_geoms(spec, desc)
    if desc.visual_max_faces is not None:
        lighten_visual_meshes(spec, desc.visual_max_faces, f"robot {desc.name!r}")
    roots = [b for b in spec.worldbody.bodies]
    if not roots:
        raise RobotDescriptionError(f"robot {desc.name!r}: the model has no bodies")
    roots[0].pos = list(desc.base_pos)
    # Joint controllers of real arms compensate gravity; without it position actuators sag a centimetre.
    for body in spec.bodies:
        if body.name != "world":
            body.gravcomp = 1.0
    _check_names(spec, desc)
    return spec


def _check_names(spec: mujoco.MjSpec, desc: RobotDescription) -> None:
    missing = []
    for j in (*desc.arm_joints, *desc.gripper_joints):
        if spec.joint(j) is None:
            missing.append(f"joint {j!r}")
    for a in (*desc.arm_actuators, *desc.gripper_actuators):
        if spec.actuator(a) is None:
            missing.append(f"actuator {a!r}")
    for b in (*desc.finger_bodies, *desc.ik_collision_geoms):
        if spec.body(b) is None:
            missing.append(f"body {b!r}")
    if spec.site(desc.ee_site) is None:
        missing.append(f"site {desc.ee_site!r}")
    if missing:
        raise RobotDescriptionError(
            f"robot {desc.name!r}: the model has no {', '.join(missing)}; fix the names in its description"
        )
