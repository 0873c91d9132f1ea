"""A second robot, loaded from URDF (vrx_arm6, our own fixture), drives the same tasks through the same IK.

Everything here runs real MuJoCo and mink: the URDF is compiled by MuJoCo's importer, the loader adds what URDF
lacks (actuators, the tool centre point) from the robot's TOML description, and the scripted operators do the
tasks through the control mapping exactly as they do with the Panda.
"""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pytest

from vrx_sim.collect import collect
from vrx_sim.control.ik import IKSolver
from vrx_sim.errors import PhysicsError, RobotDescriptionError
from vrx_sim.metrics import episode_metrics
from vrx_sim.physics import step_checked
from vrx_sim.recording import read_trajectory
from vrx_sim.replay import kinematic_frames, replay_model
from vrx_sim.robots.description import DESCRIPTIONS_DIR, RobotDescription, load_description, recorded_description
from vrx_sim.robots.loader import robot_spec
from vrx_sim.scene import RobotIndex
from vrx_sim.tasks import TASKS
from vrx_sim.world import build_world

ROBOT = "vrx_arm6"
HOME_TCP = np.array([0.45, 0.0, 0.25])
DOWN = np.array([0.0, 0.0, -1.0])


@pytest.fixture(scope="module")
def desc() -> RobotDescription:
    return load_description(ROBOT)


@pytest.fixture(scope="module")
def model(desc: RobotDescription) -> mujoco.MjModel:
    return robot_spec(desc).compile()


def _child(element: ET.Element, path: str) -> ET.Element:
    found = element.find(path)
    assert found is not None, f"<{element.tag} name={element.get('name')!r}> has no {path}"
    return found


def _num(element: ET.Element, attribute: str) -> float:
    value = element.get(attribute)
    assert value is not None, f"<{element.tag}> has no {attribute}"
    return float(value)


def _home_data(model: mujoco.MjModel, desc: RobotDescription) -> mujoco.MjData:
    data = mujoco.MjData(model)
    ix = RobotIndex.build(model, desc)
    data.qpos[ix.arm_qpos] = desc.home
    data.qpos[ix.gripper_qpos] = desc.gripper_open
    mujoco.mj_forward(model, data)
    return data


# ---- the fixture and its description ----------------------------------------------------------------------


def test_urdf_is_a_6dof_arm_of_primitives_with_a_two_finger_gripper(desc: RobotDescription) -> None:
    urdf = desc.source.root / desc.source.files[0]
    robot = ET.parse(urdf).getroot()
    assert robot.get("name") == ROBOT
    joints = {j.get("name"): j for j in robot.iter("joint")}
    revolute = [n for n, j in joints.items() if j.get("type") == "revolute"]
    prismatic = [n for n, j in joints.items() if j.get("type") == "prismatic"]
    assert revolute == list(desc.arm_joints)
    assert prismatic == list(desc.gripper_joints)
    for name in (*revolute, *prismatic):
        limit = _child(joints[name], "limit")
        assert _num(limit, "lower") < _num(limit, "upper"), name
        assert _num(limit, "effort") > 0 and _num(limit, "velocity") > 0, name
    for link in robot.iter("link"):
        name = link.get("name")
        mass = _num(_child(link, "inertial/mass"), "value")
        inertia = _child(link, "inertial/inertia")
        ixx, iyy, izz = (_num(inertia, k) for k in ("ixx", "iyy", "izz"))
        assert mass > 0 and min(ixx, iyy, izz) > 0, name
        assert ixx + iyy >= izz and iyy + izz >= ixx and izz + ixx >= iyy, f"{name}: non-physical inertia"
        assert link.findall("visual") and link.findall("collision"), name
        for geometry in link.iter("geometry"):
            assert [g.tag for g in geometry] in (["box"], ["cylinder"], ["sphere"]), f"{name}: primitives only"
    for finger in desc.finger_bodies:
        link = _child(robot, f"link[@name='{finger}']")
        pads = [g for g in link.findall("collision") if g.find("geometry/box") is not None]
        assert pads, f"{finger}: the finger pads are boxes"


