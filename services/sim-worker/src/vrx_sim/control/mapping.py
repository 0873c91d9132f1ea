"""The controller module: operator input -> actuator commands, combined per robot component.

Components are the arm (the IK chain), the wrist (last arm joint) and the gripper. Each has a small set of
mappings, chosen by configuration; the paper's modes are presets of this table:

| mode       | arm                                   | wrist                 | gripper          |
|------------|---------------------------------------|-----------------------|------------------|
| controller | IK to the controller pose, clutch     | IK                    | trigger          |
| posture    | IK to the tracked wrist pose          | IK                    | finger pinch     |
| handle     | thumbsticks -> joint velocities       | (a handle joint)      | trigger          |
| hybrid     | any of the above, e.g. IK arm, the other thumbstick for the wrist, A/X toggles the gripper |
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from vrx.v1 import common_pb2, input_pb2
from vrx_sim.control import kernels
from vrx_sim.control.geometry import axis_angle_mat
from vrx_sim.control.ik import IKProblem, IKSolver, solve_many
from vrx_sim.errors import ConfigurationError
from vrx_sim.robots.description import RobotDescription
from vrx_sim.scene import TABLE_TOP_Z

ARM_MAPPINGS = ("ik_controller", "ik_wrist", "handle")
WRIST_MAPPINGS = ("ik", "thumbstick", "joint")
GRIPPER_MAPPINGS = ("trigger", "button_toggle", "pinch")

CLUTCH_ON, CLUTCH_OFF = 0.6, 0.4  # grip hysteresis
PINCH_CLOSE, PINCH_OPEN = 0.7, 0.35  # pinch hysteresis: tracking noise must not chatter the gripper
HANDLE_SPEED = 0.8  # rad/s at full thumbstick deflection
WORKSPACE_LOW = np.array([0.15, -0.55, TABLE_TOP_Z])
WORKSPACE_HIGH = np.array([0.85, 0.55, 0.70])


@dataclass(frozen=True)
class ControlConfig:
    arm: str = "ik_controller"
    wrist: str = "ik"
    gripper: str = "trigger"
    hand: str = "right"  # which controller / hand drives the arm
    translation_scale: float = 1.0
    smoothing: bool = True  # One Euro filter on tracked positions (tremor and tracker jitter off the arm)

    def __post_init__(self) -> None:
        for value, allowed, what in (
            (self.arm, ARM_MAPPINGS, "arm"),
            (self.wrist, WRIST_MAPPINGS, "wrist"),
            (self.gripper, GRIPPER_MAPPINGS, "gripper"),
        ):
            if value not in allowed:
                raise ConfigurationError(f"{what} mapping {value!r} unknown; choose one of {', '.join(allowed)}")
        if not (math.isfinite(self.translation_scale) and self.translation_scale > 0):
            raise ConfigurationError(
                f"translation_scale must be a positive finite number, not {self.translation_scale}"
            )
        if self.hand not in ("left", "right"):
            raise ConfigurationError(f"hand must be 'left' or 'right', not {self.hand!r}")
        if (self.arm == "handle") != (self.wrist == "joint"):
            raise ConfigurationError("a handle arm drives the wrist as a joint: use arm 'handle' with wrist 'joint'")

    @classmethod
    def for_mode(cls, mode: str, **overrides: str | float | bool) -> ControlConfig:
        presets = {
            "controller": cls(),
            "posture": cls(arm="ik_wrist", gripper="pinch"),
            "handle": cls(arm="handle", wrist="joint", gripper="trigger"),
            "hybrid": cls(arm="ik_controller", wrist="thumbstick", gripper="button_toggle"),
        }
        if mode not in presets:
            raise ConfigurationError(f"unknown control mode {mode!r}; choose one of {', '.join(presets)}")
        base = presets[mode]
        return cls(**{**base.__dict__, **overrides}) if overrides else base


class Command(NamedTuple):
    """What the mapping decided this tick: arm joint targets and a gripper opening in [0 closed, 1 open]."""

    arm_q: np.ndarray
    gripper_open: float


class Actuators(NamedTuple):
    """Where a command goes in MjData.ctrl: the arm's actuators (one per arm joint, in order) and the gripper's,
    with their control ranges."""

    arm: np.ndarray  # int64
    gripper: np.ndarray  # int64
    gripper_low: np.ndarray
    gripper_high: np.ndarray

    def packed(
        self, joint_low: np.ndarray, joint_high: np.ndarray, closed: float, opened: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """The two arrays `kernels.actuate` takes: where (arm then gripper actuators) and limits (the arm joints'
        lower and upper limits, the gripper's closed and open setpoints, its actuators' lower and upper limits)."""
        if not (len(self.arm) == len(joint_low) == len(joint_high)):
            raise ValueError(f"{len(self.arm)} arm actuators for {len(joint_low)} arm joint limits: one per joint")
        where = np.concatenate([self.arm, self.gripper]).astype(np.int64)
        limits = [joint_low, joint_high, np.array([closed, opened]), self.gripper_low, self.gripper_high]
        return where, np.concatenate(limits).astype(np.float64)


class ControlMapping:
    """Stateful per-session mapping (clutch anchors, toggles, calibration)."""

    def __init__(
        self,
        desc: RobotDescription,
        config: ControlConfig,
        joint_low: np.ndarray,
        joint_high: np.ndarray,
        ik: IKSolver | None = None,
    ) -> None:
        self.desc = desc
        self.joint_low, self.joint_high = joint_low, joint_high
        # The box the target stays in (low corner, high corner): the tcp no lower than the robot allows.
        self._box = np.concatenate([WORKSPACE_LOW + np.array([0.0, 0.0, desc.min_tcp_height]), WORKSPACE_HIGH])
        self.config = config
        self.ik = ik if ik is not None else (IKSolver(desc) if config.arm != "handle" else None)
        self.dt = 0.01
        self._driven: Actuators | None = None  # the actuators `actuate` writes to, and their packed arrays
        self._packed: tuple[np.ndarray, np.ndarray] = (np.zeros(0, dtype=np.int64), np.zeros(0))
        self.reset(np.asarray(desc.home, dtype=float))

    def reset(self, q_arm: np.ndarray) -> None:
        self.q_cmd = q_arm.copy()
        self.gripper = 1.0
        self._toggle_prev = False
        self._clutched = False
        self._pinched = False
        # The arm follows a tracked pose (the controller while gripped, the wrist once calibrated) through
        # kernels.follow_pose: its raw pose, its filters' state and filtered pose, the anchor (the pose and the
        # target where the following began), the workspace box, speed limit and translation scale.
        self._anchored = False
        # All in one array (`kernels.FOLLOW_*`), the raw pose a view of it.
        self._tracking = np.zeros(kernels.FOLLOW_SIZE)
        self._raw = self._tracking[kernels.FOLLOW_RAW : kernels.FOLLOW_RAW + 7]
        self._raw[3] = 1.0
        scale = self.config.translation_scale if self.config.arm == "ik_controller" else 1.0
        workspace = np.concatenate([self._box, [self.desc.max_ee_speed * self.dt, scale]])
        self._tracking[kernels.FOLLOW_WORKSPACE : kernels.FOLLOW_WORKSPACE + 8] = workspace
        self._filtered_seq = self._frame_seq = -1
        self._frame_t = 0.0
        if self.ik is not None:
            self.target_pos, self.target_rot = self.ik.ee_pose(q_arm)

    @property
    def clutched(self) -> bool:
        return self._clutched

    # ---- arm ---------------------------------------------------------------------------------------------
    def _arm_target_controller(self, c: input_pb2.Controller) -> None:
        was = self._clutched
        self._clutched = c.grip >= CLUTCH_ON or (was and c.grip > CLUTCH_OFF)
        if not (c.tracked and self._clutched):
            self._anchored = False
            return
        # At each grip the controller's pose and the target are anchored: the target then moves and turns
        # with the controller (its turn since the anchor, R R0^T, applied to the anchored target).
        self._follow(c.pose, anchor=not (self._anchored and was))

    def _arm_target_wrist(self, h: input_pb2.Hand) -> None:
        if not h.tracked:
            return  # tracking lost: the arm holds still, as the paper's posture mode does
        self._follow(h.wrist, anchor=not self._anchored)  # the first tracked frame maps onto the target

    def _follow(self, pose: common_pb2.Pose, anchor: bool) -> None:
        """The target follows the pose from the anchor (taken here if asked), clamped to the workspace and to
        the end-effector speed limit (no jumps however fast the hand moves). The pose is filtered once per input
        frame (the same input is applied on every tick until the next one arrives)."""
        mode = kernels.ANCHOR if anchor else 0
        if self._frame_seq != self._filtered_seq:
            raw, p, o = self._raw, pose.position, pose.orientation
            raw[0], raw[1], raw[2], raw[3], raw[4], raw[5], raw[6] = p.x, p.y, p.z, o.w, o.x, o.y, o.z
            self._filtered_seq = self._frame_seq
            mode |= kernels.FILTER if self.config.smoothing else 0
        mode |= kernels.SMOOTH if self.config.smoothing else 0
        pos, rot = np.empty(3), np.empty((3, 3))
        kernels.follow_pose(self._tracking, self._frame_t, mode, self.target_pos, self.target_rot, pos, rot)
        self._anchored = True
        self.target_pos, self.target_rot = pos, rot

    def _arm_handle(self, inp: input_pb2.OperatorInput) -> None:
        """Gamepad-like: right stick -> joints 1-2, left stick -> joints 3-4; A/X held: joints 5-7."""
        r, left = inp.right, inp.left
        if r.primary:
            rates = (0.0, 0.0, 0.0, 0.0, r.thumbstick_x, r.thumbstick_y, left.thumbstick_x)
        else:
            rates = (r.thumbstick_x, r.thumbstick_y, left.thumbstick_x, left.thumbstick_y, 0.0, 0.0, 0.0)
        n = len(self.q_cmd)
        self.q_cmd = self.q_cmd + np.asarray(rates[:n] + (0.0,) * (n - len(rates))) * HANDLE_SPEED * self.dt

    # ---- gripper -----------------------------------------------------------------------------------------
    def _gripper(self, inp: input_pb2.OperatorInput) -> None:
        c = getattr(inp, self.config.hand)
        mode = self.config.gripper
        if mode == "trigger":
            self.gripper = 1.0 - float(c.trigger)
        elif mode == "button_toggle":
            if c.primary and not self._toggle_prev:
                self.gripper = 0.0 if self.gripper > 0.5 else 1.0
            self._toggle_prev = c.primary
        else:
            h = getattr(inp, f"{self.config.hand}_hand")
            if h.tracked:
                self._pinched = h.pinch >= PINCH_CLOSE or (self._pinched and h.pinch > PINCH_OPEN)
                self.gripper = 0.0 if self._pinched else 1.0

    # ---- per tick ----------------------------------------------------------------------------------------
    def apply(self, inp: input_pb2.OperatorInput | None) -> Command:
        """Map the newest input (None: nothing received yet) onto this tick's commands."""
        problem = self.plan(inp)
        return self.command(solve_many([problem])[0] if problem is not None else None)

    def plan(self, inp: input_pb2.OperatorInput | None) -> IKProblem | None:
        """The first half of `apply`: take the input into the targets and the gripper; the IK step to solve, if
        the arm is IK's. Solve it (alone or with other sessions' steps, `solve_many`) and pass it to `command`."""
        if inp is not None:
            cfg = self.config
            self._frame_seq, self._frame_t = inp.seq, inp.stamp_ns * 1e-9
            if cfg.arm == "ik_controller":
                self._arm_target_controller(getattr(inp, cfg.hand))
            elif cfg.arm == "ik_wrist":
                self._arm_target_wrist(getattr(inp, f"{cfg.hand}_hand"))
            else:
                self._arm_handle(inp)
            self._gripper(inp)
        if inp is not None and self.config.wrist == "thumbstick" and self.ik is not None:
            # The other hand's stick turns the target about the tool axis; IK keeps the rest of the pose.
            other = inp.left if self.config.hand == "right" else inp.right
            twist = other.thumbstick_x * HANDLE_SPEED * self.dt
            self.target_rot = self.target_rot @ axis_angle_mat(np.array([0.0, 0.0, 1.0]), -twist)
        if self.ik is None:
            return None
        # Linearise around the commanded posture: smooth targets for position-controlled joints.
        return (self.ik, self.q_cmd, self.target_pos, self.target_rot, self.dt)

    def command(self, q_arm: np.ndarray | None) -> Command:
        """The second half of `apply`: the solved arm joints (None where IK has no part) into the command."""
        q = self.q_cmd if q_arm is None else q_arm
        # A new array each tick, never changed in place: the command can hold it as it is.
        self.q_cmd = np.empty(q.shape[0])
        kernels.clip(q, self.joint_low, self.joint_high, self.q_cmd)  # np.minimum and np.maximum: 2x the time
        return Command(self.q_cmd, self.gripper)

    def actuate(self, q_arm: np.ndarray | None, ctrl: np.ndarray, actuators: Actuators) -> None:
        """`command`, written into the actuators' controls (the gripper's opening as its setpoint, clipped to
        the actuators' ranges) in one compiled call: what a session does every tick."""
        if actuators is not self._driven:  # a session drives one set of actuators: packed once
            desc = self.desc
            self._packed = actuators.packed(self.joint_low, self.joint_high, desc.gripper_closed, desc.gripper_open)
            self._driven = actuators
        q = self.q_cmd if q_arm is None else q_arm
        self.q_cmd = q_cmd = np.empty(q.shape[0])  # a new array each tick, as `command` makes
        where, limits = self._packed
        kernels.actuate(q, q_cmd, self.gripper, ctrl, where, limits)
