"""A fake headset that speaks Zenoh to a worker directly: open a session, start an episode, drive it with the
scripted operator at 72 Hz in real time, receive states, measure latency and dropped frames.

What the operator sees (its SceneView) comes only from the received SessionState, mapped onto a copy of the
world compiled locally with vrx_sim.world.shared_world(robot, task) (the same code compiles the same scene,
so body and site ids agree; the client checks the body count):
- cube: the pose of the task's cube body in body_pos;
- tcp: the tool-centre site, placed from its body's received pose and the site offset of the local model
  (site_xpos as MuJoCo computes it);
- target: the task's target for the seed, from the local task's reset(seed) (the same seeded draw the worker
  makes; it is not in the state);
- grasped: the task's own grasp detection, carried in SessionState.grasped.

Inputs are stamped with the client's wall clock (time.time_ns) at sending; the worker echoes the stamp of the
input it applied in each state, so latency = receive time - echoed stamp, counted once per input (the first
state that applied it): it includes the wait for the next tick (up to 10 ms), the tick and both transports.
Dropped frames are gaps in the state tick numbers of an episode. The operator runs on the client's wall clock
since the episode started, as a person would.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import queue
import sys
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import mujoco
import numpy as np
import zenoh

from vrx.v1 import episode_pb2, input_pb2, state_pb2
from vrx_schemas import keys
from vrx_sim.collect import OPERATOR_SEED_OFFSET, scripted_operator
from vrx_sim.operators import SceneView, ScriptedOperator
from vrx_sim.quantiles import percentile
from vrx_sim.session import SimSession
from vrx_sim.worker import cpu, protocol
from vrx_sim.worker.render import body_poses, site_position
from vrx_sim.worker.scheduler import DeadlineScheduler, TickInfo
from vrx_sim.worker.settings import ZenohSettings
from vrx_sim.world import World, shared_world

log = logging.getLogger("vrx_sim.worker.client")

FRAME_HZ = 72.0


class ClientError(RuntimeError):
    """The worker refused a request or did not answer."""


@dataclass
class EpisodeReport:
    session_id: str
    episode_id: str
    task: str
    seed: int
    status: str = ""  # succeeded / failed / ended; "" if no outcome arrived
    reason: str = ""
    success: bool = False
    states: int = 0
    inputs_sent: int = 0
    dropped_frames: int = 0
    # The headset's own frames it missed: its process was behind its frame clock by a frame or more (a headset's
    # frame loop, like WebXR's, skips a frame it missed instead of sending it late in a burst); no input for them.
    frames_skipped: int = 0
    last_tick: int = 0
    wall_s: float = 0.0
    latency_ms: list[float] = field(default_factory=list, repr=False)
    # Of each latency, the leg from the state's making (its worker stamp) to its arrival: the way back
    # (the worker's sending, the network, this client's receiving). Both ends' wall clocks: one machine's only.
    return_ms: list[float] = field(default_factory=list, repr=False)
    # Through the gateway, the first part of that way back: from the state's making to the gateway's writing it to
    # this client's socket (ServerMessage.sent_ns); the rest is the socket and this client's receiving.
    relay_ms: list[float] = field(default_factory=list, repr=False)

    def latency(self, q: float) -> float:
        return percentile(self.latency_ms, q)

    def summary(self) -> dict[str, Any]:
        out = {k: v for k, v in asdict(self).items() if k not in ("latency_ms", "return_ms")}
        out |= {
            "latency_samples": len(self.latency_ms),
            "latency_p50_ms": round(self.latency(50), 3),
            "latency_p95_ms": round(self.latency(95), 3),
            "latency_max_ms": round(max(self.latency_ms), 3) if self.latency_ms else math.nan,
        }
        return out


class RemoteScene:
    """The scene as the operator sees it: poses from the latest SessionState on the local model's ids."""

    def __init__(self, world: World, seed: int) -> None:
        model = world.model
        self.model = model
        task = world.new_task()
        task.reset(model, mujoco.MjData(model), seed)
        self._target = task.target.copy()
        self.cube_body = int(model.body(task.cube_name).id)
        self.site = world.index.ee_site
        self.pos = np.zeros((model.nbody, 3))
        self.quat = np.tile([1.0, 0.0, 0.0, 0.0], (model.nbody, 1))
        self._grasped = False

    def update(self, state: state_pb2.SessionState) -> None:
        self.pos, self.quat = body_poses(state, self.model.nbody)
        self._grasped = state.grasped

    def tcp(self) -> np.ndarray:
        return site_position(self.model, self.site, self.pos, self.quat)

    def cube(self) -> np.ndarray:
        return self.pos[self.cube_body].copy()

    def target(self) -> np.ndarray:
        return self._target.copy()

    def grasped(self) -> bool:
        return self._grasped

    def view(self) -> SceneView:
        return SceneView(tcp=self.tcp, cube=self.cube, target=self.target, grasped=self.grasped)