def test_description_loads_and_the_loader_adds_what_urdf_lacks(desc: RobotDescription, model: mujoco.MjModel) -> None:
    assert desc.source.format == "urdf"
    raw = mujoco.MjSpec.from_file(str(desc.source.root / desc.source.files[0])).compile()
    assert raw.nu == 0 and raw.nsite == 0, "the URDF itself has no actuators and no sites"
    assert model.nu == 8, "one position actuator per joint, added by the loader from [[actuators]]"
    assert model.site(desc.ee_site).id >= 0
    ix = RobotIndex.build(model, desc)  # every name of the description resolves
    assert len(ix.arm_qpos) == 6 and len(ix.gripper_qpos) == 2 and len(ix.gripper_ctrl) == 2
    for act in desc.added_actuators:
        a = model.actuator(act.joint)
        assert a.gainprm[0] == pytest.approx(act.kp)
        assert a.biasprm[1] == pytest.approx(-act.kp) and a.biasprm[2] == pytest.approx(-act.kv)
        assert a.forcerange[1] == pytest.approx(act.force_limit)
        np.testing.assert_allclose(a.ctrlrange, model.joint(act.joint).range)
    assert {model.body(b).id for b in desc.finger_bodies} == {
        model.jnt_bodyid[model.joint(j).id] for j in desc.gripper_joints
    }


def test_reach_and_gripper_opening(desc: RobotDescription, model: mujoco.MjModel) -> None:
    data = mujoco.MjData(model)  # qpos0: the arm stretched straight up, the fingers shut
    mujoco.mj_forward(model, data)
    shoulder = data.xanchor[model.joint(desc.arm_joints[1]).id]
    reach = float(np.linalg.norm(data.site_xpos[model.site(desc.ee_site).id] - shoulder))
    assert reach >= 0.8

    def pad_gap(q: float) -> float:
        ix = RobotIndex.build(model, desc)
        data.qpos[ix.gripper_qpos] = q
        mujoco.mj_forward(model, data)
        pads = [model.geom(f"{side}_pad").id for side in ("left", "right")]
        centres = [data.geom_xpos[g] for g in pads]
        half_thickness = [model.geom_size[g][1] for g in pads]
        return float(np.linalg.norm(centres[0] - centres[1])) - sum(half_thickness)

    assert pad_gap(desc.gripper_open) >= 0.07, "opens wide enough for a 5 cm cube"
    assert 0.0 < pad_gap(desc.gripper_closed) < 0.01, "closes tighter than any cube, without touching itself"


# ---- home posture and IK ----------------------------------------------------------------------------------


def test_home_puts_the_tcp_over_the_table_pointing_down(desc: RobotDescription, model: mujoco.MjModel) -> None:
    data = _home_data(model, desc)
    site = model.site(desc.ee_site).id
    tcp = data.site_xpos[site]
    assert np.linalg.norm(tcp - HOME_TCP) < 0.01
    z_axis = data.site_xmat[site].reshape(3, 3)[:, 2]
    assert float(z_axis @ DOWN) > 0.99
    # Between the pads, 1.5 cm above the fingertips.
    pads = [model.geom(f"{side}_pad").id for side in ("left", "right")]
    assert np.linalg.norm(tcp[:2] - np.mean([data.geom_xpos[g][:2] for g in pads], axis=0)) < 1e-3
    tips = min(data.geom_xpos[g][2] - model.geom_size[g][2] for g in pads)
    assert tcp[2] - tips == pytest.approx(0.015, abs=0.003)


@pytest.mark.parametrize(
    "target",
    [(0.45, 0.0, 0.10), (0.40, -0.20, 0.04), (0.60, 0.20, 0.06), (0.55, 0.12, 0.38), (0.35, 0.0, 0.04)],
)
def test_ik_drives_the_tcp_to_points_over_the_table(desc: RobotDescription, target: tuple[float, float, float]) -> None:
    ik = IKSolver(desc)
    q = np.array(desc.home, dtype=float)
    _, home_rot = ik.ee_pose(q)
    goal = np.array(target)
    for _ in range(400):
        q = ik.solve(q, goal, home_rot, 0.01)
    pos, rot = ik.ee_pose(q)
    assert np.linalg.norm(pos - goal) < 0.005
    assert float(rot[:, 2] @ DOWN) > 0.99


# ---- the tasks, through IK --------------------------------------------------------------------------------


@pytest.mark.parametrize("task", ["push", "place", "stack"])
def test_scripted_operator_does_the_task_with_this_robot(task: str) -> None:
    runs = list(collect(task, "controller", episodes=3, seed=0, out_dir=None, robot=ROBOT))
    outcomes = [(r.seed, r.status, r.reason) for r in runs]
    assert sum(r.success for r in runs) >= 2, outcomes
    if task != "push":
        assert all(r.grasped for r in runs if r.success), outcomes


