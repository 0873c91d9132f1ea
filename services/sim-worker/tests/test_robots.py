"""Robot descriptions: the Panda loads offline from the installed gymnasium_robotics package, and every broken
description fails with a RobotDescriptionError that names what is wrong (the robot, the key, the joint, the file).
The broken descriptions are written from a self-contained template, so the tests do not depend on panda.toml."""

from __future__ import annotations

import dataclasses
import importlib.util
import re
from pathlib import Path

import mujoco
import numpy as np
import pytest

from vrx_sim.errors import RobotDescriptionError, VrxSimError
from vrx_sim.robots.description import (
    DESCRIPTIONS_DIR,
    CollisionGeom,
    GeomReplacement,
    RobotDescription,
    is_packaged,
    known_robots,
    load_description,
)
from vrx_sim.robots.loader import edit_geoms, robot_spec
from vrx_sim.world import build_world

ARM_JOINTS = [f"robot:panda0_joint{i}" for i in range(1, 8)]
ARM_ACTUATORS = [f"panda0_joint{i}" for i in range(1, 8)]


def _list(names: list[str]) -> str:
    return "[" + ", ".join(f'"{n}"' for n in names) + "]"


TEMPLATE = f"""
name = "panda_copy"
base_pos = [0.0, 0.0, 0.0]

[source]
format = "mjcf-include"
package = "gymnasium_robotics"
path = "envs/assets/kitchen_franka/franka_assets"
files = ["assets.xml", "chain.xml", "actuator.xml"]
meshdir = "meshes"

[arm]
joints = {_list(ARM_JOINTS)}
actuators = {_list(ARM_ACTUATORS)}
home = [0.0, -0.239, 0.0, -2.4535, 0.0, 0.6445, 0.0]
max_speed = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]

[gripper]
joints = ["robot:panda0_finger_joint1", "robot:panda0_finger_joint2"]
actuators = ["r_gripper_finger_joint", "l_gripper_finger_joint"]
open = 0.04
closed = 0.0
finger_bodies = ["panda0_leftfinger", "panda0_rightfinger"]

[[sites]]
name = "tcp"
body = "panda0_link7"
pos = [0.0, 0.0, 0.245]
quat = [0.9238795, 0.0, 0.0, -0.3826834]

[end_effector]
site = "tcp"
max_speed = 0.6
min_height = 0.02
collision_bodies = ["panda0_link7", "panda0_leftfinger", "panda0_rightfinger", "panda0_link6"]
"""


