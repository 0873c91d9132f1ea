"""A fake headset that speaks exactly the browser's protocol: WebSocket frames of the gateway envelope
(gateway.proto), driven by the scripted operator from the states it receives, like the Zenoh fake headset
(vrx_sim.worker.client, whose RemoteScene, EpisodeReport and latency/dropped-frame accounting it reuses).

It is asyncio: one event loop drives many clients (the load benchmark runs all its operators in one process).
Behaviour a browser client must have, and this one has:
- Hello with the operator token (and the resume token after a reconnection), OpenSession, then episodes
  (ControlRequest start/end) with OperatorInput frames at 72 Hz;
- a dropped connection is reconnected (back-off up to reconnect_s) with the resume token; the episode goes on
  when the session was resumed;
- a WORKER_LOST notice ends the running episode (status 'interrupted'); the SessionAssigned that follows names the
  new session, on which the next episode starts.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import websockets
from websockets.asyncio.client import ClientConnection
from websockets.exceptions import ConnectionClosed, InvalidStatus

from vrx.v1 import episode_pb2, gateway_pb2, input_pb2, state_pb2
from vrx_session import eventloop
from vrx_sim.collect import OPERATOR_SEED_OFFSET
from vrx_sim.operators import ScriptedOperator
from vrx_sim.worker import protocol
from vrx_sim.worker.client import (
    FRAME_HZ,
    ClientError,
    EpisodeReport,
    RecordedInputs,
    RemoteScene,
    count_state,
    next_frame,
    played_input,
)
from vrx_sim.world import shared_world

log = logging.getLogger("vrx_session.client")


class Refused(ClientError):
    """The gateway refused: code is the close code of a fatal refusal (4401 for a token), 0 otherwise."""

    def __init__(self, reason: str, code: int = 0) -> None:
        super().__init__(reason)
        self.code = code


@dataclass
class Moves:
    """What happened to the connection's session: reconnections, resumes and reassignments, with timings."""

    reconnects: int = 0
    resumed: int = 0
    fresh_after_reconnect: int = 0
    reassigned: int = 0
    worker_lost_at: list[float] = field(default_factory=list)  # perf_counter of each WORKER_LOST notice
    notices: list[gateway_pb2.Notice] = field(default_factory=list)


