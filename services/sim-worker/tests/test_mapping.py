"""Control mappings (clutch, workspace and speed limits, handle, hybrid and posture modes) and the mink IK solver,
on the real Panda description and model."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from vrx.v1 import input_pb2
from vrx_sim.control.geometry import axis_angle_mat, mat_to_quat, quat_to_mat, set_pose
from vrx_sim.control.ik import IKSolver, ik_model
from vrx_sim.control.mapping import (
    HANDLE_SPEED,
    WORKSPACE_HIGH,
    WORKSPACE_LOW,
    Actuators,
    ControlConfig,
    ControlMapping,
)
from vrx_sim.errors import ConfigurationError
from vrx_sim.scene import TABLE_GEOM, TABLE_TOP_Z
from vrx_sim.world import World, shared_world

DT = 0.01
HAND0 = np.array([0.25, -0.20, 0.95])  # where the operator's hand is in the headset frame
HAND_QUAT = np.array([0.0, 1.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def world() -> World:
    return shared_world("panda", "place")


@pytest.fixture(scope="module")
def limits(world: World) -> tuple[np.ndarray, np.ndarray]:
    ix = world.index
    return ix.ctrl_low[ix.arm_ctrl], ix.ctrl_high[ix.arm_ctrl]


@pytest.fixture(scope="module")
def robot_model(world: World) -> mujoco.MjModel:
    return ik_model(world.robot)


@pytest.fixture
def make_mapping(world: World, limits, robot_model):
    def make(mode: str, **overrides) -> ControlMapping:
        # Geometry is checked on raw poses; the pose filter has its own tests (test_filters.py).
        config = ControlConfig.for_mode(mode, **{"smoothing": False, **overrides})
        ik = IKSolver(world.robot, robot_model) if config.arm != "handle" else None
        low, high = limits
        m = ControlMapping(world.robot, config, low, high, ik)
        m.dt = DT
        return m

    return make


def controller_input(
    seq: int,
    pos: np.ndarray = HAND0,
    grip: float = 0.0,
    trigger: float = 0.0,
    quat: np.ndarray = HAND_QUAT,
    hand: str = "right",
) -> input_pb2.OperatorInput:
    msg = input_pb2.OperatorInput(seq=seq)
    c = getattr(msg, hand)
    c.tracked = True
    set_pose(c.pose, pos, quat)
    c.grip = grip
    c.trigger = trigger
    return msg


def sticks(seq: int, rx=0.0, ry=0.0, lx=0.0, ly=0.0, primary=False, trigger=0.0) -> input_pb2.OperatorInput:
    msg = input_pb2.OperatorInput(seq=seq)
    msg.right.thumbstick_x, msg.right.thumbstick_y = rx, ry
    msg.left.thumbstick_x, msg.left.thumbstick_y = lx, ly
    msg.right.primary = primary
    msg.right.trigger = trigger
    return msg


def hand_input(seq: int, pos: np.ndarray, quat: np.ndarray, pinch: float = 0.0, tracked: bool = True):
    msg = input_pb2.OperatorInput(seq=seq)
    msg.right_hand.tracked = tracked
    set_pose(msg.right_hand.wrist, pos, quat)
    msg.right_hand.pinch = pinch
    return msg


def run(mapping: ControlMapping, inputs) -> list[np.ndarray]:
    """Apply each input once; return the target position after each tick."""
    out = []
    for inp in inputs:
        mapping.apply(inp)
        out.append(mapping.target_pos.copy())
    return out


def rot_angle(r: np.ndarray) -> float:
    return math.acos(max(-1.0, min(1.0, (np.trace(r) - 1.0) / 2.0)))


# ---- clutch ----------------------------------------------------------------------------------------------


def test_moving_the_controller_with_grip_released_does_not_move_the_target(make_mapping) -> None:
    m = make_mapping("controller")
    start = m.target_pos.copy()
    rot0 = m.target_rot.copy()
    path = [HAND0 + np.array([0.01 * i, -0.005 * i, 0.008 * i]) for i in range(30)]
    targets = run(m, [controller_input(i + 1, p, grip=0.0) for i, p in enumerate(path)])
    for t in targets:
        np.testing.assert_allclose(t, start, atol=1e-12)
    np.testing.assert_allclose(m.target_rot, rot0, atol=1e-12)
    assert not m.clutched


def test_grip_held_moves_the_target_by_the_controller_displacement(make_mapping) -> None:
    m = make_mapping("controller")
    start = m.target_pos.copy()
    delta = np.array([0.05, 0.03, -0.04])
    inputs = [controller_input(1, HAND0, grip=1.0)] + [
        controller_input(i + 2, HAND0 + delta, grip=1.0) for i in range(40)
    ]
    targets = run(m, inputs)
    assert m.clutched
    np.testing.assert_allclose(targets[0], start, atol=1e-12)  # gripping itself does not move anything
    np.testing.assert_allclose(targets[-1], start + delta, atol=1e-9)


def test_translation_scale_multiplies_the_displacement(make_mapping) -> None:
    m = make_mapping("controller", translation_scale=0.5)
    start = m.target_pos.copy()
    delta = np.array([0.0, 0.08, 0.04])
    run(
        m,
        [controller_input(1, HAND0, grip=1.0)] + [controller_input(i + 2, HAND0 + delta, grip=1.0) for i in range(30)],
    )
    np.testing.assert_allclose(m.target_pos, start + 0.5 * delta, atol=1e-9)


def test_clutch_grip_has_hysteresis(make_mapping) -> None:
    m = make_mapping("controller")
    states = []
    for i, g in enumerate((0.5, 0.61, 0.45, 0.41, 0.39, 0.55, 0.6)):
        m.apply(controller_input(i + 1, grip=g))
        states.append(m.clutched)
    assert states == [False, True, True, True, False, False, True]


def test_regrip_continues_from_the_held_target(make_mapping) -> None:
    m = make_mapping("controller")
    start = m.target_pos.copy()
    seq = iter(range(1, 1000))
    first = np.array([0.05, 0.0, 0.0])
    run(m, [controller_input(next(seq), HAND0, grip=1.0)])
    run(m, [controller_input(next(seq), HAND0 + first, grip=1.0) for _ in range(20)])
    np.testing.assert_allclose(m.target_pos, start + first, atol=1e-9)
    # Let go, bring the hand back past where it started: the target stays.
    back = HAND0 - np.array([0.10, 0.05, 0.0])
    held = run(m, [controller_input(next(seq), back, grip=0.0) for _ in range(10)])
    for t in held:
        np.testing.assert_allclose(t, start + first, atol=1e-12)
    # Grip again there and move on: the target continues from where it was held, not from the hand.
    second = np.array([0.0, 0.04, 0.02])
    run(m, [controller_input(next(seq), back, grip=1.0)])
    np.testing.assert_allclose(m.target_pos, start + first, atol=1e-12)
    run(m, [controller_input(next(seq), back + second, grip=1.0) for _ in range(20)])
    np.testing.assert_allclose(m.target_pos, start + first + second, atol=1e-9)


@pytest.mark.parametrize(
    "direction",
    [(2.0, 0, 0), (-2.0, 0, 0), (0, 2.0, 0), (0, -2.0, 0), (0, 0, 2.0), (0, 0, -2.0), (1.5, -1.5, -1.5)],
)
def test_target_never_leaves_the_workspace_or_goes_below_the_minimum_tcp_height(
    make_mapping, world: World, direction
) -> None:
    m = make_mapping("controller")
    low = WORKSPACE_LOW + np.array([0.0, 0.0, world.robot.min_tcp_height])
    assert low[2] == pytest.approx(TABLE_TOP_Z + world.robot.min_tcp_height)
    far = HAND0 + np.asarray(direction, dtype=float)
    inputs = [controller_input(1, HAND0, grip=1.0)] + [controller_input(i + 2, far, grip=1.0) for i in range(400)]
    for t in run(m, inputs):
        assert np.all(t >= low - 1e-12), t
        assert np.all(t <= WORKSPACE_HIGH + 1e-12), t
    # It did get pushed to the boundary in every axis the hand went out of bounds.
    for axis, d in enumerate(direction):
        if d > 0:
            assert m.target_pos[axis] == pytest.approx(WORKSPACE_HIGH[axis])
        elif d < 0:
            assert m.target_pos[axis] == pytest.approx(low[axis])


def test_target_moves_at_most_max_ee_speed_per_tick_however_far_the_hand_jumps(make_mapping, world: World) -> None:
    m = make_mapping("controller")
    max_step = world.robot.max_ee_speed * DT
    jump = np.array([0.3, 0.25, -0.15])
    inputs = [controller_input(1, HAND0, grip=1.0)] + [
        controller_input(i + 2, HAND0 + jump, grip=1.0) for i in range(120)
    ]
    prev = m.target_pos.copy()
    start = prev.copy()
    steps = []
    for t in run(m, inputs):
        steps.append(float(np.linalg.norm(t - prev)))
        prev = t
    assert max(steps) <= max_step + 1e-12
    assert steps[1] == pytest.approx(max_step)  # moving as fast as allowed, not frozen
    np.testing.assert_allclose(m.target_pos, start + jump, atol=1e-9)  # and it gets there in the end


# ---- handle ----------------------------------------------------------------------------------------------

HANDLE_CASES = [
    # (stick inputs, the arm joint that moves (0-based))
    ({"rx": 1.0}, 0),
    ({"ry": 1.0}, 1),
    ({"lx": 1.0}, 2),
    ({"ly": 1.0}, 3),
    ({"rx": 1.0, "primary": True}, 4),
    ({"ry": 1.0, "primary": True}, 5),
    ({"lx": 1.0, "primary": True}, 6),
]


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize(("stick", "joint"), HANDLE_CASES)
def test_handle_thumbsticks_drive_their_joint_in_the_stick_direction(make_mapping, world, stick, joint, sign) -> None:
    m = make_mapping("handle")
    assert m.ik is None
    q0 = np.asarray(world.robot.home, dtype=float)
    n = 10
    signed = {k: (v * sign if isinstance(v, float) else v) for k, v in stick.items()}
    for i in range(n):
        cmd = m.apply(sticks(i + 1, **signed))
    dq = cmd.arm_q - q0
    expected = np.zeros(7)
    expected[joint] = sign * n * HANDLE_SPEED * DT
    if q0[joint] + expected[joint] > m.joint_high[joint]:  # joint 4 starts 2.45 rad below its upper limit of 0
        expected[joint] = m.joint_high[joint] - q0[joint]
    np.testing.assert_allclose(dq, expected, atol=1e-12)


@pytest.mark.parametrize(("stick", "joint"), HANDLE_CASES)
def test_handle_joint_commands_stay_within_limits_and_leave_them_at_once(make_mapping, limits, stick, joint) -> None:
    low, high = limits
    for sign, bound in ((1.0, high), (-1.0, low)):
        m = make_mapping("handle")
        signed = {k: (v * sign if isinstance(v, float) else v) for k, v in stick.items()}
        seq = 0
        for _ in range(800):  # 6.4 rad of stick travel: more than any joint's range
            seq += 1
            cmd = m.apply(sticks(seq, **signed))
            assert np.all(cmd.arm_q >= low) and np.all(cmd.arm_q <= high)
        assert cmd.arm_q[joint] == pytest.approx(bound[joint])
        # No wind-up beyond the limit: the opposite stick moves away from it on the very next tick.
        back = {k: (-v if isinstance(v, float) else v) for k, v in signed.items()}
        cmd = m.apply(sticks(seq + 1, **back))
        assert abs(cmd.arm_q[joint] - bound[joint]) == pytest.approx(HANDLE_SPEED * DT)


def test_handle_trigger_closes_the_gripper_proportionally(make_mapping) -> None:
    m = make_mapping("handle")
    assert m.apply(sticks(1, trigger=0.0)).gripper_open == pytest.approx(1.0)
    assert m.apply(sticks(2, trigger=0.25)).gripper_open == pytest.approx(0.75)
    assert m.apply(sticks(3, trigger=1.0)).gripper_open == pytest.approx(0.0)


# ---- hybrid ----------------------------------------------------------------------------------------------


def test_hybrid_button_toggles_the_gripper_on_the_rising_edge_only(make_mapping) -> None:
    m = make_mapping("hybrid")
    assert m.config.gripper == "button_toggle"
    presses = [False, True, True, True, False, False, True, False, True, True]
    expected = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0]
    got = []
    for i, p in enumerate(presses):
        msg = controller_input(i + 1)
        msg.right.primary = p
        got.append(m.apply(msg).gripper_open)
    assert got == expected


def test_hybrid_other_hands_thumbstick_turns_the_tool_about_its_axis(make_mapping) -> None:
    m = make_mapping("hybrid")
    pos0, rot0 = m.target_pos.copy(), m.target_rot.copy()
    n = 20
    for i in range(n):
        msg = controller_input(i + 1)  # right hand drives the arm, grip released: the arm target holds
        msg.left.thumbstick_x = 1.0
        m.apply(msg)
    rel = rot0.T @ m.target_rot  # in the tool frame
    angle = n * HANDLE_SPEED * DT
    assert rot_angle(rel) == pytest.approx(angle, abs=1e-9)
    np.testing.assert_allclose(rel[:, 2], [0.0, 0.0, 1.0], atol=1e-9)  # about the tool's own z axis
    np.testing.assert_allclose(m.target_rot[:, 2], rot0[:, 2], atol=1e-9)  # the tool axis keeps its direction
    np.testing.assert_allclose(m.target_pos, pos0, atol=1e-12)
    # The IK follows: after settling, the real tcp has turned by the same angle about the same axis.
    for i in range(60):
        m.apply(controller_input(n + i + 1))
    pos, rot = m.ik.ee_pose(m.q_cmd)
    assert rot_angle(rot0.T @ rot) == pytest.approx(angle, abs=0.01)
    assert float(np.dot(rot[:, 2], rot0[:, 2])) > math.cos(0.01)
    assert np.linalg.norm(pos - pos0) < 0.005


def test_hybrid_driving_hands_own_thumbstick_does_not_turn_the_tool(make_mapping) -> None:
    m = make_mapping("hybrid")
    rot0 = m.target_rot.copy()
    for i in range(20):
        msg = controller_input(i + 1)
        msg.right.thumbstick_x = 1.0
        m.apply(msg)
    np.testing.assert_allclose(m.target_rot, rot0, atol=1e-12)


def test_hybrid_with_left_hand_driving_takes_the_right_thumbstick_for_the_wrist(make_mapping) -> None:
    m = make_mapping("hybrid", hand="left")
    rot0 = m.target_rot.copy()
    for i in range(10):
        msg = controller_input(i + 1, hand="left")
        msg.right.thumbstick_x = -1.0
        m.apply(msg)
    assert rot_angle(rot0.T @ m.target_rot) == pytest.approx(10 * HANDLE_SPEED * DT, abs=1e-9)


# ---- posture ---------------------------------------------------------------------------------------------


def test_posture_first_tracked_wrist_frame_maps_onto_the_current_tcp(make_mapping) -> None:
    m = make_mapping("posture")
    tcp0, rot0 = m.ik.ee_pose(m.q_cmd)
    q0 = m.q_cmd.copy()
    # Untracked frames first: nothing happens, nothing is calibrated.
    for i in range(3):
        m.apply(hand_input(i + 1, np.array([9.0, 9.0, 9.0]), np.array([1.0, 0.0, 0.0, 0.0]), tracked=False))
    np.testing.assert_allclose(m.target_pos, tcp0, atol=1e-12)
    wrist = np.array([0.1, 0.35, 1.2])
    wquat = np.array([0.5, 0.5, -0.5, 0.5])
    cmd = m.apply(hand_input(4, wrist, wquat))
    np.testing.assert_allclose(m.target_pos, tcp0, atol=1e-9)
    np.testing.assert_allclose(m.target_rot, rot0, atol=1e-9)
    assert np.abs(cmd.arm_q - q0).max() < 1e-3  # no jump of the arm
    # From then on the target follows the wrist's displacement and rotation.
    d = np.array([0.03, -0.02, 0.04])
    for i in range(20):
        m.apply(hand_input(5 + i, wrist + d, wquat))
    np.testing.assert_allclose(m.target_pos, tcp0 + d, atol=1e-9)
    np.testing.assert_allclose(m.target_rot, rot0, atol=1e-9)


def test_posture_holds_the_arm_while_the_hand_is_not_tracked(make_mapping) -> None:
    m = make_mapping("posture")
    wquat = np.array([1.0, 0.0, 0.0, 0.0])
    m.apply(hand_input(1, HAND0, wquat))
    run(m, [hand_input(2 + i, HAND0 + np.array([0.0, 0.0, 0.05]), wquat) for i in range(20)])
    held = m.target_pos.copy()
    lost = run(m, [hand_input(30 + i, HAND0 + np.array([0.2, 0.2, -0.3]), wquat, tracked=False) for i in range(10)])
    for t in lost:
        np.testing.assert_allclose(t, held, atol=1e-12)


def test_posture_pinch_closes_above_0_7_and_stays_closed_down_to_0_35(make_mapping) -> None:
    m = make_mapping("posture")
    wquat = np.array([1.0, 0.0, 0.0, 0.0])
    pinches = [0.0, 0.5, 0.69, 0.71, 0.6, 0.4, 0.36, 0.34, 0.5, 0.69, 0.9]
    expected = [1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0]
    got = [m.apply(hand_input(i + 1, HAND0, wquat, pinch=p)).gripper_open for i, p in enumerate(pinches)]
    assert got == expected
    # Losing hand tracking does not drop what the gripper holds.
    assert m.apply(hand_input(100, HAND0, wquat, pinch=0.0, tracked=False)).gripper_open == 0.0


# ---- configuration ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"arm": "telekinesis"}, "arm"),
        ({"wrist": "elbow"}, "wrist"),
        ({"gripper": "magnet"}, "gripper"),
        ({"hand": "middle"}, "hand"),
        ({"arm": "handle", "wrist": "ik"}, "wrist"),
        ({"arm": "handle", "wrist": "thumbstick"}, "wrist"),
        ({"arm": "ik_controller", "wrist": "joint"}, "handle"),
        ({"arm": "ik_wrist", "wrist": "joint"}, "handle"),
    ],
)
def test_invalid_control_config_raises_configuration_error_naming_the_field(kwargs, field) -> None:
    with pytest.raises(ConfigurationError, match=field):
        ControlConfig(**kwargs)


def test_unknown_mode_and_invalid_override_raise_configuration_error() -> None:
    with pytest.raises(ConfigurationError, match="mode"):
        ControlConfig.for_mode("telepathy")
    with pytest.raises(ConfigurationError, match="wrist"):
        ControlConfig.for_mode("handle", wrist="ik")
    assert ControlConfig.for_mode("hybrid", hand="left").hand == "left"
    assert ControlConfig.for_mode("hybrid", hand="left").gripper == "button_toggle"


@pytest.mark.parametrize("scale", [0.0, -1.0, math.nan, math.inf])
def test_invalid_translation_scale_raises_configuration_error(scale: float) -> None:
    with pytest.raises(ConfigurationError, match="translation_scale"):
        ControlConfig(translation_scale=scale)


# ---- IK --------------------------------------------------------------------------------------------------


@pytest.fixture
def ik(world: World, robot_model) -> IKSolver:
    return IKSolver(world.robot, robot_model)


def _converge(ik: IKSolver, q: np.ndarray, pos: np.ndarray, rot: np.ndarray, steps: int) -> np.ndarray:
    for _ in range(steps):
        q = ik.solve(q, pos, rot, DT)
    return q


@pytest.mark.parametrize(
    "target",
    [(0.5, -0.15, 0.05), (0.4, 0.2, 0.15), (0.6, 0.0, 0.3), (0.3, -0.3, 0.1), (0.7, 0.25, 0.08), (0.55, 0.12, 0.3)],
)
def test_ik_drives_the_tcp_to_reachable_targets_within_5_mm(ik: IKSolver, world: World, target) -> None:
    q0 = np.asarray(world.robot.home, dtype=float)
    _, rot = ik.ee_pose(q0)
    q = _converge(ik, q0, np.asarray(target), rot, 300)
    pos, got_rot = ik.ee_pose(q)
    assert np.linalg.norm(pos - np.asarray(target)) < 0.005
    assert rot_angle(rot.T @ got_rot) < 0.05
    assert ik.infeasible == 0


def _finger_geoms(model: mujoco.MjModel, desc) -> list[int]:
    return [
        g
        for g in range(model.ngeom)
        if model.body(model.geom_bodyid[g]).name in desc.finger_bodies and model.geom_contype[g]
    ]


def _lowest_point(model: mujoco.MjModel, data: mujoco.MjData, geoms: list[int]) -> float:
    """Lowest world z over the finger collision geoms (capsules and boxes)."""
    low = math.inf
    for g in geoms:
        r = data.geom_xmat[g].reshape(3, 3)
        c, s = data.geom_xpos[g], model.geom_size[g]
        t = model.geom_type[g]
        if t == mujoco.mjtGeom.mjGEOM_CAPSULE:
            z = c[2] - abs(r[2, 2]) * s[1] - s[0]
        elif t == mujoco.mjtGeom.mjGEOM_BOX:
            z = c[2] - float(np.abs(r[2, :]) @ s)
        elif t == mujoco.mjtGeom.mjGEOM_SPHERE:
            z = c[2] - s[0]
        else:
            raise AssertionError(f"unexpected finger geom type {t}")
        low = min(low, z)
    return low


@pytest.mark.parametrize("xy", [(0.5, 0.0), (0.45, -0.15), (0.55, -0.1), (0.6, 0.15), (0.35, 0.1)])
def test_ik_keeps_the_fingers_out_of_the_table_for_a_target_below_it(ik: IKSolver, world: World, xy) -> None:
    model = ik.model
    fingers = _finger_geoms(model, world.robot)
    assert len(fingers) >= 2
    table = model.geom(TABLE_GEOM).id
    q = np.asarray(world.robot.home, dtype=float)
    _, rot = ik.ee_pose(q)
    target = np.array([xy[0], xy[1], TABLE_TOP_Z - 0.05])
    lowest = math.inf
    nearest = math.inf
    for _ in range(500):
        q = ik.solve(q, target, rot, DT)
        ik.ee_pose(q)  # forward kinematics of the commanded posture into ik.configuration.data
        data = ik.configuration.data
        lowest = min(lowest, _lowest_point(model, data, fingers))
        nearest = min(nearest, *(mujoco.mj_geomDistance(model, data, g, table, 0.1, None) for g in fingers))
    assert lowest > TABLE_TOP_Z - 0.001
    assert nearest > -0.001


@pytest.mark.parametrize("target", [(1.6, 0.0, 0.3), (0.0, 0.0, 1.5), (-0.5, -0.5, 0.2), (0.3, 0.9, 0.05)])
def test_ik_joint_commands_respect_joint_ranges_and_speeds(ik: IKSolver, world: World, target) -> None:
    model = ik.model
    desc = world.robot
    jids = [model.joint(n).id for n in desc.arm_joints]
    lo, hi = model.jnt_range[jids, 0], model.jnt_range[jids, 1]
    vmax = np.asarray(desc.max_joint_speed)
    q = np.asarray(desc.home, dtype=float)
    _, rot = ik.ee_pose(q)
    for _ in range(600):  # an unreachable target pulls the arm into its limits
        q_next = ik.solve(q, np.asarray(target), rot, DT)
        assert np.all(q_next >= lo - 1e-9) and np.all(q_next <= hi + 1e-9)
        assert np.all(np.abs(q_next - q) <= vmax * DT + 1e-9)
        q = q_next
    assert np.all(np.isfinite(q))


@pytest.mark.parametrize("tilt_deg", [0.0, 30.0])
def test_mapping_keeps_the_fingers_above_the_table_when_the_hand_pushes_through_it(
    make_mapping, world: World, tilt_deg: float
) -> None:
    """In a session the IK target is clamped to min_tcp_height, so pushing the hand 1 m down, even with the tool
    tilted, leaves the fingers clear of the table."""
    m = make_mapping("controller")
    model = m.ik.model
    fingers = _finger_geoms(model, world.robot)
    table = model.geom(TABLE_GEOM).id
    tilt = quat_to_mat(HAND_QUAT)
    tilted = mat_to_quat(axis_angle_mat(np.array([0.0, 1.0, 0.0]), math.radians(tilt_deg)) @ tilt)
    m.apply(controller_input(1, HAND0, grip=1.0))
    nearest = math.inf
    for i in range(400):
        m.apply(controller_input(i + 2, HAND0 + np.array([0.05, 0.0, -1.0]), grip=1.0, quat=tilted))
        m.ik.ee_pose(m.q_cmd)
        data = m.ik.configuration.data
        nearest = min(nearest, *(mujoco.mj_geomDistance(model, data, g, table, 0.1, None) for g in fingers))
    assert m.target_pos[2] == pytest.approx(TABLE_TOP_Z + world.robot.min_tcp_height)
    assert nearest > 0.0


def test_actuate_writes_the_command_into_the_actuators_controls(world: World, make_mapping) -> None:
    """`actuate` (one compiled call) is `command` written into MjData.ctrl: the arm joints clipped to their
    limits (a NaN passed on, for the physics' checks to stop), the gripper's opening as its setpoint between
    closed and open, clipped to each gripper actuator's range; the other controls untouched."""
    ix, desc = world.index, world.robot
    arm, grip = np.asarray(ix.arm_ctrl, dtype=np.int64), np.asarray(ix.gripper_ctrl, dtype=np.int64)
    low, high = ix.ctrl_low[grip].astype(float), ix.ctrl_high[grip].astype(float)
    actuators = Actuators(arm, grip, low, high)
    m = make_mapping("handle")
    rng = np.random.default_rng(4)
    for gripper in (0.0, 0.3, 1.0, 1.7, -0.5):
        q = rng.uniform(m.joint_low - 0.5, m.joint_high + 0.5)
        q[2] = math.nan if gripper == 0.3 else q[2]
        m.gripper = gripper
        expected = m.command(q).arm_q
        ctrl = np.full(world.model.nu, 7.0)
        m.actuate(q, ctrl, actuators)
        assert np.array_equal(m.q_cmd, expected, equal_nan=True)
        assert np.array_equal(ctrl[arm], expected, equal_nan=True)
        setpoint = desc.gripper_closed + gripper * (desc.gripper_open - desc.gripper_closed)
        assert np.array_equal(ctrl[grip], np.clip(setpoint, low, high))
        others = np.setdiff1d(np.arange(world.model.nu), np.concatenate([arm, grip]))
        assert (ctrl[others] == 7.0).all()
    with pytest.raises(ValueError, match="one per joint"):
        m.actuate(q, ctrl, Actuators(arm[:-1], grip, low, high))
