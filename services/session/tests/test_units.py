"""Pure parts of the session service: worker ranking, the envelope's cheap path, rate limit and input checks."""

from __future__ import annotations

import asyncio
import json
import math
import threading
import time
from pathlib import Path

import pytest
import zenoh

from vrx.v1 import common_pb2, episode_pb2, gateway_pb2, input_pb2, state_pb2, worker_pb2
from vrx_schemas import keys
from vrx_session import envelope, eventloop, limits
from vrx_session.assign import NoWorker, Reservations, rank_workers
from vrx_session.auth import Operator
from vrx_session.service import Binding, Request
from vrx_session.settings import SessionSettings


def load(
    wid: str,
    sessions: int,
    capacity: int = 10,
    scenes: tuple[str, ...] = ("panda/push",),
    draining: bool = False,
    busy: float = 0.0,
) -> worker_pb2.WorkerLoad:
    return worker_pb2.WorkerLoad(
        worker_id=wid, sessions=sessions, capacity=capacity, scenes=list(scenes), draining=draining, tick_busy_pct=busy
    )


def test_least_loaded_worker_with_the_scene_comes_first_and_full_or_draining_ones_never() -> None:
    loads = [
        load("busy", 8),
        load("idle", 1),
        load("full", 4, capacity=4),
        load("draining", 0, draining=True),
        load("cold", 0, scenes=("panda/stack",)),  # would compile panda/push on demand
        load("half", 5),
    ]
    assert rank_workers(loads, "panda", "push") == ["idle", "half", "busy", "cold"]
    assert rank_workers(loads, "panda", "push", exclude=["idle"]) == ["half", "busy", "cold"]
    assert rank_workers(loads, "panda", "stack")[0] == "cold"


def test_a_worker_whose_ticks_leave_no_time_goes_after_those_with_room() -> None:
    loads = [
        load("stacking", 2, busy=92.0),  # few sessions, each a costly one: its ticks take nearly all its time
        load("pushing", 6, busy=45.0),
        load("fresh", 6, busy=20.0),  # as many sessions, cheaper ones
    ]
    assert rank_workers(loads, "panda", "push") == ["fresh", "pushing", "stacking"]
    # saturated is a last resort, not a refusal; below the threshold the session count decides
    assert rank_workers([load("stacking", 2, busy=92.0)], "panda", "push") == ["stacking"]
    assert rank_workers([load("a", 6, busy=10.0), load("b", 2, busy=70.0)], "panda", "push") == ["b", "a"]


def test_no_worker_refusals_say_why() -> None:
    with pytest.raises(NoWorker, match="no sim-worker is running"):
        rank_workers([], "panda", "push")
    with pytest.raises(NoWorker, match="1 full, 1 draining of 2"):
        rank_workers([load("a", 2, capacity=2), load("b", 0, draining=True)], "panda", "push")


def test_worker_keys_round_trip() -> None:
    assert keys.worker_id_of(keys.worker_liveliness("w-1")) == "w-1"
    assert keys.worker_id_of(keys.worker_load("w-2")) == "w-2"
    with pytest.raises(ValueError, match="not a worker key"):
        keys.worker_id_of("vrx/session/x/state")


@pytest.mark.parametrize("size", [0, 5, 127, 128, 300, 20_000])
def test_wrapped_states_events_and_replies_equal_the_typed_envelope(size: int) -> None:
    state = state_pb2.SessionState(tick=7, body_pos=[0.5] * size, phase_name="reach")
    raw = state.SerializeToString()
    wrapped = envelope.wrap(envelope.STATE_TAG, raw)
    assert wrapped == gateway_pb2.ServerMessage(state=state).SerializeToString()
    assert gateway_pb2.ServerMessage.FromString(wrapped).state == state
    stamped = wrapped + envelope.sent_stamp(1_797_900_000_123_456_789)  # the gateway's stamp, appended as it writes
    assert stamped == gateway_pb2.ServerMessage(state=state, sent_ns=1_797_900_000_123_456_789).SerializeToString()
    assert gateway_pb2.ServerMessage.FromString(stamped).sent_ns == 1_797_900_000_123_456_789
    event = episode_pb2.EpisodeEvent(tick=size, kind=episode_pb2.EVENT_KIND_SUCCEEDED, detail="x" * size)
    assert (
        envelope.wrap(envelope.EVENT_TAG, event.SerializeToString())
        == gateway_pb2.ServerMessage(event=event).SerializeToString()
    )
    reply = episode_pb2.ControlReply(seq=size, ok=True, episode_id="e")
    assert (
        envelope.wrap(envelope.CONTROL_TAG, reply.SerializeToString())
        == gateway_pb2.ServerMessage(control=reply).SerializeToString()
    )


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_token_bucket_allows_the_rate_with_a_burst_and_flags_abuse() -> None:
    clock = Clock()
    bucket = limits.TokenBucket(200.0, 20, clock=clock)
    assert sum(bucket.take() for _ in range(50)) == 20  # the burst at once
    assert not bucket.abusive()
    admitted = 0
    for _ in range(200):  # 1 s at 200/s
        clock.now += 0.005
        admitted += bucket.take()
    assert admitted == pytest.approx(200, abs=1)
    for _ in range(500):  # a flood: 500 in one instant, after a new window starts
        bucket.take()
    assert bucket.abusive()


def pose(x: float) -> common_pb2.Pose:
    return common_pb2.Pose(position=common_pb2.Vec3(x=x, y=0, z=1), orientation=common_pb2.Quat(w=1))


