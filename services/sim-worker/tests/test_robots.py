"""Robot descriptions: the Panda loads offline from the installed gymnasium_robotics package, and every broken
description fails with a RobotDescriptionError that names what is wrong (the robot, the key, the joint, the file).
The broken descriptions are written from a self-contained template, so the tests do not depend on panda.toml."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import mujoco
import pytest

from vrx_sim.errors import RobotDescriptionError, VrxSimError
from vrx_sim.robots.description import DESCRIPTIONS_DIR, is_packaged, known_robots, load_description
from vrx_sim.robots.loader import robot_spec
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
