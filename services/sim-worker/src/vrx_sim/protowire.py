"""Protobuf wire format for the hot paths: messages of arrays serialised without building the message.

A message whose repeated fields are numeric arrays costs most of its time going through Python lists (one
tolist() and one float object per value) when built as a message; its wire form is a few tags and lengths
around the arrays' raw little-endian bytes. The writers here produce exactly the bytes SerializeToString
writes (proto3: fields in number order, a scalar equal to its default left out, repeated numbers packed);
each message encoder has a test holding the two equal.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

if np.dtype(float) != np.dtype("<f8"):  # pragma: no cover - big-endian hosts
    raise ImportError("vrx_sim.protowire writes native little-endian numbers")

WIRE_VARINT, WIRE_FIXED64, WIRE_LEN = 0, 1, 2  # the wire types this module writes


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


def packed_prefix(number: int, values: int, value_bytes: int) -> bytes:
    """Tag and length of a packed repeated field of `values` fixed-size numbers (b"" for none: left out)."""
    return tag(number, WIRE_LEN) + varint(values * value_bytes) if values else b""


# ---- compiled writers: a message written into a byte buffer in one call -------------------------------------
# For messages encoded every tick of every session, whose dozen small fields cost more in Python calls than
# their bytes: a kernel writes the fields in order into a uint8 buffer with these and returns the length.
# Tags are one byte (field numbers below 16).


@njit(cache=True)
def put_varint(out: np.ndarray, pos: int, value: int) -> int:
    """An int as a varint at out[pos] (a negative one as its 64-bit two's complement, as `varint`); returns the
    position after it."""
    v = np.uint64(value)
    while v > 0x7F:
        out[pos] = (v & np.uint64(0x7F)) | np.uint64(0x80)
        v >>= np.uint64(7)
        pos += 1
    out[pos] = v
    return pos + 1


@njit(cache=True)
def put_varint_field(out: np.ndarray, pos: int, tag_byte: int, value: int) -> int:
    """An integer or bool field (nothing for 0, as proto3 leaves defaults out)."""
    if value == 0:
        return pos
    out[pos] = tag_byte
    return put_varint(out, pos + 1, value)


@njit(cache=True)
def put_double_field(out: np.ndarray, pos: int, tag_byte: int, value: float) -> int:
    """A double field (nothing for +0.0, whose bits are all zero; -0.0 is written)."""
    if value == 0.0 and math.copysign(1.0, value) > 0.0:
        return pos
    out[pos] = tag_byte
    scratch = np.empty(1, np.float64)
    scratch[0] = value
    out[pos + 1 : pos + 9] = scratch.view(np.uint8)
    return pos + 9


@njit(cache=True)
def put_bytes(out: np.ndarray, pos: int, data: np.ndarray) -> int:
    """Raw bytes (a prefix computed once, a string's UTF-8)."""
    n = data.shape[0]
    out[pos : pos + n] = data
    return pos + n


@njit(cache=True)
def put_string_field(out: np.ndarray, pos: int, tag_byte: int, data: np.ndarray) -> int:
    """A string field from its UTF-8 bytes (nothing for the empty string)."""
    if data.shape[0] == 0:
        return pos
    out[pos] = tag_byte
    return put_bytes(out, put_varint(out, pos + 1, data.shape[0]), data)


@njit(cache=True)
def put_packed_doubles(out: np.ndarray, pos: int, number: int, values: np.ndarray) -> int:
    """A packed repeated double field of a 1-D float64 array (nothing for no values, as SerializeToString)."""
    n = values.shape[0]
    if n == 0:
        return pos
    out[pos] = number << 3 | WIRE_LEN
    pos = put_varint(out, pos + 1, 8 * n)
    return put_bytes(out, pos, values.view(np.uint8))


@njit(cache=True)
def put_float32s(out: np.ndarray, pos: int, values: np.ndarray) -> int:
    """The values of a 2-D float64 array, row by row, as little-endian float32 (a packed field's payload)."""
    scratch = np.empty(values.size, np.float32)
    k = 0
    for i in range(values.shape[0]):
        for j in range(values.shape[1]):
            scratch[k] = values[i, j]
            k += 1
    return put_bytes(out, pos, scratch.view(np.uint8))


def as_uint8(data: bytes) -> np.ndarray:
    """Bytes as the uint8 array the compiled writers take: a writeable copy (numba types a read-only array,
    np.frombuffer's of bytes, by its slow path: about 3 us a call more)."""
    return np.frombuffer(data, dtype=np.uint8).copy()