@dataclass(frozen=True)
class RecordedInputs:
    """The inputs the scripted operator of (task, seed, mode) sent, one per headset frame, from an offline run
    of the same scene (vrx_sim.collect's loop, no file written). Played back open loop, they make a fake headset
    that costs a serialization per frame instead of a scene mirror and an operator model: the load benchmark's
    cheap operators. The worker simulates the same seeded scene, so the episode unfolds about as it did offline
    (inputs land on slightly different ticks in real time; the outcome can differ)."""

    task: str
    seed: int
    mode: str
    robot: str
    frames: tuple[input_pb2.OperatorInput, ...]

    def frame(self, k: int) -> input_pb2.OperatorInput:
        """Frame k (the last one held once the recording is over: the person keeps still)."""
        return self.frames[min(k, len(self.frames) - 1)]


def record_inputs(
    task: str, seed: int, mode: str = "controller", robot: str = "panda", max_s: float = 60.0
) -> RecordedInputs:
    """Run the episode offline with its scripted operator and keep every input it sent."""
    sim = SimSession(shared_world(robot, task), mode=mode)
    sim.start_episode(seed)
    operator = scripted_operator(sim, seed)
    dt = 1.0 / sim.world.physics.tick_hz
    frames: list[input_pb2.OperatorInput] = []
    while sim.tick_count * dt < max_s:
        msg = operator.act(sim.tick_count * dt)
        if msg is not None:
            sim.offer_input(msg)
            frames.append(msg)
        if sim.tick().done:
            break
    if not frames:
        raise ClientError(f"the scripted operator of {task} seed {seed} sent no input")
    return RecordedInputs(task, seed, mode, robot, tuple(frames))


def played_input(recorded: RecordedInputs, k: int, seq: int) -> input_pb2.OperatorInput:
    """Frame k of a recording as a fresh message with the session's sequence number."""
    msg = input_pb2.OperatorInput()
    msg.CopyFrom(recorded.frame(k))
    msg.seq = seq
    return msg


def count_state(
    report: EpisodeReport,
    state: state_pb2.SessionState,
    now_ns: int,
    last_tick: int,
    measured_seq: int,
    sent_stamps: dict[int, int],
    relayed_ns: int = 0,
) -> tuple[int, int]:
    """Counts one received state into the episode's report (frames, ticks skipped as dropped frames, the
    latency of the first state that applied each newer input); returns the new (last_tick, measured_seq).
    relayed_ns: when the gateway wrote the state to this client (0: it came straight over Zenoh).
    Shared by the Zenoh headset and the gateway client, so both benchmarks measure the same way."""
    report.states += 1
    tick = int(state.tick)
    if last_tick >= 0 and tick > last_tick + 1:
        report.dropped_frames += tick - last_tick - 1
    last_tick = max(last_tick, tick)
    report.last_tick = last_tick
    seq = int(state.input_seq)
    if seq > measured_seq and seq in sent_stamps:
        measured_seq = seq
        report.latency_ms.append((now_ns - state.input_stamp_ns) / 1e6)
        report.return_ms.append((now_ns - state.state_stamp_ns) / 1e6)
        if relayed_ns:
            report.relay_ms.append((relayed_ns - state.state_stamp_ns) / 1e6)
    return last_tick, measured_seq


def next_frame(k: int, t_start: float, period: float, now: float) -> int:
    """The frame to send after frame k of a frame clock started at t_start: k + 1, or, where that one's time
    has passed by a whole period or more, the frame due now (the ones between are skipped, as a headset's frame
    loop skips the frames it missed)."""
    due_now = math.floor((now - t_start) / period)
    return max(k + 1, due_now)


@dataclass(eq=False)
class _Feed:
    send: Callable[[int], object]  # sends frame k (0, 1, 2, ...) of one headset's episode
    frames: int = 0
    skipped: int = 0  # frames of its slot that came a frame period or more late: not sent


