"""A tick's SimState as protobuf bytes straight from MjData, without building the message.

A SimState is eight fields, six of them packed repeated doubles whose wire form is a tag, a length and the
values' little-endian bytes: exactly what an ndarray's tobytes() gives. The lengths are the model's sizes, so
every field's prefix is fixed per model. Building the message instead goes through Python lists of every value
(six tolist() and a message of 100 floats: about 13 us a tick against about 2). The bytes are the ones
SerializeToString() writes for the same state (a test holds them equal), so any protobuf reader decodes them.
"""

from __future__ import annotations

import struct

import mujoco
import numpy as np

from vrx.v1 import state_pb2

_DOUBLE = struct.Struct("<d").pack
_ZERO_DOUBLE = bytes(8)
_LITTLE_ENDIAN = np.dtype("<f8")


def _varint(value: int) -> bytes:
    out = bytearray()
    while value > 0x7F:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _field_prefix(number: int, size: int) -> bytes:
    """Tag and length of a packed repeated double field of `size` values."""
    return _varint(number << 3 | 2) + _varint(8 * size)


class SimStateEncoder:
    """Encodes the SimState of an MjData of one model (the sizes are the model's)."""

    def __init__(self, model: mujoco.MjModel) -> None:
        fields = state_pb2.SimState.DESCRIPTOR.fields_by_name
        sizes = {
            "qpos": model.nq,
            "qvel": model.nv,
            "act": model.na,
            "ctrl": model.nu,
            "mocap_pos": 3 * model.nmocap,
            "mocap_quat": 4 * model.nmocap,
        }
        # Field order on the wire is field-number order, as SerializeToString writes it; empty fields are absent.
        self._fields = [
            (name, _field_prefix(fields[name].number, size))
            for name, size in sorted(sizes.items(), key=lambda kv: fields[kv[0]].number)
            if size
        ]
        self._tick_tag = _varint(fields["tick"].number << 3 | 0)
        self._time_tag = _varint(fields["time"].number << 3 | 1)
        if np.dtype(float) != _LITTLE_ENDIAN:  # pragma: no cover - big-endian hosts
            raise RuntimeError("SimStateEncoder writes native doubles and needs a little-endian host")

    def encode(self, tick: int, data: mujoco.MjData) -> bytes:
        """The SimState of `data` at `tick`, serialised."""
        parts: list[bytes] = []
        if tick:
            parts += (self._tick_tag, _varint(tick))
        time_bytes = _DOUBLE(data.time)
        if time_bytes != _ZERO_DOUBLE:  # proto3 leaves out a double whose bits are all zero (+0.0)
            parts += (self._time_tag, time_bytes)
        for name, prefix in self._fields:
            parts += (prefix, getattr(data, name).tobytes())
        return b"".join(parts)