def write(tmp_path: Path, text: str, name: str = "robot.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def edit(old: str, new: str) -> str:
    assert old in TEMPLATE, old
    return TEMPLATE.replace(old, new, 1)


# ---- the Panda -----------------------------------------------------------------------------------------------


def test_panda_loads_offline_from_the_installed_gymnasium_robotics_package() -> None:
    desc = load_description("panda")
    spec = importlib.util.find_spec("gymnasium_robotics")
    assert spec is not None and spec.submodule_search_locations
    package_dir = Path(next(iter(spec.submodule_search_locations))).resolve()
    assert desc.source.root.resolve().is_relative_to(package_dir)
    for f in desc.source.files:
        assert (desc.source.root / f).is_file()

    model = robot_spec(desc).compile()
    assert model.njnt == 9
    assert model.nu == 9
    assert len(desc.arm_joints) == 7 and len(desc.arm_actuators) == 7
    assert len(desc.gripper_joints) == 2
    assert desc.dof == 8
    for name in desc.arm_joints:
        assert model.joint(name).type == mujoco.mjtJoint.mjJNT_HINGE
    for name in desc.gripper_joints:
        assert model.joint(name).type == mujoco.mjtJoint.mjJNT_SLIDE
    for name in (*desc.arm_actuators, *desc.gripper_actuators):
        model.actuator(name)  # raises KeyError if absent
    assert desc.ee_site == "tcp"
    assert model.site("tcp").id >= 0
    assert len(desc.home) == 7 and len(desc.max_joint_speed) == 7


def test_panda_is_a_known_robot() -> None:
    assert "panda" in known_robots()
    assert known_robots() == sorted(p.stem for p in DESCRIPTIONS_DIR.glob("*.toml"))


def test_template_description_is_valid(tmp_path: Path) -> None:
    """The fixture the negative tests below break: intact, it loads and compiles like the Panda."""
    desc = load_description(write(tmp_path, TEMPLATE))
    assert desc.name == "panda_copy"
    assert robot_spec(desc).compile().njnt == 9


# ---- unknown, missing, malformed ---------------------------------------------------------------------------


def test_unknown_robot_name_lists_the_known_robots() -> None:
    with pytest.raises(RobotDescriptionError) as info:
        load_description("r2d2")
    message = str(info.value)
    assert "r2d2" in message
    for name in known_robots():
        assert name in message
    assert isinstance(info.value, VrxSimError)


def test_missing_description_file_is_a_description_error(tmp_path: Path) -> None:
    with pytest.raises(RobotDescriptionError, match="known robots"):
        load_description(tmp_path / "nowhere.toml")


@pytest.mark.parametrize(
    ("old", "new", "missing"),
    [
        ('robot:panda0_joint3"', 'robot:panda0_joint33"', "joint 'robot:panda0_joint33'"),
        ('"robot:panda0_finger_joint2"', '"robot:panda0_finger_jointX"', "joint 'robot:panda0_finger_jointX'"),
        ('"panda0_joint7"]', '"panda0_joint8"]', "actuator 'panda0_joint8'"),
        ('"l_gripper_finger_joint"]', '"left_gripper"]', "actuator 'left_gripper'"),
        ('finger_bodies = ["panda0_leftfinger"', 'finger_bodies = ["panda0_lefthand"', "body 'panda0_lefthand'"),
        ('site = "tcp"', 'site = "tool0"', "site 'tool0'"),
    ],
)
def test_name_the_model_lacks_is_an_error_naming_it(tmp_path: Path, old: str, new: str, missing: str) -> None:
    desc = load_description(write(tmp_path, edit(old, new)))  # the TOML itself is fine
    with pytest.raises(RobotDescriptionError) as info:
        robot_spec(desc)
    assert missing in str(info.value)
    assert "panda_copy" in str(info.value)
    # A world for that robot cannot be built either.
    with pytest.raises(RobotDescriptionError, match=re.escape(missing.split()[1])):
        build_world(desc, "place")


def test_site_on_a_body_the_model_lacks_is_an_error_naming_the_body(tmp_path: Path) -> None:
    desc = load_description(write(tmp_path, edit('body = "panda0_link7"', 'body = "panda0_link9"')))
    with pytest.raises(RobotDescriptionError, match="panda0_link9"):
        robot_spec(desc)


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ('name = "panda_copy"\n', "", "name"),
        ('site = "tcp"\n', "", "site"),
        ('format = "mjcf-include"\n', "", "format"),
        ('files = ["assets.xml", "chain.xml", "actuator.xml"]\n', "", "files"),
        ("open = 0.04\n", "", "open"),
        ("closed = 0.0\n", "", "closed"),
        ('finger_bodies = ["panda0_leftfinger", "panda0_rightfinger"]\n', "", "finger_bodies"),
        ("home = [0.0, -0.239, 0.0, -2.4535, 0.0, 0.6445, 0.0]\n", "", "home"),
        ("max_speed = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]\n", "", "max_speed"),
        (f"joints = {_list(ARM_JOINTS)}\n", "", "joints"),
        ("[end_effector]\n", "[tool]\n", "end_effector"),
        ("[gripper]\n", "[hand]\n", "gripper"),
    ],
)
def test_missing_required_key_is_an_error_naming_the_key(tmp_path: Path, old: str, new: str, key: str) -> None:
    path = write(tmp_path, edit(old, new))
    with pytest.raises(RobotDescriptionError) as info:
        load_description(path)
    assert f"'{key}'" in str(info.value)
    assert str(path) in str(info.value)


