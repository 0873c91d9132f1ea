"""The gateway end to end on this machine: real embedded Zenoh router, real WebSocket connections, a real
sim-worker runtime (in this process) behind it, and the gateway fake headset."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import struct
import threading
import time
from collections import Counter
from collections.abc import AsyncIterator, Callable
from typing import Any

import httpx
import pytest
import uvloop
import websockets
from websockets.asyncio.client import ClientConnection
from websockets.exceptions import ConnectionClosed

from vrx.v1 import common_pb2, gateway_pb2, input_pb2
from vrx_session import envelope, limits
from vrx_session.auth import Operator
from vrx_session.client import GatewayClient, Refused
from vrx_session.gateway import STATE_QUEUE_LIMIT, Connection, Waker
from vrx_session.service import Request
from vrx_session.stack import wait_for

WAIT_S = 30.0


def rejected(service: Any, reason: str) -> float:
    return service.app.service.metrics.value("vrx_session_rejected_messages_total", reason=reason)


def good_input(seq: int) -> gateway_pb2.ClientMessage:
    head = common_pb2.Pose(position=common_pb2.Vec3(z=1.2), orientation=common_pb2.Quat(w=1))
    return gateway_pb2.ClientMessage(input=input_pb2.OperatorInput(seq=seq, stamp_ns=seq, head=head))


def test_unknown_and_expired_tokens_get_a_clear_refusal_and_no_session(
    service: Any, make_worker: Callable[..., Any]
) -> None:
    worker = make_worker(service.zenoh_endpoint, "gw-auth")
    expired = service.tokens.add("op-old", expires_at=1.0)

    async def scenario() -> None:
        for token, reason in (("nope", "unknown token"), (expired, "expired")):
            client = GatewayClient(service.url, token, timeout_s=WAIT_S)
            with pytest.raises(Refused, match=reason) as refused:
                await client.connect()
            assert refused.value.code == 4401
        # the raw protocol: the refusal is a fatal GatewayError, then the close code and reason
        async with websockets.connect(service.url) as ws:
            await ws.send(gateway_pb2.ClientMessage(hello=gateway_pb2.Hello(token="nope")).SerializeToString())
            msg = gateway_pb2.ServerMessage.FromString(await ws.recv())  # type: ignore[arg-type]
            assert msg.error.fatal and msg.error.code == 4401 and "unknown token" in msg.error.reason
            with pytest.raises(ConnectionClosed) as closed:
                await ws.recv()
            assert closed.value.rcvd is not None and closed.value.rcvd.code == 4401

    asyncio.run(scenario())
    assert not service.app.service.bindings and not worker.runtime.sessions
    assert service.app.service.metrics.value("vrx_session_refusals_total", reason="token_expired") == 1


def test_bad_inputs_are_rejected_and_counted_while_sessions_carry_on(
    service: Any, make_worker: Callable[..., Any]
) -> None:
    worker = make_worker(service.zenoh_endpoint, "gw-bad")
    wait_for("the worker to be live", lambda: service.app.service.directory.is_live("gw-bad"), WAIT_S)
    token = service.tokens.add("op-1")
    other_token = service.tokens.add("op-2")

    async def scenario() -> None:
        async with (
            GatewayClient(service.url, token, timeout_s=WAIT_S) as a,
            GatewayClient(service.url, other_token, timeout_s=WAIT_S) as b,
        ):
            assigned = await a.open_session("push")
            assert assigned.worker_id == "gw-bad" and assigned.resume_token and not assigned.resumed
            await b.open_session("push")
            for c in (a, b):
                assert (await c.start("push", seed=1)).ok
            hosted = worker.runtime.sessions[assigned.session_id]
            assert await a.send(good_input(1))
            await a.send_raw(b"\xff\xff\xff")  # not a ClientMessage
            await a.send_raw("text frame")  # the gateway speaks binary only
            nan = good_input(2)
            nan.input.head.position.x = math.nan
            await a.send(nan)
            await a.send(good_input(1))  # replayed
            far = good_input(3)
            far.input.head.position.y = 1e3
            await a.send(far)
            assert await a.send(good_input(4))
            for _ in range(200):
                st = await a.wait_state(1.0)
                if st is not None and st.input_seq == 4:
                    break
            assert st is not None and st.input_seq == 4  # the session carries on
            b_tick = (await b.wait_state(WAIT_S)).tick  # type: ignore[union-attr]
            await asyncio.sleep(0.3)
            assert (await b.wait_state(WAIT_S)).tick > b_tick + 10  # type: ignore[union-attr]
            kinds = {n.detail.split(":")[0] for n in a.moves.notices}
            assert {"malformed", "non_finite", "replayed", "out_of_range"} <= kinds
            assert hosted.accepted == 2 and hosted.malformed == 0  # nothing bad reached the worker
            # oversized: the connection is closed with 1009, the other client goes on
            big = gateway_pb2.ClientMessage(input=input_pb2.OperatorInput(seq=5, stamp_ns=1))
            big.input.head.position.x = 0.0
            raw = big.SerializeToString() + b"\x00" * (70 * 1024)
            ws = a.ws
            assert ws is not None
            await a.send_raw(raw)
            await asyncio.wait_for(ws.wait_closed(), WAIT_S)
            assert ws.close_code == 1009
            for _ in range(int(WAIT_S * 10)):  # the client reconnects with its resume token: the same session
                if a.moves.resumed:
                    break
                await asyncio.sleep(0.1)
            assert a.moves.resumed == 1 and a.assigned is not None and a.assigned.session_id == assigned.session_id
            assert a.assigned.resumed and a.assigned.reason == "resumed"
            b_tick = (await b.wait_state(WAIT_S)).tick  # type: ignore[union-attr]
            await asyncio.sleep(0.3)
            assert (await b.wait_state(WAIT_S)).tick > b_tick + 10  # type: ignore[union-attr]

    asyncio.run(scenario())
    for reason in (limits.MALFORMED, limits.NON_FINITE, limits.REPLAYED, limits.OUT_OF_RANGE, limits.OVERSIZED):
        assert rejected(service, reason) >= 1, reason
    assert rejected(service, limits.MALFORMED) == 2


def test_an_input_racing_its_sessions_undeclared_publisher_is_rejected_and_the_connection_carries_on(
    service: Any, make_worker: Callable[..., Any]
) -> None:
    """When a worker is lost, the service undeclares the session's input publisher on another thread; an input
    the event loop puts in that moment used to raise out of the connection handler, and the operator's connection
    (and the WORKER_LOST notice on its way) went with it."""
    make_worker(service.zenoh_endpoint, "gw-race")
    wait_for("the worker to be live", lambda: service.app.service.directory.is_live("gw-race"), WAIT_S)
    token = service.tokens.add("op-race")

    async def scenario() -> None:
        async with GatewayClient(service.url, token, timeout_s=WAIT_S) as a:
            assigned = await a.open_session("push")
            assert (await a.start("push", seed=1)).ok
            binding = service.app.service.bindings[assigned.session_id]
            binding.input_pub.undeclare()  # where a detach on another thread has got to
            ws = a.ws
            assert ws is not None and await a.send(good_input(1))
            for _ in range(int(WAIT_S * 10)):
                if any(n.detail.startswith(limits.NO_SESSION) for n in a.moves.notices):
                    break
                await asyncio.sleep(0.1)
            assert any(n.detail.startswith(limits.NO_SESSION) for n in a.moves.notices)
            assert (await a.end("test over")).ok  # the same connection still carries control
            assert a.ws is ws and ws.close_code is None

    asyncio.run(scenario())
    assert rejected(service, limits.NO_SESSION) >= 1


def test_input_floods_are_dropped_then_the_connection_is_closed(service: Any, make_worker: Callable[..., Any]) -> None:
    make_worker(service.zenoh_endpoint, "gw-rate")
    wait_for("the worker to be live", lambda: service.app.service.directory.is_live("gw-rate"), WAIT_S)
    token = service.tokens.add("op-flood")

    async def scenario() -> int:
        async with GatewayClient(service.url, token, timeout_s=WAIT_S) as c:
            await c.open_session("push")
            ws = c.ws
            assert ws is not None
            with contextlib.suppress(ConnectionClosed):
                for seq in range(1, 5000):
                    await ws.send(good_input(seq).SerializeToString())
            await asyncio.wait_for(ws.wait_closed(), WAIT_S)
            assert ws.close_reason is not None and "messages/s" in ws.close_reason
            return ws.close_code or 0

    assert asyncio.run(scenario()) == 4429
    assert rejected(service, limits.RATE) > 100
    assert service.app.service.metrics.value("vrx_session_inputs_forwarded_total") <= 150  # about the burst


@contextlib.asynccontextmanager
async def _gateway_connection(service: Any) -> AsyncIterator[tuple[Connection, ClientConnection]]:
    """One gateway Connection (its writer task running) on a real socket, and a client of it that reads only when
    told to (websockets buffers at most 4 messages ahead of it)."""
    accepted: asyncio.Queue[Connection] = asyncio.Queue()
    waker = Waker(asyncio.get_running_loop())

    async def handler(ws: Any) -> None:
        conn = Connection(ws, waker, service.app.service)
        writer = asyncio.create_task(conn.writer())
        await accepted.put(conn)
        await ws.wait_closed()
        writer.cancel()

    async with websockets.serve(handler, "127.0.0.1", 0, compression=None) as server:
        port = next(iter(server.sockets)).getsockname()[1]
        async with websockets.connect(f"ws://127.0.0.1:{port}", compression=None, max_queue=4) as client:
            yield await asyncio.wait_for(accepted.get(), WAIT_S), client


def test_a_client_that_stops_reading_loses_states_never_events_and_then_gets_the_rest_in_order(service: Any) -> None:
    """The gateway's outgoing path on a real socket: written at once while the socket takes it, through the writer
    task (websockets' flow control) while it does not, states dropped beyond the queue's limit, events never."""
    metrics = service.app.service.metrics
    dropped_before = metrics.value("vrx_session_states_dropped_total")
    big = bytes(64 * 1024)  # the socket's buffers (a few MB on loopback) fill after some hundred of these

    def message(i: int, droppable: bool) -> bytes:
        return struct.pack("<I?", i, droppable) + big

    async def scenario() -> None:
        async with _gateway_connection(service) as (conn, client):
            conn.push(message(0, False))
            assert (await asyncio.wait_for(client.recv(), WAIT_S))[:4] == struct.pack("<I", 0)
            assert not conn._writing  # written at once: no writer task involved

            def produce() -> None:  # from another thread, as Zenoh's callbacks push; on while the client reads
                for i in range(1, 1201):
                    conn.push(message(i, droppable=i % 10 != 0), droppable=i % 10 != 0)
                    if i > 600:
                        time.sleep(0.001)

            producer = asyncio.create_task(asyncio.to_thread(produce))
            await asyncio.wait_for(  # the client reads nothing meanwhile, until its states are dropped and
                _until(  # the socket stopped taking them: the writer task waits on flow control
                    lambda: metrics.value("vrx_session_states_dropped_total") > dropped_before and conn._writing
                ),
                WAIT_S,
            )
            got: list[tuple[int, bool]] = []
            while not got or got[-1][0] < 1200:
                raw = await asyncio.wait_for(client.recv(), WAIT_S)
                assert isinstance(raw, bytes)
                number, droppable = struct.unpack("<I?", raw[:5])
                # a state goes out with the moment of its writing appended (ServerMessage.sent_ns), nothing else
                stamp = raw[5 + len(big) :]
                assert len(stamp) == (9 if droppable else 0) and stamp[:1] == envelope.SENT_TAG[: len(stamp)]
                if droppable:
                    assert abs(int.from_bytes(stamp[1:], "little") - time.time_ns()) < 60e9
                got.append((number, droppable))
            await producer
            dropped = int(metrics.value("vrx_session_states_dropped_total") - dropped_before)
            assert len(got) == 1200 - dropped
            numbers = [i for i, _ in got]
            assert numbers == sorted(numbers) and len(set(numbers)) == len(numbers)  # in order, once each
            assert {i for i, droppable in got if not droppable} == set(range(10, 1201, 10))  # every event
            await asyncio.wait_for(_until(lambda: not conn._writing), WAIT_S)  # caught up: direct again
            conn.push(message(1201, False))
            assert (await asyncio.wait_for(client.recv(), WAIT_S))[:4] == struct.pack("<I", 1201)

    asyncio.run(scenario())


def test_a_client_that_fell_behind_gets_the_newest_states_next_not_seconds_of_old_ones(service: Any) -> None:
    """Past STATE_QUEUE_LIMIT queued states the oldest goes: after what its socket already held, a client that
    stopped reading gets the newest states (dropping the newest instead, it never got the last one)."""
    metrics = service.app.service.metrics
    dropped_before = metrics.value("vrx_session_states_dropped_total")
    big = bytes(64 * 1024)

    async def scenario() -> list[int]:
        async with _gateway_connection(service) as (conn, client):

            def produce() -> None:  # 500 states while the client reads nothing (its socket fills)
                for i in range(1, 501):
                    conn.push(struct.pack("<I", i) + big, droppable=True)

            await asyncio.to_thread(produce)
            got: list[int] = []
            while not got or got[-1] < 500:
                raw = await asyncio.wait_for(client.recv(), WAIT_S)
                assert isinstance(raw, bytes)
                got.append(struct.unpack("<I", raw[:4])[0])
            return got

    got = asyncio.run(scenario())
    assert got == sorted(set(got))  # in order, once each
    assert got[-STATE_QUEUE_LIMIT:] == list(range(501 - STATE_QUEUE_LIMIT, 501))  # the newest, after the socket's
    assert metrics.value("vrx_session_states_dropped_total") - dropped_before == 500 - len(got) > 0


async def _until(done: Callable[[], bool]) -> None:
    while not done():
        await asyncio.sleep(0.01)


@pytest.mark.parametrize("service", ["uvloop", "asyncio"], indirect=True)
def test_no_worker_is_a_clear_refusal_and_health_and_metrics_answer(service: Any) -> None:
    assert isinstance(service.thread.loop, uvloop.Loop) == (service.app.settings.event_loop == "uvloop")
    token = service.tokens.add("op-alone")

    async def scenario() -> None:
        async with GatewayClient(service.url, token, timeout_s=WAIT_S) as c:
            with pytest.raises(Refused, match="no sim-worker is running"):
                await c.open_session("push")
            with pytest.raises(Refused, match="unknown task"):
                await c.open_session("juggle")

    asyncio.run(scenario())
    health = httpx.get(f"{service.http}/healthz", timeout=WAIT_S)
    assert health.status_code == 200 and json.loads(health.text)["status"] == "ok"
    metrics = httpx.get(f"{service.http}/metrics", timeout=WAIT_S).text
    assert 'vrx_session_refusals_total{reason="no_worker"} 1.0' in metrics
    assert "vrx_session_connections 0.0" in metrics
    assert httpx.get(f"{service.http}/other", timeout=WAIT_S).status_code == 404


def test_a_resume_token_of_a_closed_session_gets_a_fresh_session_and_a_forged_one_is_refused(
    service: Any, make_worker: Callable[..., Any]
) -> None:
    worker = make_worker(service.zenoh_endpoint, "gw-resume")
    wait_for("the worker to be live", lambda: service.app.service.directory.is_live("gw-resume"), WAIT_S)
    token = service.tokens.add("op-back")

    async def scenario() -> tuple[Any, Any, list[str]]:
        async with GatewayClient(service.url, token, timeout_s=WAIT_S) as c:
            first = await c.open_session("push")
        # a clean close ended the session on the worker: the token now names a session that is gone
        wait_for("the session to close on the worker", lambda: not worker.runtime.sessions, WAIT_S)
        later = GatewayClient(service.url, token, timeout_s=WAIT_S)
        later.assigned = first
        await later.connect()
        again = await later.wait_session(WAIT_S)
        await later.close()
        forged = GatewayClient(service.url, token, timeout_s=WAIT_S)
        forged.assigned = gateway_pb2.SessionAssigned(session_id="x", resume_token=first.resume_token + "x")
        await forged.connect()
        await asyncio.sleep(0.5)
        await forged.close()
        return first, again, [e.reason for e in forged.errors]

    first, again, errors = asyncio.run(scenario())
    assert again is not None and again.session_id != first.session_id and not again.resumed
    assert again.reason == "session gone" and again.worker_id == "gw-resume" and again.task == "push"
    assert any("cannot resume" in e and "not one this service issued" in e for e in errors), errors


class _Discard:
    """A sink for sessions opened straight on the service (no connection behind them)."""

    def push(self, data: bytes, droppable: bool = False) -> None:
        pass

    def rebind(self, binding: Any) -> None:
        pass


def test_requests_at_the_same_moment_open_side_by_side_and_spread_over_the_workers(
    service: Any, make_worker: Callable[..., Any]
) -> None:
    """Only the choice of a worker is serialized, and the sessions being opened count against their worker: eight
    requests at once split over two idle workers as eight one after another would (the loads each asked for
    before any open answered say 0 and 0)."""
    workers = ("sp-a", "sp-b")
    for wid in workers:
        make_worker(service.zenoh_endpoint, wid, capacity=8)
    svc = service.app.service

    def ready() -> bool:
        return {ld.worker_id for ld in svc.directory.loads() if "panda/push" in ld.scenes} == set(workers)

    wait_for("both workers with their scene", ready, WAIT_S)
    together = threading.Barrier(8)
    opened: list[Any] = []
    failed: list[BaseException] = []

    def request(k: int) -> None:
        together.wait(WAIT_S)
        try:
            opened.append(
                svc.open(Operator(f"op-{k}", "operator", f"op-{k}"), Request("panda", "push", 0, ""), _Discard())
            )
        except BaseException as exc:  # reported below
            failed.append(exc)

    threads = [threading.Thread(target=request, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(WAIT_S)
    try:
        assert not failed and len(opened) == 8
        per_worker = Counter(b.worker_id for b in opened)
        assert sorted(per_worker.values()) in ([4, 4], [3, 5]), per_worker  # all eight on one without reservations
        assert not svc.reservations.pending(svc.reservations.clock())  # every open answered: nothing in flight
    finally:
        for binding in opened:
            svc.detach(binding, close_on_worker=True)