class GatewayClient:
    def __init__(
        self,
        url: str,
        token: str,
        frame_hz: float = FRAME_HZ,
        timeout_s: float = 30.0,
        reconnect_s: float = 30.0,
        client_name: str = "vrx-fake-headset",
    ) -> None:
        self.url = url
        self.token = token
        self.frame_hz = frame_hz
        self.timeout_s = timeout_s
        self.reconnect_s = reconnect_s
        self.client_name = client_name
        self.ws: ClientConnection | None = None
        self.welcome: gateway_pb2.Welcome | None = None
        self.assigned: gateway_pb2.SessionAssigned | None = None
        self.seq = 0
        self.moves = Moves()
        self.events: list[episode_pb2.EpisodeEvent] = []
        self.errors: list[gateway_pb2.GatewayError] = []
        self._control_seq = 0
        self._replies: dict[int, asyncio.Future[episode_pb2.ControlReply]] = {}
        self._assigned_evt = asyncio.Event()
        self._state_evt = asyncio.Event()
        self._event_q: asyncio.Queue[episode_pb2.EpisodeEvent] = asyncio.Queue()
        self._latest: state_pb2.SessionState | None = None
        self._report: EpisodeReport | None = None
        self._sent_stamps: dict[int, int] = {}
        self._measured_seq = 0
        self._last_tick = -1
        self._reader: asyncio.Task[None] | None = None
        self._closing = False
        self._connected = asyncio.Event()
        self._fatal: Refused | None = None

    # ---- connection ---------------------------------------------------------------------------------------
    async def connect(self) -> gateway_pb2.Welcome:
        """Connect and authenticate (with the resume token if a session was assigned before)."""
        ws = await websockets.connect(self.url, compression=None, max_size=2**22, open_timeout=self.timeout_s)
        resume = self.assigned.resume_token if self.assigned is not None else ""
        hello = gateway_pb2.Hello(token=self.token, resume_token=resume, client=self.client_name)
        await ws.send(gateway_pb2.ClientMessage(hello=hello).SerializeToString())
        first = gateway_pb2.ServerMessage.FromString(_bytes(await asyncio.wait_for(ws.recv(), self.timeout_s)))
        if first.WhichOneof("body") != "welcome":
            await ws.close()
            err = first.error
            raise Refused(err.reason or f"unexpected first message {first.WhichOneof('body')}", err.code)
        self.ws, self.welcome = ws, first.welcome
        self._connected.set()
        self._reader = asyncio.create_task(self._read(ws))
        return first.welcome

    async def close(self) -> None:
        self._closing = True
        if self.ws is not None:
            await self.ws.close()
        if self._reader is not None:
            self._reader.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._reader

    async def __aenter__(self) -> GatewayClient:
        await self.connect()
        return self

    async def __aexit__(self, *_exc: object) -> None:
        await self.close()

    async def _read(self, ws: ClientConnection) -> None:
        try:
            async for raw in ws:
                self._dispatch(gateway_pb2.ServerMessage.FromString(_bytes(raw)))
        except ConnectionClosed:
            pass
        if self._closing or self._fatal is not None:
            return
        self._connected.clear()
        asyncio.get_running_loop().create_task(self._reconnect())

    async def _reconnect(self) -> None:
        deadline = time.monotonic() + self.reconnect_s
        delay = 0.1
        while not self._closing:
            self._assigned_evt.clear()
            try:
                await self.connect()
                self.moves.reconnects += 1
                await asyncio.wait_for(self._assigned_evt.wait(), self.timeout_s)
                return
            except Refused as exc:
                self._fatal = exc
                return
            except (OSError, TimeoutError, ConnectionClosed, InvalidStatus) as exc:
                if time.monotonic() > deadline:
                    self._fatal = Refused(f"gateway unreachable for {self.reconnect_s:.0f} s: {exc}")
                    return
            await asyncio.sleep(delay)
            delay = min(delay * 2, 1.0)

    def _dispatch(self, msg: gateway_pb2.ServerMessage) -> None:
        kind = msg.WhichOneof("body")
        if kind == "state":
            self._on_state(msg.state, msg.sent_ns)
        elif kind == "event":
            self.events.append(msg.event)
            self._event_q.put_nowait(msg.event)
        elif kind == "control":
            fut = self._replies.pop(msg.control.seq, None)
            if fut is not None and not fut.done():
                fut.set_result(msg.control)
        elif kind == "session":
            a = msg.session
            if self.assigned is not None and a.session_id != self.assigned.session_id:
                if a.reason.startswith("worker lost"):
                    self.moves.reassigned += 1
                elif not a.resumed and a.reason != "opened":
                    self.moves.fresh_after_reconnect += 1
            if a.resumed:
                self.moves.resumed += 1
            self.assigned = a
            self._last_tick = -1  # a gap across a move or an outage is not a dropped frame
            self._assigned_evt.set()
        elif kind == "notice":
            self.moves.notices.append(msg.notice)
            if msg.notice.kind == gateway_pb2.NOTICE_KIND_WORKER_LOST:
                self.moves.worker_lost_at.append(time.perf_counter())
                self._assigned_evt.clear()
        elif kind == "error":
            self.errors.append(msg.error)
            for fut in self._replies.values():  # a refused open or control: wake whoever waits
                if not fut.done():
                    fut.set_exception(Refused(msg.error.reason, msg.error.code))
            if msg.error.fatal:
                self._fatal = Refused(msg.error.reason, msg.error.code)

    def _on_state(self, state: state_pb2.SessionState, relayed_ns: int = 0) -> None:
        now = time.time_ns()
        self._latest = state
        if self._report is not None:
            self._last_tick, self._measured_seq = count_state(
                self._report, state, now, self._last_tick, self._measured_seq, self._sent_stamps, relayed_ns
            )
        self._state_evt.set()

    async def send(self, msg: gateway_pb2.ClientMessage) -> bool:
        """Send if connected (False while reconnecting)."""
        return await self.send_raw(msg.SerializeToString())

    async def send_raw(self, data: bytes | str) -> bool:
        ws = self.ws
        if ws is None or not self._connected.is_set():
            return False
        try:
            await ws.send(data)
        except ConnectionClosed:
            return False
        return True

    def _check(self) -> None:
        if self._fatal is not None:
            raise self._fatal

    # ---- session and control --------------------------------------------------------------------------------
    async def open_session(
        self, task: str, robot: str = "", mode: str = "controller", campaign_id: str = ""
    ) -> gateway_pb2.SessionAssigned:
        if mode not in protocol.MODES:
            raise ValueError(f"unknown control mode {mode!r}; choose one of {', '.join(protocol.MODES)}")
        self._assigned_evt.clear()
        n_errors = len(self.errors)
        req = gateway_pb2.OpenSession(task=task, robot=robot, mode=protocol.MODES[mode], campaign_id=campaign_id)  # type: ignore[arg-type]
        await self.send(gateway_pb2.ClientMessage(open=req))
        deadline = time.monotonic() + self.timeout_s
        while not self._assigned_evt.is_set():
            self._check()
            if len(self.errors) > n_errors:
                raise Refused(self.errors[-1].reason, self.errors[-1].code)
            if time.monotonic() > deadline:
                raise ClientError(f"no session assigned within {self.timeout_s:.0f} s")
            await asyncio.sleep(0.01)
        assert self.assigned is not None
        return self.assigned

    async def control(self, request: episode_pb2.ControlRequest) -> episode_pb2.ControlReply:
        self._check()
        self._control_seq += 1
        request.seq = self._control_seq
        fut: asyncio.Future[episode_pb2.ControlReply] = asyncio.get_running_loop().create_future()
        self._replies[request.seq] = fut
        if not await self.send(gateway_pb2.ClientMessage(control=request)):
            self._replies.pop(request.seq, None)
            raise ClientError("not connected")
        try:
            return await asyncio.wait_for(fut, self.timeout_s)
        except TimeoutError:
            raise ClientError(f"no control reply within {self.timeout_s:.0f} s") from None
        finally:
            self._replies.pop(request.seq, None)

    async def start(
        self, task: str, seed: int, robot: str = "", mode: str = "controller", campaign_id: str = ""
    ) -> episode_pb2.ControlReply:
        start = episode_pb2.StartEpisode(
            task=task,
            seed=seed,
            mode=protocol.MODES[mode],  # type: ignore[arg-type]
            campaign_id=campaign_id,
            robot=robot,
        )
        return await self.control(episode_pb2.ControlRequest(start=start))

    async def end(self, reason: str = "ended by operator") -> episode_pb2.ControlReply:
        return await self.control(episode_pb2.ControlRequest(end=reason))

    async def wait_state(self, timeout_s: float) -> state_pb2.SessionState | None:
        self._state_evt.clear()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._state_evt.wait(), timeout_s)
        return self._latest

    async def wait_session(self, timeout_s: float) -> gateway_pb2.SessionAssigned | None:
        """The current assignment once one is there (after a WORKER_LOST, the new one)."""
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._assigned_evt.wait(), timeout_s)
        return self.assigned if self._assigned_evt.is_set() else None

    # ---- an episode --------------------------------------------------------------------------------------------
    async def run_episode(
        self,
        task: str,
        seed: int,
        robot: str = "panda",
        mode: str = "controller",
        max_wall_s: float = 60.0,
        campaign_id: str = "",
        recorded: RecordedInputs | None = None,
    ) -> EpisodeReport:
        """Start an episode on the current session and drive it with the scripted operator until its outcome
        (or a WORKER_LOST notice: status 'interrupted'; or max_wall_s: then it is ended by a control request).
        With recorded inputs (of the same task and seed), play them back open loop instead (cheap operators)."""
        assert self.assigned is not None, "open a session first"
        session_id = self.assigned.session_id
        scene = RemoteScene(shared_world(robot, task), seed) if recorded is None else None
        self._latest = None
        self._sent_stamps.clear()
        self._measured_seq = self.seq
        self._last_tick = -1
        while not self._event_q.empty():
            self._event_q.get_nowait()
        lost_before = len(self.moves.worker_lost_at)
        reply = await self.start(task, seed, robot, mode, campaign_id)
        if not reply.ok:
            raise ClientError(f"start refused: {reply.error}")
        report = EpisodeReport(session_id, reply.episode_id, task, seed)
        self._report = report
        first = self._latest or await self.wait_state(10.0)
        if first is None:
            raise ClientError(f"no state of session {session_id} within 10 s of the start")
        operator = None
        if scene is not None:
            scene.update(first)
            operator = ScriptedOperator(task, mode, scene.view(), seed + OPERATOR_SEED_OFFSET, first_seq=self.seq + 1)
        first_seq = self.seq + 1
        t_start = time.perf_counter()
        period = 1.0 / self.frame_hz
        outcome: episode_pb2.EpisodeEvent | None = None
        k = 0
        try:
            while True:
                self._check()
                while not self._event_q.empty():
                    ev = self._event_q.get_nowait()
                    if ev.kind in protocol.OUTCOME_KINDS:
                        outcome = ev
                if outcome is not None:
                    break
                if len(self.moves.worker_lost_at) > lost_before:
                    report.status, report.reason = "interrupted", "worker lost"
                    break
                now = time.perf_counter()
                if now - t_start > max_wall_s:
                    with contextlib.suppress(ClientError):
                        await self.end("client: time budget of the episode spent")
                    outcome = await self.wait_outcome(10.0)
                    break
                if operator is None:
                    assert recorded is not None
                    msg: input_pb2.OperatorInput | None = played_input(recorded, k, first_seq + k)
                else:
                    assert scene is not None
                    if (state := self._latest) is not None:
                        scene.update(state)
                    msg = operator.act(k * period)
                if msg is not None:
                    stamp = time.time_ns()
                    msg.stamp_ns = stamp
                    self._sent_stamps[msg.seq] = stamp
                    self.seq = msg.seq
                    if await self.send(gateway_pb2.ClientMessage(input=msg)):
                        report.inputs_sent += 1
                k_next = next_frame(k, t_start, period, time.perf_counter())
                report.frames_skipped += k_next - k - 1
                k = k_next
                delay = t_start + k * period - time.perf_counter()
                if delay > 0:
                    await asyncio.sleep(delay)
        finally:
            report.wall_s = time.perf_counter() - t_start
            if outcome is not None:
                status = {
                    episode_pb2.EVENT_KIND_SUCCEEDED: "succeeded",
                    episode_pb2.EVENT_KIND_FAILED: "failed",
                }.get(outcome.kind, "ended")
                report.status, report.reason = status, outcome.detail
                report.success = status == "succeeded"
            await asyncio.sleep(0.05)  # the last states are in flight behind the outcome
            self._report = None
        return report

    async def wait_outcome(self, timeout_s: float) -> episode_pb2.EpisodeEvent | None:
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                ev = await asyncio.wait_for(self._event_q.get(), left)
            except TimeoutError:
                return None
            if ev.kind in protocol.OUTCOME_KINDS:
                return ev
        return None