def test_input_check_refuses_replays_non_finite_and_out_of_range_values() -> None:
    check = limits.InputCheck()
    assert check.admit(input_pb2.OperatorInput(seq=1, head=pose(0.1))) is None
    assert check.admit(input_pb2.OperatorInput(seq=1)) == limits.REPLAYED
    assert check.admit(input_pb2.OperatorInput(seq=0)) == limits.REPLAYED
    assert check.admit(input_pb2.OperatorInput(seq=2, head=pose(math.nan))) == limits.NON_FINITE
    right = input_pb2.Controller(tracked=True, pose=pose(0.2), trigger=math.inf)
    assert check.admit(input_pb2.OperatorInput(seq=3, right=right)) == limits.NON_FINITE
    assert check.admit(input_pb2.OperatorInput(seq=4, head=pose(50.0))) == limits.OUT_OF_RANGE
    assert check.admit(input_pb2.OperatorInput(seq=5, head=pose(0.3))) is None
    assert check.last_seq == 5  # refused inputs do not advance the sequence


def test_recorded_inputs_replay_the_scripted_operator_with_fresh_sequence_numbers() -> None:
    from vrx_sim.worker.client import played_input, record_inputs

    rec = record_inputs("push", seed=2, max_s=3.0)
    seqs = [m.seq for m in rec.frames]
    assert seqs == sorted(seqs) and len(seqs) == len(set(seqs)) and 200 <= len(seqs) <= 3.0 * 72 + 1
    first = played_input(rec, 0, seq=501)
    assert first.seq == 501 and first.right.pose == rec.frames[0].right.pose
    held = played_input(rec, 10_000, seq=502)  # past the end: the last frame is held
    assert held.seq == 502 and held.right.pose == rec.frames[-1].right.pose
    assert rec.frames[0].seq != 501  # the recording itself is left as it was


def test_the_services_zenoh_config_file_is_tuned_under_its_router_settings(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text('{ mode: "peer", transport: { link: { tx: { queue: { size: { data: 6 } } } } } }')
    monkeypatch.setenv("VRX_SESSION_ZENOH_CONFIG_FILE", str(path))
    conf = SessionSettings(zenoh_listen=["tcp/127.0.0.1:0"]).zenoh_config()
    assert json.loads(conf.get_json("transport/link/tx/queue/size/data")) == 6  # the file's tuning
    assert json.loads(conf.get_json("mode")) == "router"  # the embedded router, over the file's "peer"


class _NoSink:
    def push(self, data: bytes, droppable: bool = False) -> None:
        pass


def test_a_binding_detached_while_inputs_are_put_undeclares_its_publisher_and_refuses_further_puts() -> None:
    """The gateway's event loop puts inputs while a Zenoh thread detaches the session (its worker lost): the
    publisher is undeclared for certain (unguarded, every one of 50 such undeclares raised "Already borrowed"
    and left it declared) and no put raises."""
    z = zenoh.open(zenoh.Config())
    try:
        for _ in range(20):
            binding = Binding("s", "w", Operator("op", "operator", "op"), Request("panda", "push", 0, ""), _NoSink())
            binding.input_pub = raw = z.declare_publisher("vrx/test/binding-race")
            puts: list[bool] = []
            errors: list[BaseException] = []

            def put_many(b: Binding = binding, out: list[bool] = puts, failed: list[BaseException] = errors) -> None:
                try:
                    while not out or out[-1]:
                        out.append(b.put_input(b"x" * 64))
                except BaseException as exc:  # what the test is about: a put must not raise
                    failed.append(exc)

            putter = threading.Thread(target=put_many)
            putter.start()
            time.sleep(0.002)
            binding.close_input()
            putter.join(5.0)
            assert not errors and puts[-1] is False and binding.input_pub is None
            assert not binding.put_input(b"x")
            with pytest.raises(zenoh.ZError):
                raw.put(b"x")  # undeclared
    finally:
        z.close()  # type: ignore[no-untyped-call]


def test_sessions_being_opened_count_against_their_worker_in_the_ranking() -> None:
    loads = [load("a", 0), load("b", 1)]
    assert rank_workers(loads, "panda", "push") == ["a", "b"]
    assert rank_workers(loads, "panda", "push", pending={"a": 2}) == ["b", "a"]
    with pytest.raises(NoWorker, match="1 full"):
        rank_workers([load("a", 1, capacity=2)], "panda", "push", pending={"a": 1})


def test_a_reservation_counts_until_loads_asked_for_after_its_worker_answered() -> None:
    now = [10.0]
    taken = Reservations(clock=lambda: now[0])
    first, second = taken.reserve("a"), taken.reserve("b")
    assert taken.pending(9.0) == {"a": 1, "b": 1}  # in flight: no load counts them yet
    now[0] = 11.0
    taken.answered(first)  # a holds it from 11 s on
    assert taken.pending(10.5) == {"a": 1, "b": 1}  # loads asked before a answered may not hold it
    assert taken.pending(11.5) == {"b": 1}  # loads asked after it do
    taken.cancel(second)  # b refused: it holds nothing
    assert taken.pending(0.0) == {"a": 1}
    now[0] = 11.0 + Reservations.KEEP_S + 1
    taken.answered(taken.reserve("c"))  # answering forgets the answered ones long past
    assert taken.pending(0.0) == {"c": 1}


def test_the_event_loop_is_uvloop_or_asyncios_and_any_other_name_is_refused() -> None:
    async def kind() -> str:
        return type(asyncio.get_running_loop()).__module__.split(".")[0]

    assert eventloop.run(kind()) == "uvloop" == SessionSettings().event_loop  # type: ignore[call-arg]
    assert eventloop.run(kind(), "asyncio") == "asyncio"
    with pytest.raises(ValueError, match="'uvloop' or 'asyncio', not 'trio'"):
        eventloop.new_loop("trio")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="event_loop"):
        SessionSettings(event_loop="trio")  # type: ignore[call-arg, arg-type]