@pytest.mark.parametrize(
    "text",
    [
        'name = "unterminated\n',
        "name = [\n",
        TEMPLATE + "\n[arm]\njoints = []\n",  # a table defined twice
        "this is not toml at all\n",
    ],
)
def test_malformed_toml_is_an_error_naming_the_file(tmp_path: Path, text: str) -> None:
    path = write(tmp_path, text, "broken_robot.toml")
    with pytest.raises(RobotDescriptionError) as info:
        load_description(path)
    assert str(path) in str(info.value)
    assert "TOML" in str(info.value)


@pytest.mark.parametrize(
    ("old", "new", "words"),
    [
        ("home = [0.0, -0.239, 0.0, -2.4535, 0.0, 0.6445, 0.0]", "home = [0.0, -0.239]", "arm.home"),
        ("max_speed = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]", "max_speed = [2.0]", "arm.max_speed"),
        ("home = [0.0, -0.239, 0.0,", 'home = ["up", -0.239, 0.0,', "'home'"),
        ("home = [0.0, -0.239, 0.0, -2.4535, 0.0, 0.6445, 0.0]", "home = 0.0", "'home'"),
        ('actuators = ["r_gripper_finger_joint", "l_gripper_finger_joint"]', "actuators = []", "gripper.actuators"),
        ('format = "mjcf-include"', 'format = "sdf"', "source.format"),
        ("[end_effector]", "[visual]\nmax_faces = 0\n\n[end_effector]", "visual.max_faces"),
        ("[end_effector]", '[visual]\nmax_faces = "few"\n\n[end_effector]', "visual.max_faces"),
        ("base_pos = [0.0, 0.0, 0.0]", "base_pos = [0.0, 0.0, 0.0]\nvisual = 3", "[visual]"),
        ('package = "gymnasium_robotics"', 'package = "no_such_robot_package_xyz"', "no_such_robot_package_xyz"),
        (
            'path = "envs/assets/kitchen_franka/franka_assets"',
            'path = "envs/assets/no_such_folder"',
            "no_such_folder",
        ),
    ],
)
def test_inconsistent_entry_is_an_error_naming_it(tmp_path: Path, old: str, new: str, words: str) -> None:
    path = write(tmp_path, edit(old, new))
    with pytest.raises(RobotDescriptionError) as info:
        load_description(path)
    assert words in str(info.value)
    assert str(path) in str(info.value)


def test_source_without_package_or_path_is_an_error(tmp_path: Path) -> None:
    text = edit('package = "gymnasium_robotics"\n', "").replace(
        'path = "envs/assets/kitchen_franka/franka_assets"\n', ""
    )
    with pytest.raises(RobotDescriptionError, match="package"):
        load_description(write(tmp_path, text))


def test_missing_model_file_is_an_error_naming_the_file(tmp_path: Path) -> None:
    desc = load_description(write(tmp_path, edit('"chain.xml"', '"chain_v2.xml"')))
    with pytest.raises(RobotDescriptionError, match=r"chain_v2\.xml"):
        robot_spec(desc)


def test_finger_bodies_with_one_entry_is_a_description_error(tmp_path: Path) -> None:
    path = write(tmp_path, edit('finger_bodies = ["panda0_leftfinger", "panda0_rightfinger"]', 'finger_bodies = ["x"]'))
    with pytest.raises(RobotDescriptionError, match="finger_bodies"):
        load_description(path)


@pytest.mark.parametrize(
    ("old", "new"), [("open = 0.04", 'open = "wide"'), ("min_height = 0.02", 'min_height = "low"')]
)
def test_non_numeric_gripper_or_end_effector_value_is_a_description_error(tmp_path: Path, old: str, new: str) -> None:
    path = write(tmp_path, edit(old, new))
    with pytest.raises(RobotDescriptionError, match=new.split()[0]):
        load_description(path)


