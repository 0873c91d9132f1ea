"""A compiled (robot, task) scene, shared by all sessions of that pair; each session owns only its MjData."""

from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass

import mujoco
import numpy as np

from vrx_schemas.trajectory import compress_model
from vrx_sim.control.ik import ik_model
from vrx_sim.robots.description import RobotDescription, load_description
from vrx_sim.scene import PhysicsOptions, RobotIndex, scene_spec
from vrx_sim.tasks import Task, make_task


@dataclass(frozen=True)
class World:
    robot: RobotDescription
    task_name: str
    physics: PhysicsOptions
    spec: mujoco.MjSpec
    model: mujoco.MjModel
    index: RobotIndex
    model_mjb: bytes
    model_xml: str

    @functools.cached_property
    def ik_model(self) -> mujoco.MjModel:
        """The robot-only model IK solves on, compiled once per world (sessions own their mink data)."""
        return ik_model(self.robot)

    @functools.cached_property
    def model_mjb_zst(self) -> bytes:
        """The trajectory attachment, compressed once per world when the first recording needs it (0.6 s)."""
        return compress_model(self.model_mjb)

    @functools.cached_property
    def model_sha256(self) -> str:
        return hashlib.sha256(self.model_mjb).hexdigest()

    def new_task(self) -> Task:
        """A task instance bound to this model (tasks keep per-episode state, so one per session)."""
        task = make_task(self.task_name)
        task.bind(self.model, self.index)
        return task

    def home_qpos(self) -> np.ndarray:
        q = self.model.qpos0.copy()
        q[self.index.arm_qpos] = self.robot.home
        q[self.index.gripper_qpos] = self.robot.gripper_open
        return q

    def home_ctrl(self) -> np.ndarray:
        ctrl = np.zeros(self.model.nu)
        ctrl[self.index.arm_ctrl] = self.robot.home
        ctrl[self.index.gripper_ctrl] = self.robot.gripper_open
        return ctrl


def _save_mjb(model: mujoco.MjModel) -> bytes:
    buf = np.zeros(mujoco.mj_sizeModel(model), dtype=np.uint8)
    mujoco.mj_saveModel(model, None, buf)
    return buf.tobytes()


def build_world(robot: str | RobotDescription, task: str, physics: PhysicsOptions | None = None) -> World:
    desc = robot if isinstance(robot, RobotDescription) else load_description(robot)
    physics = physics or PhysicsOptions()
    spec = scene_spec(desc, physics)
    scene_task = make_task(task)
    scene_task.build(spec)
    scene_task.build_sensors(spec, desc.finger_bodies)
    model = spec.compile()
    mjb = _save_mjb(model)
    return World(
        robot=desc,
        task_name=task,
        physics=physics,
        spec=spec,
        model=model,
        index=RobotIndex.build(model, desc),
        model_mjb=mjb,
        model_xml=spec.to_xml(),
    )


def shared_world(robot: str, task: str, physics: PhysicsOptions | None = None) -> World:
    """One compiled world per (robot, task, physics options) per process; the default options unless given."""
    return _shared_world(robot, task, physics or PhysicsOptions())


@functools.cache
def _shared_world(robot: str, task: str, physics: PhysicsOptions) -> World:
    return build_world(robot, task, physics)


def model_from_mjb(mjb: bytes) -> mujoco.MjModel:
    """Load a compiled model from the bytes a trajectory carries (from memory, through MuJoCo's VFS)."""
    return mujoco.MjModel.from_binary_path("model.mjb", {"model.mjb": mjb})
