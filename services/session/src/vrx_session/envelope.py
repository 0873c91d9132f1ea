"""The gateway's envelope (vrx.v1.ClientMessage / ServerMessage in gateway.proto) and a cheap path for what is
forwarded as it came from Zenoh.

An embedded message field is encoded exactly like a bytes field (tag, length, the message's bytes), so a state,
event or control reply received from a worker is wrapped into a ServerMessage by prefixing two small headers,
without parsing or re-serializing it. test_envelope checks that the result equals the typed encoding.
"""

from __future__ import annotations

from vrx.v1 import gateway_pb2

_LEN = 2  # wire type of length-delimited fields
STATE_TAG = bytes([(gateway_pb2.ServerMessage.STATE_FIELD_NUMBER << 3) | _LEN])
EVENT_TAG = bytes([(gateway_pb2.ServerMessage.EVENT_FIELD_NUMBER << 3) | _LEN])
CONTROL_TAG = bytes([(gateway_pb2.ServerMessage.CONTROL_FIELD_NUMBER << 3) | _LEN])


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        byte = n & 0x7F
        n >>= 7
        if n:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def wrap(tag: bytes, payload: bytes) -> bytes:
    """ServerMessage bytes with payload (a serialized message) in the field of tag."""
    return tag + _varint(len(payload)) + payload


_FIXED64 = 1  # wire type of fixed64 fields
SENT_TAG = bytes([(gateway_pb2.ServerMessage.SENT_NS_FIELD_NUMBER << 3) | _FIXED64])


def sent_stamp(now_ns: int) -> bytes:
    """ServerMessage.sent_ns as bytes to append to a wrapped message: a message's fields may come in any order,
    so the stamp of the moment of writing goes on the end of bytes made earlier, with nothing re-encoded."""
    return SENT_TAG + now_ns.to_bytes(8, "little")


def server(**field: object) -> bytes:
    """A ServerMessage with one field set, serialized: server(error=GatewayError(...))."""
    return gateway_pb2.ServerMessage(**field).SerializeToString()  # type: ignore[arg-type]


def error(reason: str, code: int = 0, fatal: bool = False) -> bytes:
    return server(error=gateway_pb2.GatewayError(code=code, reason=reason, fatal=fatal))


# Close codes of the gateway (4000-4999 are the application's).
CLOSE_UNAUTHORIZED = 4401
CLOSE_PROTOCOL = 4400  # the first message was not a Hello, or a message is not a ClientMessage
CLOSE_RATE = 4429  # inputs far above the allowed rate for a second or more
CLOSE_TIMEOUT = 4408  # no Hello in time
CLOSE_SHUTDOWN = 1012  # service restart: reconnect with the resume token
