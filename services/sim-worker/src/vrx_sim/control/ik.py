"""Differential IK with mink: the end-effector follows a target pose, within joint and speed limits, and the
hand and fingers keep off the table (collision avoidance limit).

mink solves on a robot-only model (the robot plus the table), which is much smaller than the task scene: the
QP has the robot's degrees of freedom only and the collision check sees only robot and table geoms.
"""

from __future__ import annotations

from dataclasses import dataclass

import mink
import mujoco
import numpy as np
from vrx_sim.robots.description import RobotDescription
from vrx_sim.robots.loader import robot_spec
from vrx_sim.scene import TABLE_CENTER, TABLE_GEOM, TABLE_HALF, TABLE_TOP_Z


def ik_model(desc: RobotDescription) -> mujoco.MjModel:
    """Robot plus table; every geom named, since mink addresses collision geoms by name."""
    spec = robot_spec(desc)
    spec.worldbody.add_geom(
        name=TABLE_GEOM,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=list(TABLE_HALF),
        pos=[TABLE_CENTER[0], TABLE_CENTER[1], TABLE_TOP_Z - TABLE_HALF[2]],
    )
    for i, geom in enumerate(spec.geoms):
        if not geom.name:
            geom.name = f"_geom{i}"
    return spec.compile()


def _colliding_geoms_of(model: mujoco.MjModel, bodies: tuple[str, ...]) -> list[str]:
    return [
        model.geom(g).name
        for g in range(model.ngeom)
        if model.body(model.geom_bodyid[g]).name in bodies and (model.geom_contype[g] or model.geom_conaffinity[g])
    ]


@dataclass(frozen=True)
class IKWeights:
    position: float = 1.0
    orientation: float = 0.5
    posture: float = 0.02
    damping: float = 1e-3


class IKSolver:
    """One per session: holds the robot-only configuration that mink linearises around."""

    def __init__(
        self,
        desc: RobotDescription,
        model: mujoco.MjModel | None = None,
        weights: IKWeights | None = None,
        collision_avoidance: bool = True,
    ) -> None:
        self.desc = desc
        self.model = model if model is not None else ik_model(desc)
        self.weights = weights or IKWeights()
        self.configuration = mink.Configuration(self.model)
        self.arm_q = np.array([self.model.jnt_qposadr[self.model.joint(n).id] for n in desc.arm_joints])
        self.site = int(self.model.site(desc.ee_site).id)
        self.ee = mink.FrameTask(
            desc.ee_site,
            "site",
            position_cost=self.weights.position,
            orientation_cost=self.weights.orientation,
            lm_damping=1.0,
        )
        self.posture = mink.PostureTask(self.model, cost=self.weights.posture)
        q_home = self.model.qpos0.copy()
        q_home[self.arm_q] = desc.home
        self.posture.set_target(q_home)
        speeds = dict(zip(desc.arm_joints, desc.max_joint_speed, strict=True))
        self.limits: list[mink.Limit] = [
            mink.ConfigurationLimit(self.model),
            mink.VelocityLimit(self.model, speeds),
        ]
        hand = _colliding_geoms_of(self.model, desc.ik_collision_geoms)
        if collision_avoidance and hand:
            self.limits.append(
                mink.CollisionAvoidanceLimit(
                    self.model,
                    [(hand, [TABLE_GEOM])],
                    minimum_distance_from_collisions=0.004,
                    collision_detection_distance=0.04,
                )
            )
        self.tasks = [self.ee, self.posture]

    def _sync(self, q_arm: np.ndarray) -> None:
        q = self.configuration.q.copy()
        q[self.arm_q] = q_arm
        self.configuration.update(q)

    def ee_pose(self, q_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics of the end-effector site: (position, rotation matrix)."""
        self._sync(q_arm)
        data = self.configuration.data
        return data.site_xpos[self.site].copy(), data.site_xmat[self.site].reshape(3, 3).copy()

    def solve(self, q_arm: np.ndarray, target_pos: np.ndarray, target_rot: np.ndarray, dt: float) -> np.ndarray:
        """Arm joint targets one step of dt towards the target pose, from the current arm joint angles."""
        self._sync(q_arm)
        target = mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(target_rot), target_pos)
        self.ee.set_target(target)
        vel = mink.solve_ik(
            self.configuration,
            self.tasks,
            dt,
            solver="daqp",
            damping=self.weights.damping,
            limits=self.limits,
        )
        return np.asarray(self.configuration.integrate(vel, dt)[self.arm_q])