def test_arm_actuators_need_one_per_arm_joint(tmp_path: Path) -> None:
    path = write(tmp_path, edit(', "panda0_joint7"]', "]"))
    with pytest.raises(RobotDescriptionError, match=r"arm\.actuators"):
        load_description(path)


@pytest.mark.parametrize("name", ["panda", "vrx_arm6"])
def test_packaged_robots_are_recognised(name: str) -> None:
    assert is_packaged(name)


@pytest.mark.parametrize("name", ["../descriptions/panda", "/etc/passwd", "panda.toml", "", "r2d2"])
def test_paths_and_unknown_names_are_not_packaged_robots(name: str) -> None:
    assert not is_packaged(name)


# ---- collision geoms: replacements and contact overrides ---------------------------------------------------

FINGERS = ("panda0_leftfinger", "panda0_rightfinger")


def _colliding_capsules(model: mujoco.MjModel, body: str) -> list[int]:
    bid = model.body(body).id
    return [
        g
        for g in range(model.ngeom)
        if model.geom_bodyid[g] == bid and model.geom_contype[g] and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
    ]


def _segment(model: mujoco.MjModel, g: int) -> tuple[np.ndarray, np.ndarray]:
    """A capsule's segment end points in its body's frame."""
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.geom_quat[g])
    half = rot.reshape(3, 3)[:, 2] * model.geom_size[g][1]
    return model.geom_pos[g] + half, model.geom_pos[g] - half


def test_panda_pads_touch_a_flat_face_where_the_crossed_capsules_did() -> None:
    """Each pad's crossed capsule pairs become one straight capsule through the pair's inner ends: the points
    that touch a cube's face (the smallest |y| in the finger's frame) are the same, with the same radius, at
    every level of the pad; sliding and torsional friction stay, rolling friction goes (condim 4)."""
    desc = load_description("panda")
    edited = robot_spec(desc).compile()
    original = robot_spec(dataclasses.replace(desc, geom_replacements=(), geom_overrides=())).compile()
    for finger in FINGERS:
        before, after = _colliding_capsules(original, finger), _colliding_capsules(edited, finger)
        assert len(before) == 12 and len(after) == 6
        for pair, g in zip(zip(before[0::2], before[1::2], strict=True), after, strict=True):
            inner = []
            for c in pair:
                ends = _segment(original, c)
                inner.append(min(ends, key=lambda p: abs(p[1])))
                assert original.geom_size[c][0] == edited.geom_size[g][0]
            new_ends = sorted(_segment(edited, g), key=lambda p: p[0])
            np.testing.assert_allclose(new_ends, sorted(inner, key=lambda p: p[0]), atol=1e-12)
            assert np.array_equal(edited.geom_friction[g], original.geom_friction[pair[0]])
            assert edited.geom_margin[g] == original.geom_margin[pair[0]]
            assert (edited.geom_contype[g], edited.geom_conaffinity[g]) == (1, 0)
        bid = edited.body(finger).id
        colliding = [g for g in range(edited.ngeom) if edited.geom_bodyid[g] == bid and edited.geom_contype[g]]
        assert len(colliding) == 7  # the six pad capsules and the finger's box
        assert all(edited.geom_condim[g] == 4 for g in colliding)
        assert all(
            original.geom_condim[g] == 6
            for g in range(original.ngeom)
            if original.geom_bodyid[g] == bid and original.geom_contype[g]
        )


OVERRIDE = """
[[geom_override]]
bodies = ["panda0_link7"]
condim = 3
friction = [0.8, 0.01, 0.001]
solref = [0.02, 1.0]
solimp = [0.9, 0.95, 0.001, 0.5, 2.0]
priority = 2
"""

