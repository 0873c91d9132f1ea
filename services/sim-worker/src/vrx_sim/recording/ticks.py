"""A tick's MCAP Message records written into the chunk in progress by compiled code.

Every tick of every session records three messages (SimState, TaskStatus and, when a new one arrived, the
operator input). Built in Python (a SimState from six arrays' bytes, a TaskStatus message serialised, each
framed with a struct and appended to a bytearray, each offset kept in a list) this was about 30 us a tick in a
worker with 30 sessions, the largest part of a tick after the physics. Here one call writes them: the
SimState straight from MjData's arrays (their prefixes are the model's sizes, their values the arrays' raw
bytes), the TaskStatus from its values, each framed as a Message record, their offsets into the chunk's index.

The chunk is a uint8 buffer and a few counters (`CHUNK_*`), owned by `TrajectoryWriter`; a kernel that finds
no room for a tick writes nothing and says so (`NO_ROOM`), and the writer grows the buffer and calls again.
The bytes are those SerializeToString and mcap's writer produce: proto3 fields in number order, a scalar
equal to its default left out; tests hold the two equal.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit
from numba.np.numpy_support import carray

from vrx_sim.mjnative import voidptr
from vrx_sim.protowire import (
    WIRE_FIXED64,
    WIRE_LEN,
    WIRE_VARINT,
    put_bytes,
    put_double_field,
    put_packed_doubles,
    put_string_field,
    put_varint_field,
)

OP_MESSAGE = 0x05  # mcap.opcode.Opcode.MESSAGE
# Message record: opcode, record length (u64), channel id (u16), sequence (u32), log time, publish time (u64).
MESSAGE_HEADER = 1 + 8 + 2 + 4 + 8 + 8
# The chunk's counters (an int64 array): the records' length; ticks and inputs indexed; when it is due to
# close: at this many ticks, or once its records pass this many bytes.
CHUNK_BYTES, CHUNK_TICKS, CHUNK_INPUTS, CHUNK_FLUSH_TICKS, CHUNK_LIMIT = range(5)
CHUNK_COUNTERS = 5
# The channels' ids (an int64 array), in this order.
STATE, STATUS, INPUT = range(3)
# What a kernel returns.
WRITTEN, DUE, NO_ROOM = 0, 1, -1

# Field numbers of SimState (3-8: qpos, qvel, act, ctrl, mocap_pos, mocap_quat) and TaskStatus, as in
# schemas/proto/vrx/v1/state.proto (a test encodes against the generated classes).
_TICK_TAG, _TIME_TAG = 1 << 3 | WIRE_VARINT, 2 << 3 | WIRE_FIXED64
_PHASE_TAG, _PHASE_NAME_TAG = 2 << 3 | WIRE_VARINT, 3 << 3 | WIRE_LEN
_GRASPED_TAG, _SUCCESS_TAG = 4 << 3 | WIRE_VARINT, 5 << 3 | WIRE_VARINT
_EPISODE_TIME_TAG, _INPUT_SEQ_TAG = 6 << 3 | WIRE_FIXED64, 7 << 3 | WIRE_VARINT
# Bytes of one SimState and TaskStatus beyond their arrays' and phase name's: tags, varints, two doubles.
_STATE_SLACK = 2 * 11 + 9 + 6 * 11
_STATUS_SLACK = 4 * 11 + 2 * 9 + 2 * 11


class SimArrays(NamedTuple):
    """MjData's recorded arrays (qpos, qvel, act, ctrl, and mocap_pos and mocap_quat flattened: 1-D float64
    views) and their table for `put_sim_tick` (a row of address and length each). The table is valid while the
    arrays live: this tuple holds both."""

    arrays: tuple[np.ndarray, ...]
    table: np.ndarray


_STATE_FIELDS = ("qpos", "qvel", "act", "ctrl", "mocap_pos", "mocap_quat")


def sim_arrays(arrays: tuple[np.ndarray, ...]) -> SimArrays:
    if len(arrays) != 6:
        raise ValueError(f"a SimState has six arrays (qpos, qvel, act, ctrl, mocap_pos, mocap_quat), not {len(arrays)}")
    for name, a in zip(_STATE_FIELDS, arrays, strict=True):
        if a.dtype != np.float64 or a.ndim != 1 or not a.flags.c_contiguous:
            how = "" if a.flags.c_contiguous else ", not contiguous"
            raise ValueError(f"{name} is {a.dtype} {a.shape}{how}: recorded arrays are 1-D contiguous float64 views")
    return SimArrays(tuple(arrays), np.array([[a.ctypes.data, a.shape[0]] for a in arrays], dtype=np.int64))


@njit(cache=True)
def _put_uint(out: np.ndarray, pos: int, value: int, width: int) -> None:
    """An unsigned integer, little-endian, in `width` bytes."""
    v = np.uint64(value)
    for i in range(width):
        out[pos + i] = v & np.uint64(0xFF)
        v >>= np.uint64(8)


@njit(cache=True)
def _frame(out: np.ndarray, at: int, end: int, channel: int, seq: int, log_time: int) -> None:
    """The Message record header at out[at] of the payload written at out[at + MESSAGE_HEADER:end]."""
    out[at] = OP_MESSAGE
    _put_uint(out, at + 1, end - at - 9, 8)
    _put_uint(out, at + 9, channel, 2)
    _put_uint(out, at + 11, seq & 0xFFFFFFFF, 4)
    _put_uint(out, at + 15, log_time, 8)
    _put_uint(out, at + 23, log_time, 8)


@njit(cache=True)
def _put_input(
    out: np.ndarray, pos: int, counts: np.ndarray, input_index: np.ndarray, channel: int, seq: int,
    log_time: int, payload: np.ndarray,
) -> int:  # fmt: skip
    end = put_bytes(out, pos + MESSAGE_HEADER, payload)
    _frame(out, pos, end, channel, seq, log_time)
    k = counts[CHUNK_INPUTS]
    input_index[k, 0] = log_time
    input_index[k, 1] = pos
    counts[CHUNK_INPUTS] = k + 1
    return end


@njit(cache=True)
def _room(out: np.ndarray, counts: np.ndarray, tick_index: np.ndarray, input_index: np.ndarray, end: int,
          has_input: bool) -> bool:  # fmt: skip
    """Whether the chunk has room for a tick's records up to `end`, its index row and its input's."""
    return (
        end <= out.shape[0]
        and counts[CHUNK_TICKS] < tick_index.shape[0]
        and not (has_input and counts[CHUNK_INPUTS] >= input_index.shape[0])
    )


@njit(cache=True)
def _indexed(out: np.ndarray, counts: np.ndarray, tick_index: np.ndarray, log_time: int, at: int, mid: int,
             end: int) -> int:  # fmt: skip
    k = counts[CHUNK_TICKS]
    tick_index[k, 0] = log_time
    tick_index[k, 1] = at
    tick_index[k, 2] = mid
    counts[CHUNK_TICKS] = k + 1
    counts[CHUNK_BYTES] = end
    return DUE if k + 1 >= counts[CHUNK_FLUSH_TICKS] or end > counts[CHUNK_LIMIT] else WRITTEN


@njit(cache=True)
def put_sim_tick(
    out: np.ndarray,
    counts: np.ndarray,
    tick_index: np.ndarray,
    input_index: np.ndarray,
    channels: np.ndarray,
    log_time: int,
    seq: int,
    tick: int,
    time: float,
    state: np.ndarray,
    phase: int,
    phase_name: np.ndarray,
    grasped: int,
    success: int,
    episode_time: float,
    input_seq: int,
    operator_input: np.ndarray,
    has_input: int,
) -> int:
    """One tick's records from MjData's arrays (`SimArrays.table`: fields 3-8 of the SimState) and the task's
    status: SimState, TaskStatus and, with `has_input`, the operator input's wire bytes. The flags are ints
    (0 or 1: numba takes a bool argument by a slower path). Returns WRITTEN, DUE (written; the chunk is due to
    close) or NO_ROOM (nothing written: grow the buffer or close the chunk)."""
    pos = counts[CHUNK_BYTES]
    values = 0
    for f in range(state.shape[0]):
        values += state[f, 1]
    need = 3 * MESSAGE_HEADER + 8 * values + _STATE_SLACK + _STATUS_SLACK + phase_name.shape[0]
    need += operator_input.shape[0]
    if not _room(out, counts, tick_index, input_index, pos + need, has_input != 0):
        return NO_ROOM
    at = pos
    p = put_varint_field(out, at + MESSAGE_HEADER, _TICK_TAG, tick)
    p = put_double_field(out, p, _TIME_TAG, time)
    for f in range(state.shape[0]):
        p = put_packed_doubles(out, p, 3 + f, carray(voidptr(state[f, 0]), (state[f, 1],), np.float64))
    _frame(out, at, p, channels[STATE], seq, log_time)
    mid = p
    p = put_varint_field(out, mid + MESSAGE_HEADER, _TICK_TAG, tick)
    p = put_varint_field(out, p, _PHASE_TAG, phase)
    p = put_string_field(out, p, _PHASE_NAME_TAG, phase_name)
    p = put_varint_field(out, p, _GRASPED_TAG, 1 if grasped else 0)
    p = put_varint_field(out, p, _SUCCESS_TAG, 1 if success else 0)
    p = put_double_field(out, p, _EPISODE_TIME_TAG, episode_time)
    p = put_varint_field(out, p, _INPUT_SEQ_TAG, input_seq)
    _frame(out, mid, p, channels[STATUS], seq, log_time)
    if has_input:
        p = _put_input(out, p, counts, input_index, channels[INPUT], seq, log_time, operator_input)
    return _indexed(out, counts, tick_index, log_time, at, mid, p)


@njit(cache=True)
def put_encoded_tick(
    out: np.ndarray,
    counts: np.ndarray,
    tick_index: np.ndarray,
    input_index: np.ndarray,
    channels: np.ndarray,
    log_time: int,
    seq: int,
    state: np.ndarray,
    status: np.ndarray,
    operator_input: np.ndarray,
    has_input: bool,
) -> int:
    """`put_sim_tick` for messages serialised already (their wire bytes)."""
    pos = counts[CHUNK_BYTES]
    need = 3 * MESSAGE_HEADER + state.shape[0] + status.shape[0] + operator_input.shape[0]
    if not _room(out, counts, tick_index, input_index, pos + need, has_input):
        return NO_ROOM
    at = pos
    mid = put_bytes(out, at + MESSAGE_HEADER, state)
    _frame(out, at, mid, channels[STATE], seq, log_time)
    p = put_bytes(out, mid + MESSAGE_HEADER, status)
    _frame(out, mid, p, channels[STATUS], seq, log_time)
    if has_input:
        p = _put_input(out, p, counts, input_index, channels[INPUT], seq, log_time, operator_input)
    return _indexed(out, counts, tick_index, log_time, at, mid, p)


@njit(cache=True)
def put_message(out: np.ndarray, counts: np.ndarray, channel: int, seq: int, log_time: int, payload: np.ndarray) -> int:
    """One Message record (an event) at the end of the chunk; returns its offset, or NO_ROOM."""
    at = counts[CHUNK_BYTES]
    if at + MESSAGE_HEADER + payload.shape[0] > out.shape[0]:
        return NO_ROOM
    end = put_bytes(out, at + MESSAGE_HEADER, payload)
    _frame(out, at, end, channel, seq, log_time)
    counts[CHUNK_BYTES] = end
    return at
