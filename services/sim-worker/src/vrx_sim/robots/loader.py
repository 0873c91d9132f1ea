"""Turn a robot description into an MjSpec: MJCF or URDF in, with what URDF lacks added through MjSpec."""

from __future__ import annotations

import re

import mujoco

from vrx_sim.errors import RobotDescriptionError
from vrx_sim.robots.description import RobotDescription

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