@pytest.mark.parametrize("task", sorted(TASKS))
def test_noisy_control_keeps_the_physics_sound(task: str) -> None:
    """Jab the hand at the cubes and into the table for 5 s, with noisy joint and gripper commands."""
    world = build_world(ROBOT, task)
    model, ix, robot = world.model, world.index, world.robot
    data = mujoco.MjData(model)
    data.qpos[:] = world.home_qpos()
    data.ctrl[:] = world.home_ctrl()
    scene_task = world.new_task()
    scene_task.reset(model, data, seed=3)
    mujoco.mj_forward(model, data)
    rng = np.random.default_rng(11)
    ik = IKSolver(robot, collision_avoidance=False)  # lets the targets go below the table top
    q = np.array(robot.home, dtype=float)
    _, down = ik.ee_pose(q)
    ours = model.body_rootid == model.body_rootid[model.site_bodyid[ix.ee_site]]
    table = model.geom("table").id
    touched = {"table": 0, "objects": 0}
    gripper, goal = robot.gripper_open, np.zeros(3)
    for tick in range(1, 5 * world.physics.tick_hz + 1):
        if tick % 40 == 1:  # a new jab: at the cube or at the target, from 3 cm below the table to 15 cm above
            near = scene_task.cube_pos(data) if rng.uniform() < 0.5 else scene_task.target
            goal = np.array([*(near[:2] + rng.normal(0.0, 0.04, size=2)), rng.uniform(-0.03, 0.15)])
        if tick % 50 == 0:
            gripper = robot.gripper_closed if gripper == robot.gripper_open else robot.gripper_open
        q = ik.solve(q, goal, down, 1.0 / world.physics.tick_hz)
        data.ctrl[ix.arm_ctrl] = q + rng.normal(0.0, 0.03, size=q.size)
        data.ctrl[ix.gripper_ctrl] = gripper + rng.normal(0.0, 0.003, size=2)
        np.clip(data.ctrl, ix.ctrl_low, ix.ctrl_high, out=data.ctrl)
        try:
            step_checked(model, data, world.physics.substeps, tick)
        except PhysicsError as exc:
            pytest.fail(f"{task}: {exc}")
        for g1, g2 in data.contact.geom[: data.ncon]:
            if ours[model.geom_bodyid[g1]] != ours[model.geom_bodyid[g2]]:  # the robot against something else
                touched["table" if table in (g1, g2) else "objects"] += 1
    assert touched["table"] > 0 and touched["objects"] > 0, f"the jabs should hit table and cubes: {touched}"
    assert np.isfinite(data.qvel).all()


# ---- a robot from a description file of one's own: its trajectories carry it --------------------------------


def test_a_trajectory_of_a_robot_loaded_from_a_path_is_scored_and_replayed_without_that_file(tmp_path: Path) -> None:
    """A description tried from a file before it is packaged: its episodes record the description's text, so
    their metrics and kinematic replay need neither the file (deleted here) nor a packaged robot of that name."""
    packaged = DESCRIPTIONS_DIR / f"{ROBOT}.toml"
    text = packaged.read_text().replace(f'name = "{ROBOT}"', 'name = "my_arm6"', 1)
    text = text.replace('path = "../urdf/vrx_arm6"', f'path = "{(packaged.parent / "../urdf/vrx_arm6").resolve()}"')
    own = tmp_path / "my_arm6.toml"
    own.write_text(text)
    (run,) = collect("place", "controller", episodes=1, seed=3, out_dir=tmp_path / "out", robot=str(own))
    assert run.success and run.path is not None
    own.unlink()
    traj = read_trajectory(run.path)
    assert traj.header.robot == "my_arm6" and traj.header.robot_description == text
    metrics = episode_metrics(traj)
    assert metrics.success and metrics.grasp_success and metrics.rms_joint_acc is not None
    recorded = recorded_description(traj.header.robot, traj.header.robot_description)
    assert recorded.arm_joints == load_description(ROBOT).arm_joints
    _, data = next(iter(kinematic_frames(traj)))
    assert data.site_xpos[replay_model(traj).site(recorded.ee_site).id][2] > 0.1


def test_a_recorded_description_has_the_names_of_the_one_loaded() -> None:
    for name in ("panda", ROBOT):
        loaded = load_description(name)
        assert loaded.text == (DESCRIPTIONS_DIR / f"{name}.toml").read_text()
        again = recorded_description(name, loaded.text)
        assert dataclasses.replace(again, source=loaded.source) == loaded  # only the model files are not read
        assert recorded_description(name, "") == loaded  # older files: the packaged description of that name


def test_a_recorded_description_that_is_not_toml_is_an_error_naming_the_robot() -> None:
    with pytest.raises(RobotDescriptionError, match=r"my_arm6.*as recorded.*TOML"):
        recorded_description("my_arm6", "name = [")
