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


_SIDES = (("left", "left_hand"), ("right", "right_hand"))
_sqrt = math.sqrt


def _pose_ok(pose: common_pb2.Pose) -> bool:
    """`_check_pose` as one expression: the same conditions (a NaN fails every comparison), no names."""
    p, q = pose.position, pose.orientation
    w, x, y, z = q.w, q.x, q.y, q.z
    return (
        -MAX_POSITION_M <= p.x <= MAX_POSITION_M
        and -MAX_POSITION_M <= p.y <= MAX_POSITION_M
        and -MAX_POSITION_M <= p.z <= MAX_POSITION_M
        and -QUAT_NORM_TOLERANCE <= _sqrt(w * w + x * x + y * y + z * z) - 1.0 <= QUAT_NORM_TOLERANCE
    )


def _usable(msg: input_pb2.OperatorInput) -> bool:
    """Whether every value of msg can be used: `validate`'s checks without naming the field, at a third of
    their cost (it runs for every input of every session)."""
    if msg.HasField("head") and not _pose_ok(msg.head):
        return False
    for side, hand in _SIDES:
        if msg.HasField(side):
            c = getattr(msg, side)
            if not (
                (not c.tracked or _pose_ok(c.pose))
                and 0.0 <= c.trigger <= 1.0
                and 0.0 <= c.grip <= 1.0
                and -1.0 <= c.thumbstick_x <= 1.0
                and -1.0 <= c.thumbstick_y <= 1.0
            ):
                return False
        if msg.HasField(hand):
            h = getattr(msg, hand)
            if not (0.0 <= h.pinch <= 1.0):
                return False
            if h.tracked and not (_pose_ok(h.wrist) and all(_pose_ok(j) for j in h.joints)):
                return False
    return True


def validate(msg: input_pb2.OperatorInput) -> None:
    """Raise InputRejected naming the first field whose value cannot be used."""
    if not _usable(msg):
        _first_fault(msg)


def _first_fault(msg: input_pb2.OperatorInput) -> None:
    """Raise InputRejected naming the first field whose value cannot be used (`_usable` says whether any)."""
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
    latest_wire: bytes | None = None  # the latest input's bytes as they arrived (None: it came as a message)
    accepted: int = 0
    rejected: Counter[str] = field(default_factory=Counter)

    def offer(self, msg: input_pb2.OperatorInput, wire: bytes | None = None) -> bool:
        """Take msg if it is newer than the last one and valid. Returns whether it was taken. `wire`: the bytes
        msg was parsed from, if it came over the wire (the recorder keeps them instead of serialising msg)."""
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
        self.latest_wire = wire
        self.accepted += 1
        return True

    def reset(self) -> None:
        """Forget the operator's stream (new episode); counters of refusals stay."""
        self.latest = self.latest_wire = None
