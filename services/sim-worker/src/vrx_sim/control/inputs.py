"""Admission of operator inputs: order, freshness and value checks before anything reaches the physics.

The gate keeps the newest valid input; late, duplicated or out-of-order ones are dropped and counted, and
non-finite or out-of-range values are refused with the reason, so one bad client cannot disturb a session.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

from vrx.v1 import common_pb2, input_pb2
from vrx_sim.errors import InputRejected

MAX_POSITION_M = 5.0  # no tracked pose is further than this from the world origin
QUAT_NORM_TOLERANCE = 0.05


def _check_pose(pose: common_pb2.Pose, where: str, seq: int) -> None:
    p, q = pose.position, pose.orientation
    values = (p.x, p.y, p.z, q.w, q.x, q.y, q.z)
    if not all(math.isfinite(v) for v in values):
        raise InputRejected(f"{where}: non-finite pose value", seq)
    if max(abs(p.x), abs(p.y), abs(p.z)) > MAX_POSITION_M:
        raise InputRejected(f"{where}: position beyond {MAX_POSITION_M} m", seq)
    norm = math.sqrt(q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z)
    if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
        raise InputRejected(f"{where}: orientation is not a unit quaternion (norm {norm:.3f})", seq)


def _check_range(value: float, low: float, high: float, where: str, seq: int) -> None:
    if not math.isfinite(value):
        raise InputRejected(f"{where}: non-finite value", seq)
    if not low <= value <= high:
        raise InputRejected(f"{where}: {value:.3f} outside [{low}, {high}]", seq)


def validate(msg: input_pb2.OperatorInput) -> None:
    """Raise InputRejected naming the first field whose value cannot be used."""
    seq = msg.seq
    if msg.HasField("head"):
        _check_pose(msg.head, "head", seq)
    for side in ("left", "right"):
        if msg.HasField(side):
            c: input_pb2.Controller = getattr(msg, side)
            if c.tracked:
                _check_pose(c.pose, f"{side}.pose", seq)
            _check_range(c.trigger, 0.0, 1.0, f"{side}.trigger", seq)
            _check_range(c.grip, 0.0, 1.0, f"{side}.grip", seq)
            _check_range(c.thumbstick_x, -1.0, 1.0, f"{side}.thumbstick_x", seq)
            _check_range(c.thumbstick_y, -1.0, 1.0, f"{side}.thumbstick_y", seq)
        hand_field = f"{side}_hand"
        if msg.HasField(hand_field):
            h: input_pb2.Hand = getattr(msg, hand_field)
            if h.tracked:
                _check_pose(h.wrist, f"{hand_field}.wrist", seq)
                for i, joint in enumerate(h.joints):
                    _check_pose(joint, f"{hand_field}.joints[{i}]", seq)
            _check_range(h.pinch, 0.0, 1.0, f"{hand_field}.pinch", seq)


@dataclass
class InputGate:
    """Newest-valid-input register of one session, with counters of what it refused and why."""

    last_seq: int = 0
    latest: input_pb2.OperatorInput | None = None
    accepted: int = 0
    rejected: Counter[str] = field(default_factory=Counter)

    def offer(self, msg: input_pb2.OperatorInput) -> bool:
        """Take msg if it is newer than the last one and valid. Returns whether it was taken."""
        if msg.seq <= self.last_seq:
            self.rejected["stale" if msg.seq < self.last_seq else "duplicate"] += 1
            return False
        try:
            validate(msg)
        except InputRejected as exc:
            self.rejected[exc.reason.split(":")[0]] += 1
            raise
        self.last_seq = msg.seq
        self.latest = msg
        self.accepted += 1
        return True

    def reset(self) -> None:
        """Forget the operator's stream (new episode); counters of refusals stay."""
        self.latest = None
