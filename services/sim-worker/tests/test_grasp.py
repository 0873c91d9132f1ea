"""Contact settings hold a grasped cube without creep (elliptic cones, impratio), with the arm driven by IK."""

from __future__ import annotations

import mujoco
import numpy as np

from vrx_sim.control.ik import IKSolver, ik_model
from vrx_sim.physics import step_checked
from vrx_sim.world import shared_world

DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


def test_a_lifted_cube_does_not_creep_in_the_grasp() -> None:
    w = shared_world("panda", "place")
    m, d = w.model, mujoco.MjData(w.model)
    ix, robot = w.index, w.robot
    task = w.new_task()
    d.qpos[:] = w.home_qpos()
    task.reset(m, d, seed=2)
    mujoco.mj_forward(m, d)
    ik = IKSolver(robot, ik_model(robot))
    q = np.array(robot.home, dtype=float)
    cube = task.cube_pos(d).copy()
    tick = 0

    def up(dz: float) -> np.ndarray:
        return np.array([0.0, 0.0, dz])

    def hold(target: np.ndarray, gripper: float, ticks: int) -> None:
        nonlocal q, tick
        for _ in range(ticks):
            q = ik.solve(q, target, DOWN, 0.01)
            d.ctrl[ix.arm_ctrl] = q
            d.ctrl[ix.gripper_ctrl] = gripper
            step_checked(m, d, w.physics.substeps, tick)
            tick += 1

    hold(cube + up(0.1), robot.gripper_open, 150)
    hold(cube + up(0.008), robot.gripper_open, 150)
    hold(cube + up(0.008), robot.gripper_closed, 60)
    hold(cube + up(0.2), robot.gripper_closed, 150)
    assert task.is_grasped(m, d) and task.cube_pos(d)[2] > 0.15, "the cube came up with the gripper"

    def offset() -> np.ndarray:
        return task.cube_pos(d) - d.site_xpos[ix.ee_site]

    before = offset()
    hold(cube + up(0.2), robot.gripper_closed, 500)  # 5 s holding still in the air
    creep = float(np.linalg.norm(offset() - before))
    assert creep < 1e-3, f"the cube slid {creep * 1e3:.2f} mm in 5 s"
    assert task.is_grasped(m, d)
