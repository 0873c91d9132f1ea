"""The input gate: order (newest wins, stale and duplicate dropped), value checks, and what a session does with
refused inputs. Real protobuf messages, a real MuJoCo session and a real trajectory file; no mocks."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vrx.v1 import episode_pb2, input_pb2
from vrx_sim.control.inputs import MAX_POSITION_M, InputGate, _first_fault, _usable, validate
from vrx_sim.errors import InputRejected
from vrx_sim.recording import read_trajectory
from vrx_sim.session import SimSession
from vrx_sim.world import shared_world

NAN, INF = math.nan, math.inf


def make_input(seq: int, trigger: float = 0.0, grip: float = 0.0) -> input_pb2.OperatorInput:
    """A fully valid input: head, both controllers and both hands tracked (hands with a few joints)."""
    msg = input_pb2.OperatorInput(seq=seq, stamp_ns=1_000_000 * seq)
    msg.head.position.z = 1.6
    msg.head.orientation.w = 1.0
    for side, y in (("right", -0.2), ("left", 0.2)):
        c = getattr(msg, side)
        c.tracked = True
        c.pose.position.x, c.pose.position.y, c.pose.position.z = 0.3, y, 1.0
        c.pose.orientation.w = 1.0
        h = getattr(msg, f"{side}_hand")
        h.tracked = True
        h.wrist.position.x, h.wrist.position.y, h.wrist.position.z = 0.3, y, 1.0
        h.wrist.orientation.w = 1.0
        for i in range(5):
            j = h.joints.add()
            j.position.x, j.position.y, j.position.z = 0.32 + 0.01 * i, y, 1.0
            j.orientation.w = 1.0
        h.pinch = 0.2
    msg.right.trigger = trigger
    msg.right.grip = grip
    return msg


# ---- order -----------------------------------------------------------------------------------------------


def test_newest_input_wins() -> None:
    gate = InputGate()
    for seq in (1, 2, 5, 9):
        assert gate.offer(make_input(seq))
    assert gate.latest is not None and gate.latest.seq == 9
    assert gate.accepted == 4
    assert sum(gate.rejected.values()) == 0


def test_stale_input_is_dropped_and_counted_as_stale() -> None:
    gate = InputGate()
    assert gate.offer(make_input(5, trigger=0.5))
    assert not gate.offer(make_input(3, trigger=0.9))
    assert not gate.offer(make_input(4, trigger=0.9))
    assert gate.rejected["stale"] == 2
    assert gate.rejected["duplicate"] == 0
    assert gate.latest is not None and gate.latest.seq == 5
    assert gate.latest.right.trigger == pytest.approx(0.5)
    assert gate.accepted == 1


def test_duplicate_seq_is_dropped_and_counted_as_duplicate() -> None:
    gate = InputGate()
    assert gate.offer(make_input(5, trigger=0.5))
    assert not gate.offer(make_input(5, trigger=0.9))
    assert gate.rejected["duplicate"] == 1
    assert gate.rejected["stale"] == 0
    assert gate.latest is not None and gate.latest.right.trigger == pytest.approx(0.5)


def test_new_episode_forgets_latest_input_but_keeps_sequence_order() -> None:
    gate = InputGate()
    gate.offer(make_input(7))
    gate.reset()
    assert gate.latest is None
    # Sequence numbers run on across the episodes of a session: an old input arriving late is still stale.
    assert not gate.offer(make_input(6))
    assert gate.rejected["stale"] == 1
    assert gate.offer(make_input(8))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(min_value=0, max_value=60), max_size=40))
def test_accepted_seqs_are_strictly_increasing_for_any_arrival_order(seqs: list[int]) -> None:
    gate = InputGate()
    accepted: list[int] = []
    for seq in seqs:
        if gate.offer(make_input(seq)):
            accepted.append(seq)
            assert gate.latest is not None and gate.latest.seq == seq
    assert all(a < b for a, b in itertools.pairwise(accepted))
    # Exactly the running maxima above every earlier seq (and above the gate's start) get through.
    expected, best = [], 0
    for seq in seqs:
        if seq > best:
            expected.append(seq)
            best = seq
    assert accepted == expected
    assert gate.accepted == len(accepted)
    assert gate.rejected["stale"] + gate.rejected["duplicate"] == len(seqs) - len(accepted)


# ---- values ----------------------------------------------------------------------------------------------


def _set(path: str, value: float) -> Callable[[input_pb2.OperatorInput], None]:
    """A mutation that writes value at a dotted field path, e.g. 'right.pose.position.x'."""

    def mutate(msg: input_pb2.OperatorInput) -> None:
        *parents, leaf = path.split(".")
        obj = msg
        for p in parents:
            obj = obj.joints[int(p[7:-1])] if p.startswith("joints[") else getattr(obj, p)
        setattr(obj, leaf, value)

    return mutate


BAD_VALUES = [
    # (mutation, the field the reason must name, a word of the reason)
    (_set("right.pose.position.x", NAN), "right.pose", "non-finite"),
    (_set("right.pose.position.z", INF), "right.pose", "non-finite"),
    (_set("left.pose.orientation.x", NAN), "left.pose", "non-finite"),
    (_set("right.pose.orientation.w", 0.5), "right.pose", "unit quaternion"),
    (_set("right.pose.orientation.w", 2.0), "right.pose", "unit quaternion"),
    (_set("right.pose.position.y", MAX_POSITION_M + 0.01), "right.pose", "beyond"),
    (_set("left.pose.position.x", -7.0), "left.pose", "beyond"),
    (_set("head.position.z", 40.0), "head", "beyond"),
    (_set("right.trigger", 1.5), "right.trigger", "outside"),
    (_set("right.trigger", -0.1), "right.trigger", "outside"),
    (_set("right.trigger", NAN), "right.trigger", "non-finite"),
    (_set("left.grip", 1.01), "left.grip", "outside"),
    (_set("right.grip", INF), "right.grip", "non-finite"),
    (_set("right.thumbstick_x", 1.2), "right.thumbstick_x", "outside"),
    (_set("left.thumbstick_y", -1.5), "left.thumbstick_y", "outside"),
    (_set("right_hand.pinch", 1.2), "right_hand.pinch", "outside"),
    (_set("left_hand.pinch", -0.5), "left_hand.pinch", "outside"),
    (_set("right_hand.wrist.position.x", NAN), "right_hand.wrist", "non-finite"),
    (_set("left_hand.wrist.orientation.w", 0.0), "left_hand.wrist", "unit quaternion"),
    (_set("right_hand.joints[3].position.y", INF), "right_hand.joints[3]", "non-finite"),
]


@pytest.mark.parametrize(("mutate", "field", "word"), BAD_VALUES, ids=[f"{b[1]}-{i}" for i, b in enumerate(BAD_VALUES)])
def test_bad_value_is_refused_with_reason_naming_the_field(
    mutate: Callable[[input_pb2.OperatorInput], None], field: str, word: str
) -> None:
    msg = make_input(3)
    mutate(msg)
    with pytest.raises(InputRejected) as info:
        validate(msg)
    assert info.value.reason.startswith(f"{field}:"), info.value.reason
    assert word in info.value.reason
    assert info.value.seq == 3
    assert "seq=3" in str(info.value)

    gate = InputGate()
    with pytest.raises(InputRejected):
        gate.offer(msg)
    assert gate.rejected[field] == 1  # counted under the field's name
    assert gate.latest is None and gate.accepted == 0


@pytest.mark.parametrize(
    "mutate",
    [
        _set("right.trigger", 0.0),
        _set("right.trigger", 1.0),
        _set("right.grip", 1.0),
        _set("right.thumbstick_x", -1.0),
        _set("left.thumbstick_y", 1.0),
        _set("right_hand.pinch", 1.0),
        _set("right.pose.position.x", MAX_POSITION_M),
        _set("right.pose.orientation.w", 1.04),  # within the quaternion norm tolerance
    ],
)
def test_values_at_the_edge_of_their_range_are_accepted(mutate: Callable[[input_pb2.OperatorInput], None]) -> None:
    msg = make_input(1)
    mutate(msg)
    validate(msg)
    assert InputGate().offer(msg)


FIELDS = [
    "head.position.x", "head.orientation.w", "right.pose.position.z", "right.pose.orientation.y", "right.trigger",
    "right.grip", "right.thumbstick_x", "left.thumbstick_y", "left.pose.position.y", "right_hand.pinch",
    "right_hand.wrist.position.x", "left_hand.wrist.orientation.z", "right_hand.joints[2].position.z",
    "left_hand.joints[4].orientation.w", "right.tracked", "left_hand.tracked",
]  # fmt: skip
EDGES = [NAN, INF, -INF, 0.0, 1.0, -1.0, 1.04, 1.06, 0.94, MAX_POSITION_M, -MAX_POSITION_M, 5.0000001, 1e300, 0.5]


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.tuples(st.sampled_from(FIELDS), st.one_of(st.sampled_from(EDGES), st.floats(-6.0, 6.0))), max_size=4),
    st.sets(st.sampled_from(["head", "left", "right", "left_hand", "right_hand"])),
)
def test_the_fast_check_accepts_exactly_what_the_naming_check_accepts(
    changes: list[tuple[str, float]], absent: set[str]
) -> None:
    """validate's fast path (`_usable`) and the check that names the field (`_first_fault`) agree on every
    message: values at and beyond every edge, untracked parts (not checked), absent parts."""
    msg = make_input(2)
    for path, value in changes:
        _set(path, bool(value) if path.endswith("tracked") else value)(msg)
    for part in absent:
        msg.ClearField(part)
    try:
        _first_fault(msg)
        named = None
    except InputRejected as exc:
        named = exc.reason
    assert _usable(msg) == (named is None), named


def test_refused_input_does_not_replace_the_previous_good_one() -> None:
    gate = InputGate()
    assert gate.offer(make_input(1, trigger=0.25))
    bad = make_input(2, trigger=3.0)
    with pytest.raises(InputRejected, match=r"right\.trigger"):
        gate.offer(bad)
    assert gate.latest is not None and gate.latest.seq == 1
    assert gate.latest.right.trigger == pytest.approx(0.25)
    assert gate.accepted == 1
    # The stream goes on: the next valid input is taken.
    assert gate.offer(make_input(3, trigger=0.75))
    assert gate.latest is not None and gate.latest.seq == 3


# ---- in a session ----------------------------------------------------------------------------------------


def test_session_keeps_ticking_after_refused_inputs_and_records_the_rejection(tmp_path) -> None:
    world = shared_world("panda", "place")
    session = SimSession(world, mode="controller", out_dir=tmp_path)
    session.start_episode(seed=11)
    assert session.offer_input(make_input(1, trigger=0.3))
    for _ in range(3):
        session.tick()
    bad_trigger = make_input(2, trigger=2.0)
    bad_pose = make_input(3)
    bad_pose.left.pose.position.x = NAN
    assert session.offer_input(bad_trigger) is False  # refused, not raised
    assert session.offer_input(bad_pose) is False
    for _ in range(5):
        result = session.tick()
        assert not result.done
    assert session.gate.latest is not None and session.gate.latest.seq == 1
    assert session.offer_input(make_input(4, trigger=0.3))
    session.tick()
    assert session.tick_count == 9
    session.end_episode()
    assert session.path is not None

    traj = read_trajectory(session.path)
    rejected = [e for e in traj.events if e.kind == episode_pb2.EVENT_KIND_INPUT_REJECTED]
    assert len(rejected) == 2
    assert rejected[0].detail.startswith("right.trigger")
    assert rejected[1].detail.startswith("left.pose")
    assert all(e.tick == 3 for e in rejected)
    # Every tick was recorded; the ticks after the refusals still ran on input 1, then on input 4.
    assert len(traj.statuses) == 10  # tick 0 (initial state) + 9 ticks
    assert [s.input_seq for s in traj.statuses] == [0, 1, 1, 1, 1, 1, 1, 1, 1, 4]
    assert traj.outcome is not None and traj.outcome.ticks == 9
