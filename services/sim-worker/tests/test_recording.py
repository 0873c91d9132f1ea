"""Trajectory recorder and reader: round trip, independent decoding, truncation, SIGKILL, corruption."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from google.protobuf.message import Message as ProtoMessage
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_protobuf.decoder import DecoderFactory
from vrx.v1 import episode_pb2, input_pb2, state_pb2
from vrx_schemas import trajectory
from vrx_schemas.trajectory import EpisodeHeader, EpisodeOutcome
from vrx_sim.recording import Trajectory, TrajectoryError, TrajectoryWriter, read_trajectory

NQ, NV, NU, NMOCAP = 50, 45, 9, 1
TICKS = 300
T0_NS = 1_700_000_000_000_000_000

HEADER = EpisodeHeader(
    episode_id="ep-0001",
    robot="panda",
    task="pick_cube",
    seed=1234,
    control_mode="controller",
    operator_id="op-7",
    tick_hz=100,
    substeps=5,
    timestep=0.002,
    mujoco_version="3.3.0",
    model_sha256="ab" * 32,
    sim_options={"integrator": "implicitfast", "cone": "elliptic"},
    task_params={"cube_size": 0.025, "targets": [1, 2]},
    campaign_id="camp-1",
)
OUTCOME = EpisodeOutcome(
    status="succeeded", reason="cube lifted", ticks=TICKS, duration_s=3.0, success=True, grasped=True
)
MODEL_MJB = bytes(np.random.default_rng(7).integers(0, 256, 20_000, dtype=np.uint8))
MODEL_MJB_ZST = trajectory.compress_model(MODEL_MJB)
MODEL_XML = '<mujoco model="scene"><worldbody/></mujoco>'
# Values that only a bit-exact float64 path keeps: signed zero, subnormal, extremes, infinities, NaN.
SPECIAL = [-0.0, 5e-324, 1.7976931348623157e308, -np.inf, np.inf, np.nan, 1 / 3]


@dataclass
class Recorded:
    """What a test wrote, to compare the reader against."""

    states: list[state_pb2.SimState]
    statuses: list[state_pb2.TaskStatus]
    inputs: list[input_pb2.OperatorInput]
    events: list[episode_pb2.EpisodeEvent]
    log_times: list[int]


def make_tick(i: int, rng: np.random.Generator) -> tuple[state_pb2.SimState, state_pb2.TaskStatus]:
    qpos = rng.normal(size=NQ)
    qpos[: len(SPECIAL)] = SPECIAL if i % 10 == 0 else qpos[: len(SPECIAL)]
    state = state_pb2.SimState(
        tick=i,
        time=i * 0.01,
        qpos=qpos.tolist(),
        qvel=rng.normal(size=NV).tolist(),
        act=[],
        ctrl=rng.uniform(-1, 1, NU).tolist(),
        mocap_pos=rng.normal(size=3 * NMOCAP).tolist(),
        mocap_quat=rng.normal(size=4 * NMOCAP).tolist(),
    )
    status = state_pb2.TaskStatus(
        tick=i, phase=i // 100, phase_name=f"phase-{i // 100}", grasped=i > 150, episode_time=i * 0.01
    )
    return state, status


def make_input(i: int, rng: np.random.Generator) -> input_pb2.OperatorInput:
    msg = input_pb2.OperatorInput(seq=i, stamp_ns=T0_NS + i * 10_000_000)
    msg.head.position.x, msg.head.position.y, msg.head.position.z = rng.normal(size=3).tolist()
    msg.head.orientation.w = 1.0
    msg.right.tracked = True
    msg.right.pose.position.x = float(rng.normal())
    msg.right.trigger = float(rng.uniform())
    msg.right_hand.pinch = 0.5
    return msg


def write_episode(path: Path, ticks: int = TICKS, outcome: EpisodeOutcome | None = OUTCOME) -> Recorded:
    """Writes `ticks` random ticks (input on two ticks out of three, an event every 40 ticks)."""
    rng = np.random.default_rng(42)
    rec = Recorded([], [], [], [], [])
    writer = TrajectoryWriter(path, HEADER, MODEL_MJB_ZST, MODEL_XML)
    for i in range(ticks):
        state, status = make_tick(i, rng)
        operator_input = make_input(i, rng) if i % 3 else None
        log_time = T0_NS + i * 10_000_000
        writer.write_tick(log_time, state, status, operator_input)
        rec.states.append(state)
        rec.statuses.append(status)
        rec.log_times.append(log_time)
        if operator_input is not None:
            rec.inputs.append(operator_input)
        if i % 40 == 0:
            event = episode_pb2.EpisodeEvent(tick=i, time=i * 0.01, kind=episode_pb2.EVENT_KIND_PHASE, detail=f"at {i}")
            writer.write_event(log_time, event)
            rec.events.append(event)
    if outcome is not None:
        writer.close(outcome)
    else:
        writer.abort()
    return rec


def bits(a: np.ndarray) -> np.ndarray:
    """float64 arrays as their bit patterns, so NaN payloads and signed zeros compare exactly."""
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def assert_prefix(traj: Trajectory, rec: Recorded) -> int:
    """Asserts that every array and list of `traj` equals the first ticks of `rec`; returns the tick count."""
    n = len(traj)
    s = rec.states[:n]
    assert np.array_equal(traj.tick, np.arange(n, dtype=np.uint64))
    assert traj.tick.dtype == np.uint64 and traj.log_time_ns.dtype == np.int64
    assert np.array_equal(traj.log_time_ns, np.array(rec.log_times[:n], dtype=np.int64))
    assert np.array_equal(bits(traj.time), bits(np.array([x.time for x in s])))
    widths = {"qpos": NQ, "qvel": NV, "act": 0, "ctrl": NU, "mocap_pos": 3 * NMOCAP, "mocap_quat": 4 * NMOCAP}
    for name, width in widths.items():
        got = getattr(traj, name)
        assert got.dtype == np.float64
        if n == 0:  # no state to tell the widths: (0, 0)
            assert got.shape == (0, 0)
            continue
        assert got.shape == (n, width)
        assert np.array_equal(bits(got), bits(np.array([list(getattr(x, name)) for x in s]).reshape(n, width)))
    assert traj.statuses == rec.statuses[:n]
    # Inputs and events come back in order, and only those of recovered ticks (they share the ticks' chunks).
    assert traj.inputs == rec.inputs[: len(traj.inputs)]
    assert traj.events == rec.events[: len(traj.events)]
    assert all(x.seq < n for x in traj.inputs) and all(e.tick < n for e in traj.events)
    return n


@pytest.fixture
def episode(tmp_path: Path) -> tuple[Path, Recorded]:
    path = tmp_path / "episode.mcap"
    return path, write_episode(path)


def test_round_trip_is_bit_exact(episode: tuple[Path, Recorded]) -> None:
    path, rec = episode
    traj = read_trajectory(path)
    assert not traj.truncated and not traj.interrupted
    assert traj.header == HEADER and traj.outcome == OUTCOME
    assert traj.model_mjb == MODEL_MJB and traj.model_xml == MODEL_XML
    assert assert_prefix(traj, rec) == TICKS
    assert len(traj.inputs) == len(rec.inputs) == 200 and traj.events == rec.events
    assert np.isnan(traj.qpos[0, 5]) and np.signbit(traj.qpos[0, 0])


def test_file_decodes_with_mcap_and_mcap_protobuf_readers(episode: tuple[Path, Recorded]) -> None:
    path, rec = episode
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == trajectory.PROFILE
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert topics == trajectory.CHANNELS
        assert {c.message_encoding for c in summary.channels.values()} == {"protobuf"}
        assert {s.encoding for s in summary.schemas.values()} == {"protobuf"}
        decoded: dict[str, list[object]] = {t: [] for t in trajectory.CHANNELS}
        for _schema, channel, message, proto in reader.iter_decoded_messages():
            decoded[channel.topic].append(proto)
            assert message.log_time == message.publish_time
        # The decoder builds its own classes from the schemas, so compare the messages by their encoding.
        expected: list[Sequence[ProtoMessage]] = [rec.states, rec.statuses, rec.inputs, rec.events]
        for topic, messages in zip(trajectory.CHANNELS, expected, strict=True):
            assert [wire(m) for m in decoded[topic]] == [wire(m) for m in messages], topic
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        assert EpisodeHeader.from_metadata(metadata[trajectory.METADATA_EPISODE]) == HEADER
        assert EpisodeOutcome.from_metadata(metadata[trajectory.METADATA_OUTCOME]) == OUTCOME
        attachments = {a.name: (a.media_type, a.data) for a in reader.iter_attachments()}
        assert attachments == {
            trajectory.ATTACHMENT_MODEL_MJB: (trajectory.MEDIA_MJB, MODEL_MJB_ZST),
            trajectory.ATTACHMENT_MODEL_XML: (trajectory.MEDIA_XML, MODEL_XML.encode()),
        }
        # One chunk per 50 ticks: the crash-safety granularity.
        assert len(summary.chunk_indexes) == TICKS // 50


def wire(message: object) -> bytes:
    assert isinstance(message, ProtoMessage)
    return message.SerializeToString(deterministic=True)


def outcome_record_end(path: Path) -> int:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    (index,) = [m for m in summary.metadata_indexes if m.name == trajectory.METADATA_OUTCOME]
    return int(index.offset + index.length)


def test_truncated_file_yields_a_prefix_of_the_ticks(episode: tuple[Path, Recorded], tmp_path: Path) -> None:
    path, rec = episode
    data = path.read_bytes()
    outcome_end = outcome_record_end(path)
    cuts = [int(len(data) * 0.6), int(len(data) * 0.9), len(data) - 1, outcome_end - 1, outcome_end]
    cuts += list(range(600, len(data), 1_733))  # arbitrary bytes through attachments, chunks and summary
    recovered = []
    for cut in cuts:
        cut_path = tmp_path / f"cut-{cut}.mcap"
        cut_path.write_bytes(data[:cut])
        traj = read_trajectory(cut_path)
        assert traj.truncated, cut
        # The outcome survives exactly when its record (written after the last chunk) is complete.
        assert traj.outcome == (OUTCOME if cut >= outcome_end else None), cut
        assert traj.header == HEADER
        # A cut inside the model attachments leaves them empty (only before the first tick is written).
        assert (traj.model_mjb, traj.model_xml) == (MODEL_MJB, MODEL_XML) or len(traj) == 0
        recovered.append(assert_prefix(traj, rec))
    assert recovered[2] == TICKS  # cut in the footer: every tick is still there
    assert 0 < recovered[0] < recovered[1] <= TICKS


CHILD = """
import sys, time
from pathlib import Path
import numpy as np
from vrx.v1 import state_pb2
sys.path.insert(0, {tests!r})
from test_recording import HEADER, MODEL_MJB_ZST, MODEL_XML, make_input, make_tick
from vrx_sim.recording import TrajectoryWriter

