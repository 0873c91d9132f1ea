"""The three tasks on the real Panda scene: seeded randomisation, success and failure checks, grasp detection and
phase progress. States are set through qpos and stepped with MuJoCo; the phase test drives a whole SimSession."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from vrx.v1 import input_pb2
from vrx_sim.control.geometry import set_pose
from vrx_sim.control.ik import IKSolver, ik_model
from vrx_sim.scene import CUBE_HALF, TABLE_CENTER, TABLE_HALF, TABLE_TOP_Z
from vrx_sim.session import SimSession
from vrx_sim.tasks import place, push, stack
from vrx_sim.tasks.base import RANDOMISATION_RADIUS, Task, place_cube
from vrx_sim.world import World, shared_world

TASK_NAMES = ("push", "place", "stack")
# The params each task samples, and the nominal centre each must stay within 3 cm of.
CENTRES = {
    "push": {"cube_xy": push.CUBE_START, "target_xy": push.ZONE_CENTER},
    "place": {"cube_xy": place.CUBE_START, "target_xy": place.TARGET_CENTER},
    "stack": {"cube_xy": stack.CUBE_START, "tower_xy": stack.TOWER_CENTER},
}
SUBSTEPS = 5


def fresh(task_name: str, seed: int = 3) -> tuple[World, Task, mujoco.MjData]:
    """A session-like start: arm at home holding its posture, gripper open, task reset with seed."""
    w = shared_world("panda", task_name)
    task = w.new_task()
    data = mujoco.MjData(w.model)
    data.qpos[:] = w.home_qpos()
    data.ctrl[:] = w.home_ctrl()
    task.reset(w.model, data, seed)
    mujoco.mj_forward(w.model, data)
    return w, task, data


def settle(w: World, task: Task, data: mujoco.MjData, ticks: int):
    step = None
    for _ in range(ticks):
        mujoco.mj_step(w.model, data, SUBSTEPS)
        step = task.step(w.model, data)
    return step


# ---- randomisation ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("task_name", TASK_NAMES)
def test_same_seed_gives_the_same_params(task_name: str) -> None:
    w = shared_world("panda", task_name)
    a, b = w.new_task(), w.new_task()
    for seed in (0, 1, 42, 2**31 - 1):
        assert a.sample(np.random.default_rng(seed)) == b.sample(np.random.default_rng(seed))
        da, db = mujoco.MjData(w.model), mujoco.MjData(w.model)
        assert a.reset(w.model, da, seed) == b.reset(w.model, db, seed)
        np.testing.assert_array_equal(da.qpos, db.qpos)
        np.testing.assert_array_equal(da.mocap_pos, db.mocap_pos)
        np.testing.assert_array_equal(a.target, b.target)


@pytest.mark.parametrize("task_name", TASK_NAMES)
def test_sampled_positions_lie_within_3_cm_of_their_nominal_centres(task_name: str) -> None:
    w = shared_world("panda", task_name)
    task = w.new_task()
    centres = CENTRES[task_name]
    assert pytest.approx(0.03) == RANDOMISATION_RADIUS
    farthest = dict.fromkeys(centres, 0.0)
    for seed in range(200):
        params = task.sample(np.random.default_rng(seed))
        for key, centre in centres.items():
            dist = float(np.hypot(params[key][0] - centre[0], params[key][1] - centre[1]))
            assert dist <= 0.03 + 1e-12, (seed, key, dist)
            farthest[key] = max(farthest[key], dist)
    for key, dist in farthest.items():
        assert dist > 0.02, f"{key} hardly varies over 200 seeds (at most {dist:.4f} m)"


@pytest.mark.parametrize("task_name", TASK_NAMES)
def test_different_seeds_give_different_params(task_name: str) -> None:
    task = shared_world("panda", task_name).new_task()
    samples = [task.sample(np.random.default_rng(seed)) for seed in range(200)]
    for key in CENTRES[task_name]:
        values = {tuple(s[key]) for s in samples}
        assert len(values) == 200, key
    assert samples[0] != samples[1]


@pytest.mark.parametrize("task_name", TASK_NAMES)
def test_reset_puts_the_objects_where_the_params_say(task_name: str) -> None:
    _, task, data = fresh(task_name, seed=17)
    cube_xy = task.params["cube_xy"]
    np.testing.assert_allclose(task.cube_pos(data), [cube_xy[0], cube_xy[1], TABLE_TOP_Z + CUBE_HALF])
    goal_xy = task.params["tower_xy" if task_name == "stack" else "target_xy"]
    np.testing.assert_allclose(task.target[:2], goal_xy)


# ---- success -----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("task_name", TASK_NAMES)
def test_fresh_episode_is_neither_succeeded_nor_failed(task_name: str) -> None:
    w, task, data = fresh(task_name)
    step = settle(w, task, data, 30)
    assert not step.success
    assert step.failure is None
    assert step.phase == 0
    assert not step.grasped


@pytest.mark.parametrize("task_name", TASK_NAMES)
def test_cube_at_rest_on_the_target_is_a_success(task_name: str) -> None:
    w, task, data = fresh(task_name)
    place_cube(data, task.cube, task.target[:2], float(task.target[2]))  # for stack: on top of the tower
    mujoco.mj_forward(w.model, data)
    step = settle(w, task, data, 30)
    assert task.check_success(w.model, data, grasped=False)
    assert step.success
    assert step.failure is None
    assert task.phases[step.phase] == "done"


@pytest.mark.parametrize("task_name", TASK_NAMES)
def test_cube_beside_the_target_is_no_success(task_name: str) -> None:
    w, task, data = fresh(task_name)
    beside = task.target[:2] + np.array([0.0, 0.08])  # outside every tolerance (push zone radius 5 cm)
    place_cube(data, task.cube, beside)
    mujoco.mj_forward(w.model, data)
    step = settle(w, task, data, 30)
    assert not step.success
    assert not task.check_success(w.model, data, grasped=False)


@pytest.mark.parametrize("task_name", ["place", "stack"])
def test_cube_on_the_target_but_still_grasped_is_no_success(task_name: str) -> None:
    w, task, data = fresh(task_name)
    place_cube(data, task.cube, task.target[:2], float(task.target[2]))
    mujoco.mj_forward(w.model, data)
    settle(w, task, data, 30)
    assert task.check_success(w.model, data, grasped=False)
    assert not task.check_success(w.model, data, grasped=True)


def test_stack_cube_on_a_displaced_tower_is_no_success() -> None:
    w, task, data = fresh("stack")
    # Shift the whole tower 2 cm: the cube goes on its new top, but the tower is no longer where it was built.
    for i, cube in enumerate(task.tower):
        place_cube(data, cube, task.target[:2] + np.array([0.02, 0.0]), TABLE_TOP_Z + CUBE_HALF * (2 * i + 1))
    place_cube(data, task.cube, task.target[:2] + np.array([0.02, 0.0]), float(task.target[2]))
    mujoco.mj_forward(w.model, data)
    step = settle(w, task, data, 30)
    assert not task.tower_intact(data)
    assert not step.success


# ---- failure -----------------------------------------------------------------------------------------------


def test_stack_tower_cube_moved_aside_is_a_toppled_failure() -> None:
    w, task, data = fresh("stack")
    top = task.tower[-1]
    place_cube(data, top, task.target[:2] + np.array([0.0, -0.12]))  # the top cube now lies on the table
    mujoco.mj_forward(w.model, data)
    step = settle(w, task, data, 10)
    failure = task.check_failure(data)
    assert failure is not None and "toppled" in failure
    assert step.failure == failure
    assert not task.tower_intact(data)


def test_stack_tower_knocked_out_at_the_bottom_collapses_into_a_toppled_failure() -> None:
    w, task, data = fresh("stack")
    bottom = task.tower[0]
    place_cube(data, bottom, task.target[:2] + np.array([0.0, -0.12]))  # pulled out: the rest falls
    mujoco.mj_forward(w.model, data)
    settle(w, task, data, 100)
    failure = task.check_failure(data)
    assert failure is not None and "toppled" in failure


@pytest.mark.parametrize("task_name", TASK_NAMES)
@pytest.mark.parametrize(
    "where",
    [
        (TABLE_CENTER[0] + TABLE_HALF[0] + 0.1, 0.0, 0.2),  # beyond the front edge
        (0.45, TABLE_CENTER[1] - TABLE_HALF[1] - 0.1, 0.2),  # beyond the side edge
        (0.45, 0.0, TABLE_TOP_Z - 0.2),  # under the table top (fell through or below it)
    ],
)
def test_cube_off_the_table_is_a_fell_off_failure(task_name: str, where) -> None:
    w, task, data = fresh(task_name)
    place_cube(data, task.cube, np.asarray(where[:2]), where[2])
    mujoco.mj_forward(w.model, data)
    failure = task.check_failure(data)
    assert failure is not None and "fell off" in failure


# ---- grasp -------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def grasp_posture() -> np.ndarray:
    """Arm joint angles with the tcp at the place task's cube centre (seed 5), gripper pointing down."""
    w = shared_world("panda", "place")
    _, task, data = fresh("place", seed=5)
    ik = IKSolver(w.robot, ik_model(w.robot))
    q = np.asarray(w.robot.home, dtype=float)
    _, rot = ik.ee_pose(q)
    cube = task.cube_pos(data).copy()
    for _ in range(400):
        q = ik.solve(q, cube, rot, 0.01)
    assert np.linalg.norm(ik.ee_pose(q)[0] - cube) < 0.004
    return q


