"""SessionState for rendering, from a session's simulation; and body poses back out of a SessionState.

Body poses are those of the state after the tick: session_state() runs mj_kinematics on the session's MjData
before reading xpos/xquat. After mj_step, xpos/xquat still hold the kinematics computed at the start of the
last substep (2.5 ms behind qpos at 4 substeps per tick); mj_kinematics brings them to qpos, so the poses match
sim_time exactly. It is safe for the simulation: the next mj_step recomputes every derived position quantity
from qpos before using it, and the recorder stores qpos, not xpos (a test checks that a session rendered every
tick stays bitwise identical to one never rendered). It costs about 1 us for the Panda scenes.

Poses are float32 (3 * nbody positions, 4 * nbody quaternions w, x, y, z, world frame, body 0 is the world),
about 0.1 um resolution at the scale of a table: enough to draw, a third of the bytes of doubles.
"""

from __future__ import annotations

import functools
import time

import mujoco
import numpy as np
from google.protobuf.descriptor import FieldDescriptor
from numba import njit

from vrx.v1 import state_pb2
from vrx_sim import protowire as wire
from vrx_sim.protowire import WIRE_FIXED64, WIRE_LEN, WIRE_VARINT, packed_prefix, tag
from vrx_sim.session import SimSession, TickResult


@njit(cache=True)
def _write_session_state(
    out: np.ndarray,
    tags: np.ndarray,
    pos_prefix: np.ndarray,
    xpos: np.ndarray,
    quat_prefix: np.ndarray,
    xquat: np.ndarray,
    phase_name: np.ndarray,
    tick: int,
    sim_time: float,
    phase: int,
    episode_time: float,
    success: int,
    input_seq: int,
    input_stamp_ns: int,
    state_stamp_ns: int,
    grasped: int,
) -> int:
    """A SessionState's fields in number order into out (tags[i]: field i + 1's); returns its length."""
    p = wire.put_varint_field(out, 0, tags[0], tick)
    p = wire.put_double_field(out, p, tags[1], sim_time)
    p = wire.put_float32s(out, wire.put_bytes(out, p, pos_prefix), xpos)
    p = wire.put_float32s(out, wire.put_bytes(out, p, quat_prefix), xquat)
    p = wire.put_varint_field(out, p, tags[4], phase)
    p = wire.put_string_field(out, p, tags[5], phase_name)
    p = wire.put_double_field(out, p, tags[6], episode_time)
    p = wire.put_varint_field(out, p, tags[7], success)
    p = wire.put_varint_field(out, p, tags[8], input_seq)
    p = wire.put_varint_field(out, p, tags[9], input_stamp_ns)
    p = wire.put_varint_field(out, p, tags[10], state_stamp_ns)
    return wire.put_varint_field(out, p, tags[11], grasped)


class SessionStateEncoder:
    """Serialises the SessionState of sessions on one model straight from MjData (`vrx_sim.protowire`): the
    poses are two packed float32 fields, a list of 7 * nbody Python floats apiece when built as a message,
    and the dozen fields one compiled call (a Python call per field cost 10 us a tick)."""

    def __init__(self, model: mujoco.MjModel) -> None:
        message = state_pb2.SessionState.DESCRIPTOR
        f = message.fields_by_name
        if [field.number for field in message.fields] != list(range(1, 13)):  # _write_session_state's order
            raise RuntimeError("SessionState's fields changed: update _write_session_state")
        self._tags = np.array([tag(field.number, _WIRE[field.type])[0] for field in message.fields], dtype=np.uint8)
        self._pos = wire.as_uint8(packed_prefix(f["body_pos"].number, 3 * model.nbody, 4))
        self._quat = wire.as_uint8(packed_prefix(f["body_quat"].number, 4 * model.nbody, 4))
        self._size = 7 * 4 * model.nbody + len(self._pos) + len(self._quat) + 256  # a bound on the message

    def encode(self, sim: SimSession, result: TickResult | None, stamp_ns: int) -> bytes:
        model, data = sim.model, sim.data
        mujoco.mj_kinematics(model, data)
        phase = result.phase if result is not None else 0
        inp = sim.gate.latest  # the input the last tick applied (None: none yet this episode)
        encoded = sim.phase_names_utf8[phase]
        out = np.empty(self._size + len(encoded), dtype=np.uint8)
        n = _write_session_state(
            out, self._tags, self._pos, data.xpos, self._quat, data.xquat, encoded, sim.tick_count, data.time,
            phase, sim.episode_time, int(result is not None and result.success), inp.seq if inp is not None else 0,
            inp.stamp_ns if inp is not None else 0, stamp_ns, int(result is not None and result.grasped),
        )  # fmt: skip
        return out[:n].tobytes()


# The wire type of each field type of SessionState.
_WIRE = {
    FieldDescriptor.TYPE_UINT64: WIRE_VARINT,
    FieldDescriptor.TYPE_INT64: WIRE_VARINT,
    FieldDescriptor.TYPE_UINT32: WIRE_VARINT,
    FieldDescriptor.TYPE_BOOL: WIRE_VARINT,
    FieldDescriptor.TYPE_DOUBLE: WIRE_FIXED64,
    FieldDescriptor.TYPE_FLOAT: WIRE_LEN,  # repeated and packed here
    FieldDescriptor.TYPE_STRING: WIRE_LEN,
}


_encoder = functools.lru_cache(maxsize=16)(SessionStateEncoder)  # one per model (MjModel hashes by identity)


def session_state_bytes(sim: SimSession, result: TickResult | None = None, stamp_ns: int | None = None) -> bytes:
    """The rendering state of the session's current tick, serialised. result: the tick's outcome (None: the
    initial state, before any tick). stamp_ns: the worker clock at publication (default time.time_ns())."""
    return _encoder(sim.model).encode(sim, result, time.time_ns() if stamp_ns is None else stamp_ns)


def session_state(
    sim: SimSession,
    result: TickResult | None = None,
    stamp_ns: int | None = None,
) -> state_pb2.SessionState:
    """session_state_bytes as a message."""
    return state_pb2.SessionState.FromString(session_state_bytes(sim, result, stamp_ns))


def body_poses(state: state_pb2.SessionState, nbody: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(positions (nbody, 3), quaternions (nbody, 4)) as float64 from a SessionState; nbody checks the size."""
    pos = np.asarray(state.body_pos, dtype=np.float64)
    quat = np.asarray(state.body_quat, dtype=np.float64)
    n = pos.size // 3
    if pos.size != 3 * n or quat.size != 4 * n or (nbody is not None and n != nbody):
        expected = f"{nbody} bodies" if nbody is not None else "3 positions and 4 quaternion values per body"
        raise ValueError(
            f"SessionState at tick {state.tick} has {pos.size} position and {quat.size} quaternion values; "
            f"expected {expected}"
        )
    return pos.reshape(n, 3), quat.reshape(n, 4)


def site_position(model: mujoco.MjModel, site: int, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """World position of a site from the pose of its body (site_xpos as MuJoCo computes it)."""
    body = int(model.site_bodyid[site])
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, model.site_pos[site], quat[body])
    return out + pos[body]