rng = np.random.default_rng(42)
writer = TrajectoryWriter(Path(sys.argv[1]), HEADER, MODEL_MJB_ZST, MODEL_XML)
start = time.monotonic()
for i in range(100_000):
    state, status = make_tick(i, rng)
    writer.write_tick(time.time_ns(), state, status, make_input(i, rng) if i % 3 else None)
    print(i + 1, flush=True)
    time.sleep(max(0.0, start + (i + 1) * 0.01 - time.monotonic()))
"""


def test_sigkill_loses_at_most_one_second(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    script = tmp_path / "child.py"
    script.write_text(textwrap.dedent(CHILD.format(tests=str(Path(__file__).parent))))
    child = subprocess.Popen([sys.executable, str(script), str(path)], stdout=subprocess.PIPE, text=True)
    assert child.stdout is not None
    reported: list[int] = []
    first = threading.Event()

    def pump(lines: Iterator[str]) -> None:
        for line in lines:
            reported.append(int(line))
            first.set()

    reader_thread = threading.Thread(target=pump, args=(iter(child.stdout),), daemon=True)
    reader_thread.start()
    try:
        assert first.wait(60), "child never wrote a tick"
        time.sleep(2.5)
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait(10)
        reader_thread.join(10)
    assert child.returncode == -signal.SIGKILL
    written = reported[-1]
    assert written >= 150  # the child really ran at about 100 Hz for a while
    traj = read_trajectory(path)
    assert traj.truncated and traj.interrupted and traj.header == HEADER
    n = len(traj)
    assert np.array_equal(traj.tick, np.arange(n, dtype=np.uint64))
    assert written - 100 <= n <= written + 1, (written, n)
    # Values are those the child generated, in order.
    rng = np.random.default_rng(42)
    for i in range(n):
        state, _ = make_tick(i, rng)
        make_input(i, rng) if i % 3 else None
        assert np.array_equal(bits(traj.qpos[i]), bits(np.array(state.qpos)))


def chunk_offsets(path: Path) -> list[int]:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return [int(c.chunk_start_offset) for c in summary.chunk_indexes]


@pytest.mark.parametrize("which", [0, 3])
@pytest.mark.parametrize("keep_footer", [True, False])
def test_corrupted_chunk_raises_naming_its_offset(
    episode: tuple[Path, Recorded], which: int, keep_footer: bool
) -> None:
    """A flipped byte is never read past: the arrays would silently miss or change ticks."""
    path, _ = episode
    offset = chunk_offsets(path)[which]
    data = bytearray(path.read_bytes())
    data[offset + 2_000] ^= 0x10  # inside the chunk's compressed records
    if not keep_footer:
        data = data[: int(len(data) * 0.95)]
    path.write_bytes(bytes(data))
    with pytest.raises(TrajectoryError, match=f"{path.name}: chunk at offset {offset}"):
        read_trajectory(path)


def test_corrupted_attachment_raises(episode: tuple[Path, Recorded]) -> None:
    path, _ = episode
    data = bytearray(path.read_bytes())
    at = data.find(MODEL_MJB_ZST[:64])
    data[at + 100] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(TrajectoryError, match="CRC mismatch in the attachment"):
        read_trajectory(path)


def test_broken_record_framing_in_a_complete_file_is_not_taken_for_truncation(
    episode: tuple[Path, Recorded],
) -> None:
    path, _ = episode
    offset = chunk_offsets(path)[2]
    data = bytearray(path.read_bytes())
    data[offset + 8] = 0x7F  # the chunk's length now points far past the end of the file
    path.write_bytes(bytes(data))
    with pytest.raises(TrajectoryError, match="corrupted record framing"):
        read_trajectory(path)


def plain_mcap(path: Path, profile: str, metadata: dict[str, dict[str, str]]) -> Path:
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start(profile=profile)
        for name, data in metadata.items():
            writer.add_metadata(name, data)
        writer.finish()  # type: ignore[no-untyped-call]
    return path


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"", "not an MCAP file"),
        (b"just some text that happens to be in a file\n", "not an MCAP file"),
        (b"\x89MCAP0\r\n\x05" + b"\x00" * 20, "not an MCAP file"),  # magic, then no header record
        (b"\x89MCAP0\r\n", "lacks the episode header"),
    ],
)
def test_not_a_trajectory_raises_naming_the_file(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "bogus.mcap"
    path.write_bytes(content)
    with pytest.raises(TrajectoryError, match=f"bogus.mcap: {message}"):
        read_trajectory(path)


def test_mcap_without_episode_header_or_of_another_profile_raises(tmp_path: Path) -> None:
    no_header = plain_mcap(tmp_path / "no-header.mcap", trajectory.PROFILE, {"other": {"a": "b"}})
    with pytest.raises(TrajectoryError, match=r"no-header\.mcap: lacks the episode header"):
        read_trajectory(no_header)
    foreign = plain_mcap(tmp_path / "ros.mcap", "ros2", {trajectory.METADATA_EPISODE: HEADER.to_metadata()})
    with pytest.raises(TrajectoryError, match=r"ros\.mcap: MCAP profile 'ros2'"):
        read_trajectory(foreign)
    incomplete = dict(HEADER.to_metadata())
    del incomplete["seed"]
    bad = plain_mcap(tmp_path / "bad.mcap", trajectory.PROFILE, {trajectory.METADATA_EPISODE: incomplete})
    with pytest.raises(TrajectoryError, match=r"bad\.mcap: episode header misses field 'seed'"):
        read_trajectory(bad)


def test_aborted_or_unclosed_writer_leaves_an_interrupted_file_with_every_tick(tmp_path: Path) -> None:
    aborted = tmp_path / "aborted.mcap"
    rec = write_episode(aborted, ticks=123, outcome=None)
    traj = read_trajectory(aborted)
    assert traj.truncated and traj.interrupted
    assert assert_prefix(traj, rec) == 123  # abort hands the chunk in progress to the OS

    in_block = tmp_path / "with.mcap"
    rng = np.random.default_rng(0)
    with pytest.raises(KeyboardInterrupt), TrajectoryWriter(in_block, HEADER, MODEL_MJB_ZST, MODEL_XML) as w:
        for i in range(7):
            w.write_tick(T0_NS + i, *make_tick(i, rng), None)
        raise KeyboardInterrupt
    traj = read_trajectory(in_block)
    assert traj.interrupted and len(traj) == 7 and traj.inputs == []


def test_header_part_is_on_disk_before_the_first_tick(tmp_path: Path) -> None:
    path = tmp_path / "fresh.mcap"
    writer = TrajectoryWriter(path, HEADER, MODEL_MJB_ZST, MODEL_XML)
    try:
        traj = read_trajectory(path)  # read while the writer is open, as after a crash
        assert traj.header == HEADER and traj.model_mjb == MODEL_MJB and len(traj) == 0
        assert traj.qpos.shape == (0, 0) and traj.truncated
    finally:
        writer.abort()


def test_writer_refuses_to_overwrite_or_write_after_close(episode: tuple[Path, Recorded]) -> None:
    path, _ = episode
    with pytest.raises(FileExistsError):
        TrajectoryWriter(path, HEADER, MODEL_MJB_ZST, MODEL_XML)
    other = path.with_name("other.mcap")
    writer = TrajectoryWriter(other, HEADER, MODEL_MJB_ZST, MODEL_XML)
    writer.close(OUTCOME)
    with pytest.raises(RuntimeError, match="closed"):
        writer.write_tick(T0_NS, state_pb2.SimState(), state_pb2.TaskStatus(), None)
    writer.abort()  # harmless after close
    traj = read_trajectory(other)
    assert not traj.truncated and traj.outcome == OUTCOME and len(traj) == 0


def test_writer_that_fails_to_start_leaves_no_stub(tmp_path: Path) -> None:
    path = tmp_path / "stub.mcap"
    with pytest.raises(AttributeError):
        TrajectoryWriter(path, HEADER, MODEL_MJB, None)  # type: ignore[arg-type]
    assert not path.exists()