class FramePump:
    """One thread that sends the frames of many headsets, each at frame_hz: what each headset's own frame
    thread sends, for one wake-up per slot instead of one per headset and frame (a benchmark's fake headsets
    share the workers' cores: with a frame thread each, 40 headsets took 0.38-0.40 of a core here, mostly in
    waking up; with the pump 0.25). A headset keeps a phase of its own, one of `slots` per frame period (1.7 ms
    apart at 72 Hz and 8 slots, the next slot when it starts), so that their inputs do not all arrive at the
    same instant. A slot that comes a whole frame period late (the pump's thread was held up) skips its feeds'
    frames instead of sending them late in a burst (`_Feed.skipped`), as a headset's frame loop would."""

    def __init__(self, frame_hz: float = FRAME_HZ, slots: int = 8) -> None:
        if frame_hz <= 0 or slots < 1:
            raise ValueError(f"a frame pump needs a positive rate and at least one slot, not {frame_hz} Hz, {slots}")
        self.slots = slots
        self.frame_hz = frame_hz
        self._feeds: list[list[_Feed]] = [[] for _ in range(slots)]
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._scheduler = DeadlineScheduler(period_s=1.0 / (frame_hz * slots), tolerance_s=0.002)
        self._frame_ns = round(1e9 / frame_hz)
        self._thread = threading.Thread(target=self._run, name="vrx-frame-pump", daemon=True)
        self.failed = 0  # sends that raised (their feed stops)

    def __enter__(self) -> FramePump:
        self._thread.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def play(self, send: Callable[[int], object]) -> _Feed:
        """Call send(0), send(1), ... at frame_hz from the next slot on, until `stop`."""
        feed = _Feed(send)
        with self._lock:
            self._feeds[self._scheduler.ticks % self.slots].append(feed)
        return feed

    def stop(self, feed: _Feed) -> None:
        """No frame of feed is sent once this returns."""
        with self._lock:
            for slot in self._feeds:
                if feed in slot:
                    slot.remove(feed)

    def _run(self) -> None:
        cpu.name_thread()  # vrx-frame-pump, for the kernel's scheduler trace
        self._scheduler.run(self._tick, self._stop.is_set, lambda: any(self._feeds))

    def _tick(self, info: TickInfo) -> None:
        with self._lock:  # held while sending: `stop` must not return with a frame of its feed in flight
            slot = self._feeds[info.index % self.slots]
            if info.lateness_ns >= self._frame_ns:
                for feed in slot:
                    feed.frames += 1
                    feed.skipped += 1
                return
            for feed in list(slot):
                try:
                    feed.send(feed.frames)
                except Exception:
                    log.warning("a headset's frame could not be sent: its frames stop", exc_info=True)
                    self.failed += 1
                    slot.remove(feed)
                    continue
                feed.frames += 1