REPLACE = """
[[geom_replace]]
body = "panda0_leftfinger"
type = "box"
geoms = [{ type = "box", size = [0.01, 0.01, 0.02], pos = [0.0, 0.01, 0.05] }]
"""


def test_geom_override_sets_the_contact_settings_of_every_colliding_geom_of_the_body(tmp_path: Path) -> None:
    model = robot_spec(load_description(write(tmp_path, TEMPLATE + OVERRIDE))).compile()
    bid = model.body("panda0_link7").id
    geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == bid]
    colliding = [g for g in geoms if model.geom_contype[g] or model.geom_conaffinity[g]]
    assert colliding and len(colliding) < len(geoms)  # its visual meshes are left alone
    for g in colliding:
        assert model.geom_condim[g] == 3 and model.geom_priority[g] == 2
        np.testing.assert_allclose(model.geom_friction[g], [0.8, 0.01, 0.001])
        np.testing.assert_allclose(model.geom_solref[g], [0.02, 1.0])
        np.testing.assert_allclose(model.geom_solimp[g], [0.9, 0.95, 0.001, 0.5, 2.0])
    for g in set(geoms) - set(colliding):
        assert model.geom_priority[g] == 0


PAD_BODY = """
<mujoco><worldbody><body name="pad">
  <geom type="capsule" fromto="0 0 0 0 0 0.1" size="0.01" friction="0.7 0.02 0.002" condim="4" margin="0.002"
        solref="0.03 1" priority="1" contype="2" conaffinity="4" group="3" rgba="1 0 0 1"/>
  <geom type="capsule" fromto="0 0.01 0 0 0.01 0.1" size="0.01" friction="0.7 0.02 0.002" condim="4"
        margin="0.002" solref="0.03 1" priority="1" contype="2" conaffinity="4" group="3" rgba="1 0 0 1"/>
  <geom type="box" size="0.01 0.01 0.01" pos="0 0 -0.02"/>
  <geom type="capsule" fromto="0 0 0 0.1 0 0" size="0.01" contype="0" conaffinity="0"/>
</body></worldbody></mujoco>
"""


def _pad_description(*geoms: CollisionGeom, kind: str = "capsule") -> RobotDescription:
    return dataclasses.replace(
        load_description("panda"), geom_replacements=(GeomReplacement("pad", kind, geoms),), geom_overrides=()
    )


def test_geom_replace_swaps_a_bodys_colliding_geoms_of_one_type_keeping_their_contact_settings() -> None:
    spec = mujoco.MjSpec.from_string(PAD_BODY)
    edit_geoms(
        spec,
        _pad_description(
            CollisionGeom("capsule", (0.012,), fromto=(0.0, 0.005, 0.0, 0.0, 0.005, 0.08)),
            CollisionGeom("box", (0.01, 0.02, 0.03), pos=(0.0, 0.0, 0.2), quat=(0.0, 1.0, 0.0, 0.0)),
        ),
    )
    model = spec.compile()
    kinds = [mujoco.mjtGeom(t).name for t in model.geom_type]
    # the box and the non-colliding capsule stay; the two colliding capsules become one capsule and one box
    assert sorted(kinds) == sorted(["mjGEOM_BOX", "mjGEOM_CAPSULE", "mjGEOM_CAPSULE", "mjGEOM_BOX"])
    new_capsule, new_box = model.ngeom - 2, model.ngeom - 1
    np.testing.assert_allclose(model.geom_pos[new_capsule], [0.0, 0.005, 0.04])
    np.testing.assert_allclose(model.geom_size[new_capsule][:2], [0.012, 0.04])
    np.testing.assert_allclose(model.geom_pos[new_box], [0.0, 0.0, 0.2])
    np.testing.assert_allclose(model.geom_size[new_box], [0.01, 0.02, 0.03])
    for g in (new_capsule, new_box):
        np.testing.assert_allclose(model.geom_friction[g], [0.7, 0.02, 0.002])
        np.testing.assert_allclose(model.geom_solref[g], [0.03, 1.0])
        assert model.geom_margin[g] == 0.002 and model.geom_condim[g] == 4 and model.geom_priority[g] == 1
        assert (model.geom_contype[g], model.geom_conaffinity[g], model.geom_group[g]) == (2, 4, 3)
        np.testing.assert_allclose(model.geom_rgba[g], [1, 0, 0, 1])