def _at_cube(q: np.ndarray) -> tuple[World, Task, mujoco.MjData]:
    w, task, data = fresh("place", seed=5)
    ix = w.index
    data.qpos[ix.arm_qpos] = q
    data.ctrl[ix.arm_ctrl] = q
    mujoco.mj_forward(w.model, data)
    return w, task, data


def test_closing_the_gripper_on_the_cube_is_a_grasp(grasp_posture: np.ndarray) -> None:
    w, task, data = _at_cube(grasp_posture)
    assert not task.is_grasped(w.model, data)  # open fingers around the cube: no pinch yet
    data.ctrl[w.index.gripper_ctrl] = w.robot.gripper_closed
    step = settle(w, task, data, 50)
    assert task.is_grasped(w.model, data)
    assert step.grasped
    # Both fingers stopped on the cube's faces, not closed through it.
    assert np.all(data.qpos[w.index.gripper_qpos] > CUBE_HALF - 0.003)


def test_open_gripper_around_the_cube_is_no_grasp(grasp_posture: np.ndarray) -> None:
    w, task, data = _at_cube(grasp_posture)
    step = settle(w, task, data, 50)
    assert not task.is_grasped(w.model, data)
    assert not step.grasped


def test_closed_gripper_with_the_cube_elsewhere_is_no_grasp(grasp_posture: np.ndarray) -> None:
    w, task, data = _at_cube(grasp_posture)
    place_cube(data, task.cube, task.cube_pos(data)[:2] + np.array([0.0, 0.15]))
    mujoco.mj_forward(w.model, data)
    data.ctrl[w.index.gripper_ctrl] = w.robot.gripper_closed
    step = settle(w, task, data, 50)
    assert not task.is_grasped(w.model, data)
    assert not step.grasped


