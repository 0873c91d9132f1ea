"""The workbench every task shares: robot on a table, lights, cameras, physics options tuned for grasping.

A scene is compiled once per (robot, task) and shared by every session of that pair; per-episode placement
(cubes, targets) happens through qpos and mocap bodies at reset, so no episode recompiles.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from vrx_sim.robots.description import RobotDescription
from vrx_sim.robots.loader import robot_spec

TABLE_TOP_Z = 0.0
TABLE_CENTER = (0.45, 0.0)
TABLE_HALF = (0.45, 0.6, 0.02)
TABLE_GEOM = "table"
CUBE_HALF = 0.025  # 5 cm cubes: the Panda gripper opens to 8 cm
CUBE_MASS = 0.1


@dataclass(frozen=True)
class PhysicsOptions:
    """Simulation settings that go into every trajectory, so a replay uses the very same ones."""

    tick_hz: int = 100
    # 2.5 ms steps (400 Hz; the paper steps PhysX at 100 Hz), not 2 ms: a tick's physics costs ~20 % less, the
    # paper's metrics over 50 scripted episodes a cell are those of 2 ms steps within an episode's success and
    # a few % (RMS cube acceleration of the push +9 %), and a stack episode's deepest contact penetration is
    # 2.0 / 2.7 / 3.6 mm (median / p90 / max) against 1.9 / 3.2 / 4.1. At 3 substeps the physics cost 35-40 %
    # less but the pushed cube's RMS acceleration rose 20 %. VRX_SIM_SUBSTEPS sets another count; every
    # trajectory records its own.
    substeps: int = 4
    cone: str = "elliptic"  # elliptic cones + high impratio hold a grasped cube without creep
    impratio: float = 10.0
    integrator: str = "implicitfast"
    iterations: int = 30
    ls_iterations: int = 20
    noslip_iterations: int = 0
    sleep: bool = True  # resting bodies (a tower, a cube not yet touched) sleep: a third of the step cost

    @property
    def timestep(self) -> float:
        return 1.0 / (self.tick_hz * self.substeps)

    def apply(self, spec: mujoco.MjSpec) -> None:
        spec.option.timestep = self.timestep
        spec.option.cone = getattr(mujoco.mjtCone, f"mjCONE_{self.cone.upper()}")
        spec.option.impratio = self.impratio
        spec.option.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{self.integrator.upper()}")
        spec.option.iterations = self.iterations
        spec.option.ls_iterations = self.ls_iterations
        spec.option.noslip_iterations = self.noslip_iterations
        if self.sleep:
            spec.option.enableflags |= int(mujoco.mjtEnableBit.mjENBL_SLEEP)


def _add_environment(spec: mujoco.MjSpec, desc: RobotDescription) -> None:
    world = spec.worldbody
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 960
    world.add_light(name="key", pos=[0.6, -0.8, 2.0], dir=[-0.2, 0.4, -1.0], castshadow=False, diffuse=[0.7, 0.7, 0.7])
    world.add_light(name="fill", pos=[-0.5, 0.8, 1.8], dir=[0.4, -0.4, -1.0], castshadow=False, diffuse=[0.4, 0.4, 0.4])
    world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[3, 3, 0.1],
        pos=[0, 0, -0.75],
        rgba=[0.25, 0.27, 0.3, 1],
        contype=0,
        conaffinity=0,
    )
    world.add_geom(
        name=TABLE_GEOM,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=list(TABLE_HALF),
        pos=[TABLE_CENTER[0], TABLE_CENTER[1], TABLE_TOP_Z - TABLE_HALF[2]],
        rgba=[0.55, 0.45, 0.35, 1],
        friction=[0.5, 0.005, 0.0001],
    )
    world.add_camera(name="front", pos=[1.45, 0.0, 0.55], xyaxes=[0, 1, 0, -0.38, 0, 0.92], fovy=50)
    world.add_camera(name="overhead", pos=[0.5, 0.0, 1.3], xyaxes=[0, -1, 0, 1, 0, 0], fovy=55)
    world.add_camera(name="side", pos=[0.5, -1.1, 0.45], xyaxes=[1, 0, 0, 0, 0.3, 0.95], fovy=50)
    # The robot base stands on the table: its first links touching the top is not a collision.
    root = next(iter(spec.worldbody.bodies))
    for body in [root, *root.bodies]:
        spec.add_exclude(bodyname1=body.name, bodyname2="world")
    # MuJoCo leaves out a body's contacts with its parent, but not where the parent is welded to the world (so
    # that things touch the floor): the base is, and its child links, which meet it at their joint, would be
    # checked against it in every step. The Panda's link0 and link1 stay 1 mm apart over the whole range of
    # joint 1; their mesh pair was a step's costliest narrowphase test (6-7 us a tick of 4 steps).
    if not root.joints:
        for child in root.bodies:
            spec.add_exclude(bodyname1=root.name, bodyname2=child.name)


def add_cube(spec: mujoco.MjSpec, name: str, rgba: list[float]) -> None:
    body = spec.worldbody.add_body(name=name, pos=[0.5, 0, TABLE_TOP_Z + CUBE_HALF])
    body.add_freejoint(name=f"{name}_joint")
    body.add_geom(
        name=f"{name}_geom",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[CUBE_HALF] * 3,
        mass=CUBE_MASS,
        rgba=rgba,
        friction=[0.6, 0.01, 0.0002],
        condim=4,
        solref=[0.01, 1],
        solimp=[0.95, 0.99, 0.001, 0.5, 2],
    )


def add_target_marker(spec: mujoco.MjSpec, name: str, radius: float, rgba: list[float]) -> None:
    """A mocap body with a flat, non-colliding disc: moved per episode without recompiling."""
    body = spec.worldbody.add_body(name=name, mocap=True, pos=[0.5, 0.1, TABLE_TOP_Z])
    body.add_geom(
        name=f"{name}_geom",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[radius, 0.0008, 0],
        rgba=rgba,
        contype=0,
        conaffinity=0,
        group=1,
    )


def scene_spec(desc: RobotDescription, physics: PhysicsOptions) -> mujoco.MjSpec:
    spec = robot_spec(desc)
    spec.modelname = f"{desc.name}_workbench"
    physics.apply(spec)
    _add_environment(spec, desc)
    # A home keyframe-free reset: tasks set qpos explicitly from the description's home posture.
    return spec


@dataclass(frozen=True)
class RobotIndex:
    """Addresses of the robot's pieces in a compiled scene: computed once, used on every tick."""

    arm_qpos: np.ndarray
    arm_dof: np.ndarray
    gripper_qpos: np.ndarray
    arm_ctrl: np.ndarray
    gripper_ctrl: np.ndarray
    ee_site: int
    finger_bodies: tuple[int, int]
    ctrl_low: np.ndarray
    ctrl_high: np.ndarray

    @classmethod
    def build(cls, model: mujoco.MjModel, desc: RobotDescription) -> RobotIndex:
        def jnt(name: str) -> int:
            return int(model.joint(name).id)

        arm_j = [jnt(n) for n in desc.arm_joints]
        return cls(
            arm_qpos=np.array([model.jnt_qposadr[j] for j in arm_j]),
            arm_dof=np.array([model.jnt_dofadr[j] for j in arm_j]),
            gripper_qpos=np.array([model.jnt_qposadr[jnt(n)] for n in desc.gripper_joints]),
            arm_ctrl=np.array([model.actuator(n).id for n in desc.arm_actuators]),
            gripper_ctrl=np.array([model.actuator(n).id for n in desc.gripper_actuators]),
            ee_site=int(model.site(desc.ee_site).id),
            finger_bodies=(
                int(model.body(desc.finger_bodies[0]).id),
                int(model.body(desc.finger_bodies[1]).id),
            ),
            ctrl_low=model.actuator_ctrlrange[:, 0].copy(),
            ctrl_high=model.actuator_ctrlrange[:, 1].copy(),
        )