class HeadsetClient:
    def __init__(
        self,
        session: zenoh.Session,
        worker_id: str,
        session_id: str | None = None,
        operator_id: str = "fake-headset",
        frame_hz: float = FRAME_HZ,
        timeout_s: float = 30.0,
    ) -> None:
        self.zenoh = session
        self.worker_id = worker_id
        self.session_id = session_id or uuid.uuid4().hex[:16]
        self.operator_id = operator_id
        self.frame_hz = frame_hz
        self.timeout_s = timeout_s
        self.seq = 0  # input sequence numbers run on across the episodes of the session
        self._control_seq = 0
        self._lock = threading.Lock()
        self._new_state = threading.Condition(self._lock)
        self._latest: state_pb2.SessionState | None = None
        self._events: queue.SimpleQueue[episode_pb2.EpisodeEvent] = queue.SimpleQueue()
        self._report: EpisodeReport | None = None
        self._sent_stamps: dict[int, int] = {}
        self._measured_seq = 0
        self._last_tick = -1
        self._entities: list[Any] = []
        self._pub: Any = None
        self.events: list[episode_pb2.EpisodeEvent] = []

    # ---- session ----------------------------------------------------------------------------------------
    def open(self) -> None:
        sid = self.session_id
        z = self.zenoh
        self._entities = [
            z.declare_subscriber(keys.session_state(sid), self._on_state),
            z.declare_subscriber(keys.session_events(sid), self._on_event),
        ]
        self._pub = z.declare_publisher(keys.session_input(sid))  # not express, as the gateway's (vrx_session.service)
        reply = self._query(protocol.session_selector(self.worker_id, "open", sid, self.operator_id), None)
        if not reply.ok:
            self._undeclare()
            raise ClientError(f"worker {self.worker_id} refused session {sid}: {reply.error}")

    def close(self) -> None:
        with contextlib.suppress(ClientError):  # the worker may be gone already
            self._query(protocol.session_selector(self.worker_id, "close", self.session_id), None, timeout_s=5.0)
        self._undeclare()

    def __enter__(self) -> HeadsetClient:
        self.open()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def _undeclare(self) -> None:
        for entity in [*self._entities, self._pub]:
            if entity is not None:
                entity.undeclare()
        self._entities, self._pub = [], None

    # ---- control ------------------------------------------------------------------------------------------
    def _query(self, selector: str, payload: bytes | None, timeout_s: float | None = None) -> episode_pb2.ControlReply:
        timeout = self.timeout_s if timeout_s is None else timeout_s
        replies = self.zenoh.get(selector, payload=payload, timeout=timeout)
        for reply in replies:
            if reply.ok is not None:
                return episode_pb2.ControlReply.FromString(reply.ok.payload.to_bytes())
            assert reply.err is not None
            raise ClientError(f"{selector}: error reply {reply.err.payload.to_string()!r}")
        raise ClientError(f"{selector}: no reply within {timeout:.0f} s (is worker {self.worker_id} up?)")

    def control(self, request: episode_pb2.ControlRequest) -> episode_pb2.ControlReply:
        self._control_seq += 1
        request.seq = self._control_seq
        return self._query(keys.session_control(self.session_id), request.SerializeToString())

    def start(
        self, task: str, seed: int, robot: str = "panda", mode: str = "controller", campaign_id: str = ""
    ) -> episode_pb2.ControlReply:
        if mode not in protocol.MODES:
            raise ValueError(f"unknown control mode {mode!r}; choose one of {', '.join(protocol.MODES)}")
        start = episode_pb2.StartEpisode(
            task=task,
            seed=seed,
            mode=protocol.MODES[mode],  # type: ignore[arg-type]
            campaign_id=campaign_id,
            robot=robot,
        )
        return self.control(episode_pb2.ControlRequest(start=start))

    def end(self, reason: str = "ended by operator") -> episode_pb2.ControlReply:
        return self.control(episode_pb2.ControlRequest(end=reason))

    def reset(self) -> episode_pb2.ControlReply:
        return self.control(episode_pb2.ControlRequest(reset=True))

    def send_raw(self, payload: bytes) -> None:
        """Put bytes on the session's input key as they are (tests of malformed input)."""
        assert self._pub is not None, "open the session first"
        self._pub.put(payload)

    # ---- receiving (Zenoh threads) ------------------------------------------------------------------------
    def _on_state(self, sample: zenoh.Sample) -> None:
        now = time.time_ns()
        try:
            state = state_pb2.SessionState.FromString(sample.payload.to_bytes())
        except Exception:
            log.warning("malformed state dropped")
            return
        with self._lock:
            self._latest = state
            if self._report is not None:
                self._last_tick, self._measured_seq = count_state(
                    self._report, state, now, self._last_tick, self._measured_seq, self._sent_stamps
                )
            self._new_state.notify_all()

    def _on_event(self, sample: zenoh.Sample) -> None:
        try:
            event = episode_pb2.EpisodeEvent.FromString(sample.payload.to_bytes())
        except Exception:
            log.warning("malformed event dropped")
            return
        self._events.put(event)

    def latest_state(self) -> state_pb2.SessionState | None:
        with self._lock:
            return self._latest

    def wait_state(
        self, predicate: Callable[[state_pb2.SessionState], bool], timeout_s: float
    ) -> state_pb2.SessionState | None:
        """The latest state once predicate(latest state) holds, or None after timeout_s."""
        with self._new_state:
            ok = self._new_state.wait_for(lambda: self._latest is not None and predicate(self._latest), timeout_s)
            return self._latest if ok else None

    # ---- an episode ------------------------------------------------------------------------------------------
    def run_episode(
        self,
        task: str,
        seed: int,
        robot: str = "panda",
        mode: str = "controller",
        max_wall_s: float = 60.0,
        campaign_id: str = "",
        recorded: RecordedInputs | None = None,
        pump: FramePump | None = None,
    ) -> EpisodeReport:
        """Start an episode and drive it with the scripted operator until its outcome arrives (or max_wall_s:
        then the episode is ended by a control request). With recorded inputs (of the same task and seed), play
        them back open loop instead of running the operator. With a pump, the pump's thread sends the frames
        (those of many headsets: see FramePump) instead of one of the client's own."""
        scene = RemoteScene(shared_world(robot, task), seed) if recorded is None else None
        with self._lock:
            self._latest = None
            self._sent_stamps.clear()
            self._measured_seq = self.seq
            self._last_tick = -1
        while not self._events.empty():  # events of earlier episodes
            self.events.append(self._events.get_nowait())
        reply = self.start(task, seed, robot, mode, campaign_id)
        if not reply.ok:
            raise ClientError(f"start refused: {reply.error}")
        report = EpisodeReport(self.session_id, reply.episode_id, task, seed)
        with self._lock:
            self._report = report
        first = self.wait_state(lambda _s: True, timeout_s=10.0)  # the initial state (tick 0) or a later one
        if first is None:
            raise ClientError(f"no state of session {self.session_id} within 10 s of the start")
        operator = None
        if scene is not None:
            scene.update(first)
            operator = ScriptedOperator(task, mode, scene.view(), seed + OPERATOR_SEED_OFFSET, first_seq=self.seq + 1)
        first_seq = self.seq + 1
        t_start = time.perf_counter()
        outcome: episode_pb2.EpisodeEvent | None = None

        def frame(k: int) -> None:
            if operator is None:
                assert recorded is not None
                msg: input_pb2.OperatorInput | None = played_input(recorded, k, first_seq + k)
            else:
                assert scene is not None
                state = self.latest_state()
                if state is not None:
                    scene.update(state)
                msg = operator.act(k / self.frame_hz)
            if msg is None:
                return
            stamp = time.time_ns()
            msg.stamp_ns = stamp
            with self._lock:
                self._sent_stamps[msg.seq] = stamp
            assert self._pub is not None
            self._pub.put(msg.SerializeToString())
            self.seq = msg.seq
            report.inputs_sent += 1

        def finished() -> bool:
            nonlocal outcome
            while not self._events.empty():
                ev = self._events.get_nowait()
                self.events.append(ev)
                if ev.kind in protocol.OUTCOME_KINDS:
                    outcome = ev
            return outcome is not None or time.perf_counter() - t_start > max_wall_s

        if pump is not None:
            feed = pump.play(frame)
            try:
                outcome = self.wait_outcome(timeout_s=max_wall_s)
            finally:
                pump.stop(feed)
                report.frames_skipped += feed.skipped
        else:
            period = 1.0 / self.frame_hz
            k = 0
            while not finished():
                frame(k)
                k_next = next_frame(k, t_start, period, time.perf_counter())
                report.frames_skipped += k_next - k - 1
                k = k_next
                if (delay := t_start + k * period - time.perf_counter()) > 0:
                    time.sleep(delay)
        if outcome is None:
            self.end("client: time budget of the episode spent")
            outcome = self.wait_outcome(timeout_s=10.0)
        report.wall_s = time.perf_counter() - t_start
        if outcome is not None:
            status = {
                episode_pb2.EVENT_KIND_SUCCEEDED: "succeeded",
                episode_pb2.EVENT_KIND_FAILED: "failed",
            }.get(outcome.kind, "ended")
            report.status, report.reason = status, outcome.detail
            report.success = status == "succeeded"
        time.sleep(0.05)  # the last states are in flight behind the outcome
        with self._lock:
            self._report = None
        return report

    def wait_outcome(self, timeout_s: float) -> episode_pb2.EpisodeEvent | None:
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                ev = self._events.get(timeout=left)
            except queue.Empty:
                return None
            self.events.append(ev)
            if ev.kind in protocol.OUTCOME_KINDS:
                return ev
        return None