def test_opening_the_gripper_again_releases_the_grasp(grasp_posture: np.ndarray) -> None:
    w, task, data = _at_cube(grasp_posture)
    data.ctrl[w.index.gripper_ctrl] = w.robot.gripper_closed
    settle(w, task, data, 50)
    assert task.is_grasped(w.model, data)
    data.ctrl[w.index.gripper_ctrl] = w.robot.gripper_open
    settle(w, task, data, 50)
    assert not task.is_grasped(w.model, data)


def test_place_phases_advance_reach_grasp_transport_when_the_cube_is_held_and_lifted(
    grasp_posture: np.ndarray,
) -> None:
    w, task, data = fresh("place", seed=5)
    ix = w.index
    assert task.phases[settle(w, task, data, 5).phase] == "reach"
    # The hand around the cube: grasp phase.
    data.qpos[ix.arm_qpos] = grasp_posture
    data.ctrl[ix.arm_ctrl] = grasp_posture
    mujoco.mj_forward(w.model, data)
    assert task.phases[settle(w, task, data, 5).phase] == "grasp"
    assert not task.grasp_succeeded
    # Close and lift 10 cm with the IK: transport phase, and the grasp counts as a success.
    data.ctrl[ix.gripper_ctrl] = w.robot.gripper_closed
    settle(w, task, data, 50)
    ik = IKSolver(w.robot, ik_model(w.robot))
    q = grasp_posture.copy()
    _, rot = ik.ee_pose(q)
    up = task.cube_pos(data) + np.array([0.0, 0.0, 0.10])
    for _ in range(150):
        q = ik.solve(q, up, rot, 0.01)
        data.ctrl[ix.arm_ctrl] = q
        step = settle(w, task, data, 1)
    assert step.grasped
    assert task.cube_pos(data)[2] > TABLE_TOP_Z + CUBE_HALF + 0.08
    assert task.phases[step.phase] == "transport"
    assert task.grasp_succeeded