def _bytes(raw: str | bytes) -> bytes:
    if isinstance(raw, str):
        raise ClientError("the gateway sent a text frame; it speaks binary protobuf only")
    return raw


async def play(
    url: str, token: str, task: str, episodes: int, seed: int, robot: str, mode: str, max_wall_s: float
) -> list[dict[str, Any]]:
    out = []
    async with GatewayClient(url, token) as client:
        await client.open_session(task, robot, mode)
        for i in range(episodes):
            report = await client.run_episode(task, seed + i, robot, mode, max_wall_s)
            out.append(report.summary())
            print(json.dumps(report.summary()), flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    """`python -m vrx_session.client --url ws://127.0.0.1:8765 --token T`: scripted episodes through the
    gateway, one JSON report per episode on stdout."""
    parser = argparse.ArgumentParser(prog="python -m vrx_session.client", description=main.__doc__)
    parser.add_argument("--url", default="ws://127.0.0.1:8765")
    parser.add_argument("--token", required=True)
    parser.add_argument("--task", default="push", choices=["push", "place", "stack"])
    parser.add_argument("--robot", default="panda")
    parser.add_argument("--mode", default="controller", choices=sorted(protocol.MODES))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=1)
    parser.add_argument("--max-wall-s", type=float, default=60.0)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    try:
        eventloop.run(
            play(args.url, args.token, args.task, args.episodes, args.seed, args.robot, args.mode, args.max_wall_s)
        )
    except ClientError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