def main(argv: list[str] | None = None) -> int:
    """`python -m vrx_sim.worker.client --worker ID`: one scripted episode over Zenoh, a JSON report on stdout.
    Zenoh endpoints from VRX_ZENOH_* (e.g. VRX_ZENOH_CONNECT=tcp/127.0.0.1:7447)."""
    parser = argparse.ArgumentParser(prog="python -m vrx_sim.worker.client", description=main.__doc__)
    parser.add_argument("--worker", required=True, help="worker id (VRX_WORKER_WORKER_ID of the worker)")
    parser.add_argument("--task", default="push", choices=["push", "place", "stack"])
    parser.add_argument("--robot", default="panda")
    parser.add_argument("--mode", default="controller", choices=sorted(protocol.MODES))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=1)
    parser.add_argument("--max-wall-s", type=float, default=60.0)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    session = zenoh.open(ZenohSettings().config())
    try:
        with HeadsetClient(session, args.worker) as client:
            for i in range(args.episodes):
                report = client.run_episode(args.task, args.seed + i, args.robot, args.mode, args.max_wall_s)
                print(json.dumps(report.summary()), flush=True)
    except ClientError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    finally:
        session.close()  # type: ignore[no-untyped-call]
    return 0


if __name__ == "__main__":
    sys.exit(main())
