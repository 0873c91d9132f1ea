"""A tick's SimState as protobuf bytes straight from MjData, without building the message.

A SimState is eight fields, six of them packed repeated doubles: the lengths are the model's sizes, so every
field's prefix is fixed per model, and the values are the arrays' tobytes(). Building the message instead goes
through Python lists of every value (six tolist() and a message of 100 floats: about 13 us a tick against
about 2). The bytes are the ones SerializeToString() writes for the same state (a test holds them equal).
"""

from __future__ import annotations

import mujoco

from vrx.v1 import state_pb2
from vrx_sim.protowire import WIRE_FIXED64, WIRE_VARINT, double_field, packed_prefix, tag, varint_field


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
            (name, packed_prefix(fields[name].number, size, 8))
            for name, size in sorted(sizes.items(), key=lambda kv: fields[kv[0]].number)
            if size
        ]
        self._tick_tag = tag(fields["tick"].number, WIRE_VARINT)
        self._time_tag = tag(fields["time"].number, WIRE_FIXED64)

    def encode(self, tick: int, data: mujoco.MjData) -> bytes:
        """The SimState of `data` at `tick`, serialised."""
        parts = [varint_field(self._tick_tag, tick), double_field(self._time_tag, data.time)]
        for name, prefix in self._fields:
            parts += (prefix, getattr(data, name).tobytes())
        return b"".join(parts)