# ---- a whole session -----------------------------------------------------------------------------------------


def _controller(seq: int, pos: np.ndarray, grip: float, trigger: float) -> input_pb2.OperatorInput:
    msg = input_pb2.OperatorInput(seq=seq)
    msg.right.tracked = True
    set_pose(msg.right.pose, pos, np.array([0.0, 1.0, 0.0, 0.0]))
    msg.right.grip = grip
    msg.right.trigger = trigger
    return msg


def test_session_driven_by_a_controller_walks_the_place_phases_in_order() -> None:
    """Clutch in, bring the tcp above the cube, down around it, pull the trigger, lift: reach, grasp, transport."""
    w = shared_world("panda", "place")
    session = SimSession(w, mode="controller")
    session.start_episode(seed=5)
    cube = session.task.cube_pos(session.data).copy()
    tcp0 = session.mapping.target_pos.copy()
    hand0 = np.array([0.25, -0.2, 0.95])
    plan = [  # (tcp goal, trigger, ticks); the first tick grips with the hand at hand0 (the clutch anchor)
        (tcp0, 0.0, 1),
        (cube + np.array([0.0, 0.0, 0.10]), 0.0, 120),
        (cube, 0.0, 100),
        (cube, 1.0, 60),
        (cube + np.array([0.0, 0.0, 0.12]), 1.0, 100),
    ]
    seq = 0
    phases: list[int] = []
    grasped: list[bool] = []
    for goal, trigger, ticks in plan:
        for _ in range(ticks):
            seq += 1
            session.offer_input(_controller(seq, hand0 + (goal - tcp0), grip=1.0, trigger=trigger))
            r = session.tick()
            assert not r.done
            phases.append(r.phase)
            grasped.append(r.grasped)
    names = [session.task.phases[p] for p in phases]
    assert phases == sorted(phases), names  # forward only, no flicker back
    firsts = [names.index(n) for n in ("reach", "grasp", "transport")]
    assert firsts == sorted(firsts), names
    assert names[0] == "reach" and names[-1] == "transport"
    assert grasped[-1]
    assert session.task.cube_pos(session.data)[2] > TABLE_TOP_Z + CUBE_HALF + 0.08
    assert session.task.grasp_succeeded
    outcome = session.end_episode()
    assert outcome.grasped and not outcome.success


def _pinch_in_contacts(w: World, task: Task, data: mujoco.MjData) -> bool:
    """The grasp as the contact list tells it: some contact of the cube's geom with a geom of each finger."""
    assert task.cube is not None
    geoms = data.contact.geom[: data.ncon]
    bodies = w.model.geom_bodyid[geoms]
    with_cube = (geoms == task.cube.geom).any(axis=1)
    other = np.where(geoms[:, 0] == task.cube.geom, bodies[:, 1], bodies[:, 0])[with_cube]
    left, right = w.index.finger_bodies
    return bool((other == left).any() and (other == right).any())


@pytest.mark.parametrize("task_name", ["place", "stack"])
def test_the_grasp_sensors_say_what_the_contact_list_says(task_name: str) -> None:
    """Every tick of scripted episodes (reaches, pinches, carries, releases): the two contact sensors the grasp
    check reads agree with a scan of MuJoCo's contact list."""
    from vrx_sim.collect import scripted_operator

    w = shared_world("panda", task_name)
    agree = grasped = touching_one = 0
    for seed in (0, 1):
        session = SimSession(w)
        session.start_episode(seed)
        operator = scripted_operator(session, seed)
        while session.active:
            msg = operator.act(session.tick_count / w.physics.tick_hz)
            if msg is not None:
                session.offer_input(msg)
            session.tick()
            sensed = session.task.is_grasped(w.model, session.data)
            assert sensed == _pinch_in_contacts(w, session.task, session.data), session.tick_count
            agree += 1
            grasped += sensed
            touch = session.data.sensordata[list(session.task._touch)]
            touching_one += int((touch > 0).sum() == 1)
    assert grasped > 100 and touching_one > 0 and agree > grasped  # pinches, one-finger touches, free ticks


def test_a_task_that_does_not_grasp_still_answers_whether_the_cube_is_held() -> None:
    w, task, data = fresh("push")
    assert not task.uses_grasp and not task.is_grasped(w.model, data)
    assert task.is_grasped(w.model, data) == _pinch_in_contacts(w, task, data)
