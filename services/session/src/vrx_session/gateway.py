"""The WebSocket gateway (websockets, asyncio): browsers' binary frames <-> the SessionService's sessions.

One connection: Hello (token, optional resume token) -> Welcome, or a GatewayError and close 4401; then
OpenSession -> SessionAssigned; OperatorInput frames are admitted (rate limit, parse, finite and in-range values,
new sequence number) and published on the session's input key; ControlRequest frames are forwarded to the worker
and answered with its ControlReply; states, events and notices flow back. Frames larger than max_message_bytes
close the connection (1009); sustained input far above the rate closes it (4429). Every rejection is counted by
reason. The same HTTP port answers GET /healthz and /metrics.

Outgoing messages are queued per connection from any thread (Zenoh's callbacks) and written on the event loop:
while the connection's socket takes them, they are framed and written at once, every message queued in one socket
write (see Connection.flush: no task switch, no send context per message); a socket that does not keep up hands
the queue to the connection's writer task, which waits on websockets' flow control. A client that cannot keep up
loses states (counted), never events or replies: past STATE_QUEUE_LIMIT queued states the oldest one goes, so
what such a client gets next is the newest state, not one that waited seconds behind the others. Each state
written carries the moment of its writing (ServerMessage.sent_ns, appended to the bytes as they go out): with the
state's own stamps, a client tells the gateway's part of its latency from the network's and its own.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
from collections import deque
from http import HTTPStatus
from typing import Any

import websockets
from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response
from websockets.protocol import State

from vrx.v1 import gateway_pb2
from vrx_session import envelope, limits
from vrx_session.auth import Operator, TokenRefused
from vrx_session.resume import ResumeRefused
from vrx_session.service import Binding, SessionRefused, SessionService
from vrx_session.service import Request as SessionRequest

log = logging.getLogger("vrx_session.gateway")

# States one connection may have queued (160 ms of them at 100 Hz) beyond what its socket holds: past it the
# oldest queued state is dropped. A teleoperating client wants the latest state: at 256 queued (2.6 s) and the
# newest dropped, a client that fell behind saw seconds-old states until its queue drained.
STATE_QUEUE_LIMIT = 16
WRITE_BUFFER_LIMIT = 64 * 1024  # bytes a socket may hold unsent before its queue waits on flow control instead


class Waker:
    """Wakes the writers of connections with queued messages, one event-loop wake-up for all of them: a worker
    publishes the states of all its sessions back to back, so one wake-up serves a burst of connections."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self._dirty: list[Connection] = []
        self._lock = threading.Lock()
        self._scheduled = False

    def mark(self, conn: Connection) -> None:
        with self._lock:
            self._dirty.append(conn)
            if self._scheduled:
                return
            self._scheduled = True
        self.loop.call_soon_threadsafe(self._flush)

    def _flush(self) -> None:
        with self._lock:
            batch, self._dirty = self._dirty, []
            self._scheduled = False
        for conn in batch:
            conn.flush()


class Connection:
    """One client's outgoing queue and current binding (the service's Sink)."""

    def __init__(self, ws: ServerConnection, waker: Waker, service: SessionService) -> None:
        self.ws = ws
        self.waker = waker
        self.service = service
        self.binding: Binding | None = None
        self.operator: Operator | None = None
        self.closed = False
        self._out: deque[tuple[bytes, bool]] = deque()  # (message, droppable: a state)
        self._states = 0  # the droppable messages in _out
        self._lock = threading.Lock()
        self._wake = asyncio.Event()
        self._scheduled = False  # a flush is due (the waker has this connection)
        self._writing = False  # the writer task owns the queue until it has caught up

    # ---- Sink -----------------------------------------------------------------------------------------------
    def push(self, data: bytes, droppable: bool = False) -> None:
        with self._lock:
            if self.closed:
                return
            if droppable:
                if self._states >= STATE_QUEUE_LIMIT:
                    self._drop_oldest_state()
                self._states += 1
            self._out.append((data, droppable))
            if self._scheduled:
                return
            self._scheduled = True
        self.waker.mark(self)

    def _drop_oldest_state(self) -> None:
        """Drops the oldest queued state (the lock held); events and replies before it stay, in order."""
        for i, (_, droppable) in enumerate(self._out):
            if droppable:
                del self._out[i]
                self._states -= 1
                self.service.metrics.states_dropped.inc()
                return

    def _take(self) -> list[tuple[bytes, bool]]:
        """Everything queued, in order, each with whether it is a state (stamped as it is written), the queue
        emptied (the lock held)."""
        batch = list(self._out)
        self._out.clear()
        self._states = 0
        return batch

    def rebind(self, binding: Binding | None) -> None:
        self.binding = binding
        if binding is not None and self.closed:  # reassigned while the client left: nobody will use it
            self.service.detach(binding, close_on_worker=True)

    # ---- writing (on the event loop) ------------------------------------------------------------------------
    def flush(self) -> None:
        """Write what is queued now when the socket takes it; otherwise the writer task writes it, and goes on
        writing what is queued until it has caught up (meanwhile no flush comes: _scheduled stays set)."""
        ws = self.ws
        protocol, transport = getattr(ws, "protocol", None), getattr(ws, "transport", None)
        if (
            protocol is None
            or transport is None
            or protocol.state is not State.OPEN
            or transport.is_closing()
            or transport.get_write_buffer_size() > WRITE_BUFFER_LIMIT
        ):
            self._writing = True  # closing, or a client slower than its states: websockets' own path
            self._wake.set()
            return
        with self._lock:
            batch = self._take()
            self._scheduled = False
        stamp = envelope.sent_stamp(time.time_ns())
        for data, is_state in batch:
            protocol.send_binary(data + stamp if is_state else data)  # frames it (the protocol checks its state)
        transport.write(b"".join(protocol.data_to_send()))  # only these frames: websockets flushes after each event

    async def writer(self) -> None:
        while True:
            await self._wake.wait()
            self._wake.clear()
            while True:
                with self._lock:
                    if not self._out:
                        self._writing = False  # caught up: flush writes directly again
                        self._scheduled = False
                        break
                    batch = self._take()
                for data, is_state in batch:
                    await self.ws.send(data + envelope.sent_stamp(time.time_ns()) if is_state else data)


