"""Protobuf wire format for the hot paths: messages of arrays serialised without building the message.

A message whose repeated fields are numeric arrays costs most of its time going through Python lists (one
tolist() and one float object per value) when built as a message; its wire form is a few tags and lengths
around the arrays' raw little-endian bytes. The writers here produce exactly the bytes SerializeToString
writes (proto3: fields in number order, a scalar equal to its default left out, repeated numbers packed);
each message encoder has a test holding the two equal.
"""

from __future__ import annotations

import struct

import numpy as np

if np.dtype(float) != np.dtype("<f8"):  # pragma: no cover - big-endian hosts
    raise ImportError("vrx_sim.protowire writes native little-endian numbers")

WIRE_VARINT, WIRE_FIXED64, WIRE_LEN = 0, 1, 2  # the wire types this module writes
_DOUBLE = struct.Struct("<d").pack
_ZERO_DOUBLE = bytes(8)


def varint(value: int) -> bytes:
    """A varint; a negative int64 as its 64-bit two's complement (ten bytes), as protobuf writes it."""
    value &= 0xFFFFFFFFFFFFFFFF
    out = bytearray()
    while value > 0x7F:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def tag(number: int, wire_type: int) -> bytes:
    return varint(number << 3 | wire_type)


def varint_field(tag_bytes: bytes, value: int) -> bytes:
    """An integer or bool field (b"" for 0: proto3 leaves defaults out)."""
    return tag_bytes + varint(value) if value else b""


def double_field(tag_bytes: bytes, value: float) -> bytes:
    """A double field (b"" for +0.0, whose bits are all zero; -0.0 is written)."""
    packed = _DOUBLE(value)
    return tag_bytes + packed if packed != _ZERO_DOUBLE else b""


def string_field(tag_bytes: bytes, value: str) -> bytes:
    if not value:
        return b""
    data = value.encode()
    return tag_bytes + varint(len(data)) + data


def packed_prefix(number: int, values: int, value_bytes: int) -> bytes:
    """Tag and length of a packed repeated field of `values` fixed-size numbers (b"" for none: left out)."""
    return tag(number, WIRE_LEN) + varint(values * value_bytes) if values else b""
