"""The event loop of the gateway and of the browser-protocol clients: uvloop (libuv) or asyncio's own.

Every message of the gateway runs through its event loop (a WebSocket frame read, parsed, published; a state
framed and written), so the loop's own cost per message is part of the gateway's. 20 operators through the gateway
(`vrobotix bench load --via gateway`, four alternating pairs): the service's process took 0.32-0.36 cores on uvloop
against 0.36-0.41 on asyncio's loop, the fake headsets 0.24-0.26 against 0.26-0.30 cores.
"""

from __future__ import annotations

import asyncio
from collections.abc import Coroutine
from typing import Any, Literal, TypeVar

import uvloop

EventLoopKind = Literal["uvloop", "asyncio"]
DEFAULT: EventLoopKind = "uvloop"

T = TypeVar("T")


def new_loop(kind: EventLoopKind = DEFAULT) -> asyncio.AbstractEventLoop:
    """A new event loop of that kind (not set as the thread's current loop)."""
    if kind == "uvloop":
        return uvloop.new_event_loop()
    if kind == "asyncio":
        return asyncio.new_event_loop()
    raise ValueError(f"event loop must be 'uvloop' or 'asyncio', not {kind!r}")


def run(main: Coroutine[Any, Any, T], kind: EventLoopKind = DEFAULT) -> T:
    """asyncio.run on a loop of that kind: runs `main` to its end, then closes the loop."""
    with asyncio.Runner(loop_factory=lambda: new_loop(kind)) as runner:
        return runner.run(main)