class Gateway:
    def __init__(self, service: SessionService) -> None:
        self.service = service
        self.settings = service.settings
        self.metrics = service.metrics
        self.connections: set[Connection] = set()
        self.started = time.time()
        self.server: Server | None = None
        self.waker: Waker | None = None

    async def start(self, host: str | None = None, port: int | None = None) -> Server:
        s = self.settings
        self.server = await serve(
            self.handle,
            host or s.host,
            s.port if port is None else port,
            max_size=s.max_message_bytes,
            compression=None,
            process_request=self.http,
            max_queue=64,
        )
        return self.server

    @property
    def port(self) -> int:
        assert self.server is not None
        return int(next(iter(self.server.sockets)).getsockname()[1])

    async def shutdown(self) -> None:
        """Close every connection with 1012 (service restart: reconnect and resume), then the server."""
        for conn in list(self.connections):
            await conn.ws.close(envelope.CLOSE_SHUTDOWN, "session service restarting: reconnect and resume")
        if self.server is not None:
            self.server.close()
            await self.server.wait_closed()

    # ---- HTTP: health and metrics ---------------------------------------------------------------------------
    def health(self) -> dict[str, Any]:
        return {
            "status": "ok",
            "workers": len(self.service.directory.live()),
            "sessions": len(self.service.bindings),
            "connections": len(self.connections),
            "uptime_s": round(time.time() - self.started, 1),
        }

    def http(self, connection: ServerConnection, request: Request) -> Response | None:
        path = request.path.split("?")[0]
        if path == "/healthz":
            body, ctype = json.dumps(self.health()).encode(), "application/json"
        elif path == "/metrics":
            body, ctype = self.metrics.render(), "text/plain; version=0.0.4; charset=utf-8"
        elif request.headers.get("Upgrade", "").lower() != "websocket":
            return connection.respond(HTTPStatus.NOT_FOUND, "not found: use a WebSocket, /healthz or /metrics\n")
        else:
            return None
        headers = Headers([("Content-Type", ctype), ("Content-Length", str(len(body)))])
        return Response(200, "OK", headers, body)

    # ---- one connection ---------------------------------------------------------------------------------------
    def _reject(self, conn: Connection, reason: str, seen: dict[str, float], detail: str = "") -> None:
        """Count a rejected message; tell the client at most once a second per reason."""
        self.metrics.rejected.labels(reason).inc()
        now = time.monotonic()
        if now - seen.get(reason, -10.0) >= 1.0:
            seen[reason] = now
            notice = gateway_pb2.Notice(
                kind=gateway_pb2.NOTICE_KIND_INPUT_DROPPED, detail=f"{reason}{': ' + detail if detail else ''}", count=1
            )
            conn.push(envelope.server(notice=notice))

    async def _fatal(self, conn: Connection, code: int, reason: str) -> None:
        await conn.ws.send(envelope.error(reason, code=code, fatal=True))
        await conn.ws.close(code, reason[:120])

    async def handle(self, ws: ServerConnection) -> None:
        if self.waker is None:
            self.waker = Waker(asyncio.get_running_loop())
        conn = Connection(ws, self.waker, self.service)
        self.connections.add(conn)
        self.metrics.connections.inc()
        writer = asyncio.create_task(conn.writer())
        clean = False
        try:
            clean = await self._serve(conn)
        except ConnectionClosed as exc:
            if exc.sent is not None and exc.sent.code == 1009:
                self.metrics.rejected.labels(limits.OVERSIZED).inc()
                log.warning("oversized message: connection closed", extra={"operator_id": _op(conn)})
            clean = exc.rcvd is not None and exc.rcvd.code in (1000, 1001)
        finally:
            with conn._lock:
                conn.closed = True
            self.connections.discard(conn)
            self.metrics.connections.dec()
            writer.cancel()
            binding = conn.binding
            if binding is not None:
                await asyncio.to_thread(self.service.detach, binding, clean)
            log.info("connection closed", extra={"operator_id": _op(conn), "clean": clean})

    async def _serve(self, conn: Connection) -> bool:
        ws, service, s = conn.ws, self.service, self.settings
        try:
            first = await asyncio.wait_for(ws.recv(), s.hello_timeout_s)
        except TimeoutError:
            await self._fatal(conn, envelope.CLOSE_TIMEOUT, f"no Hello within {s.hello_timeout_s:.0f} s")
            return False
        hello = _parse(first)
        if hello is None or hello.WhichOneof("body") != "hello":
            self.metrics.rejected.labels(limits.MALFORMED).inc()
            await self._fatal(conn, envelope.CLOSE_PROTOCOL, "the first message must be a ClientMessage with hello")
            return False
        try:
            operator = await asyncio.to_thread(service.authenticate, hello.hello.token)
        except TokenRefused as exc:
            log.info("token refused", extra={"reason": exc.reason})
            await self._fatal(conn, envelope.CLOSE_UNAUTHORIZED, str(exc))
            return False
        conn.operator = operator
        conn.push(
            envelope.server(
                welcome=gateway_pb2.Welcome(operator_id=operator.id, role=operator.role, name=operator.name)
            )
        )
        if hello.hello.resume_token:
            try:
                back, resumed = await asyncio.to_thread(service.resume, operator, hello.hello.resume_token, conn)
            except (ResumeRefused, SessionRefused) as exc:
                conn.push(envelope.error(f"cannot resume: {exc}"))
            else:
                conn.rebind(back)
                conn.push(envelope.server(session=back.assigned(resumed, "resumed" if resumed else "session gone")))
        bucket = limits.TokenBucket(s.inputs_per_s, s.input_burst)
        check = limits.InputCheck()
        seen: dict[str, float] = {}
        metrics, pub_count = self.metrics, self.metrics.inputs
        async for raw in ws:
            if not bucket.take():
                self._reject(conn, limits.RATE, seen)
                if bucket.abusive():
                    await self._fatal(conn, envelope.CLOSE_RATE, f"more than {2 * s.inputs_per_s:.0f} messages/s")
                    return False
                continue
            msg = _parse(raw)
            if msg is None:
                self._reject(conn, limits.MALFORMED, seen, "not a ClientMessage")
                continue
            kind = msg.WhichOneof("body")
            if kind == "input":
                binding = conn.binding
                if binding is None or binding.input_pub is None:
                    self._reject(conn, limits.NO_SESSION, seen, "open a session first")
                    continue
                reason = check.admit(msg.input)
                if reason is not None:
                    self._reject(conn, reason, seen, f"seq {msg.input.seq}")
                    continue
                if not binding.put_input(msg.input.SerializeToString()):
                    # Its worker was lost just now: the service undeclared the session's publisher on another
                    # thread. The connection carries on; the WORKER_LOST notice and the new session follow.
                    self._reject(conn, limits.NO_SESSION, seen, "the session's worker is gone")
                    continue
                pub_count.inc()
            elif kind == "control":
                binding = conn.binding
                if binding is None:
                    self._reject(conn, limits.NO_SESSION, seen, "open a session first")
                    continue
                conn.push(await asyncio.to_thread(service.control, binding, msg.control))
            elif kind == "open":
                await self._open(conn, operator, msg.open)
            else:
                metrics.rejected.labels(limits.MALFORMED).inc()
                conn.push(envelope.error("hello is only valid as the first message"))
        return True

    async def _open(self, conn: Connection, operator: Operator, req: gateway_pb2.OpenSession) -> None:
        request = SessionRequest(req.robot or self.settings.default_robot, req.task, int(req.mode), req.campaign_id)
        old = conn.binding
        if old is not None:  # a new request replaces the session this connection had
            conn.rebind(None)
            await asyncio.to_thread(self.service.detach, old, True)
        try:
            binding = await asyncio.to_thread(self.service.open, operator, request, conn)
        except SessionRefused as exc:
            conn.push(envelope.error(str(exc)))
            return
        conn.rebind(binding)
        conn.push(envelope.server(session=binding.assigned(False, "opened")))


def _parse(raw: str | bytes) -> gateway_pb2.ClientMessage | None:
    if isinstance(raw, str):
        return None
    try:
        return gateway_pb2.ClientMessage.FromString(raw)
    except Exception:  # DecodeError and whatever a garbled buffer raises
        return None


def _op(conn: Connection) -> str | None:
    return conn.operator.id if conn.operator else None


__all__ = ["Connection", "Gateway", "websockets"]