def test_geom_replace_refuses_geoms_that_differ_in_their_contact_settings() -> None:
    spec = mujoco.MjSpec.from_string(PAD_BODY.replace('friction="0.7 0.02 0.002" condim="4"\n', 'condim="4"\n'))
    with pytest.raises(RobotDescriptionError, match="differ in friction"):
        edit_geoms(spec, _pad_description(CollisionGeom("capsule", (0.01,), fromto=(0, 0, 0, 0, 0, 0.1))))


@pytest.mark.parametrize(
    ("old", "new", "words"),
    [
        ('bodies = ["panda0_link7"]', 'bodies = "panda0_link7"', "'bodies'"),
        ("condim = 3", "condim = 5", "condim must be 1, 3, 4 or 6"),
        ("friction = [0.8, 0.01, 0.001]", "friction = [0.8, 0.01]", "'friction' must be a list of 3 numbers"),
        ("priority = 2", "priority = 2.5", "priority must be an integer"),
        ("priority = 2", "prioritty = 2", "unknown key 'prioritty'"),
    ],
)
def test_malformed_geom_override_is_an_error_naming_it(tmp_path: Path, old: str, new: str, words: str) -> None:
    path = write(tmp_path, TEMPLATE + OVERRIDE.replace(old, new))
    with pytest.raises(RobotDescriptionError) as info:
        load_description(path)
    assert words in str(info.value) and "geom_override[0]" in str(info.value) and str(path) in str(info.value)


@pytest.mark.parametrize(
    ("old", "new", "words"),
    [
        ('type = "box"\n', 'type = "mesh"\n', "type must be one of capsule, box, sphere, cylinder"),
        ("geoms = [{", "shapes = [{", "unknown key 'shapes'"),
        ("size = [0.01, 0.01, 0.02], ", "", "geoms[0]: missing required key 'size'"),
        ("pos = [0.0, 0.01, 0.05]", "fromto = [0.0, 0.0, 0.0, 0.0, 0.0, 0.1]", "'fromto' places capsules"),
        ("pos = [0.0, 0.01, 0.05]", "pos = [0.0, 0.01]", "'pos' must be a list of 3 numbers"),
    ],
)
def test_malformed_geom_replace_is_an_error_naming_it(tmp_path: Path, old: str, new: str, words: str) -> None:
    assert old in REPLACE
    path = write(tmp_path, TEMPLATE + REPLACE.replace(old, new, 1))
    with pytest.raises(RobotDescriptionError) as info:
        load_description(path)
    assert words in str(info.value) and "geom_replace[0]" in str(info.value) and str(path) in str(info.value)


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (REPLACE.replace('body = "panda0_leftfinger"', 'body = "panda0_thumb"'), "body 'panda0_thumb'"),
        (REPLACE.replace('type = "box"\n', 'type = "sphere"\n'), "no colliding sphere on body 'panda0_leftfinger'"),
        (OVERRIDE.replace('"panda0_link7"', '"panda0_link77"'), "body 'panda0_link77'"),
        (OVERRIDE.replace('"panda0_link7"', '"world"'), "body 'world' has no colliding geom"),
    ],
)
def test_geom_edit_on_what_the_model_lacks_is_an_error_naming_it(tmp_path: Path, extra: str, words: str) -> None:
    desc = load_description(write(tmp_path, TEMPLATE + extra))
    with pytest.raises(RobotDescriptionError) as info:
        robot_spec(desc)
    assert words in str(info.value) and "panda_copy" in str(info.value)
