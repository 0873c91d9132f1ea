"""Trajectory recorder and reader: round trip, independent decoding, truncation, SIGKILL, corruption."""

from __future__ import annotations

import hashlib
import os
import signal
import struct
import subprocess
import sys
import textwrap
import threading
import time
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path
from types import SimpleNamespace

import lz4.frame  # type: ignore[import-untyped]
import numpy as np
import pytest
from google.protobuf.message import Message as ProtoMessage
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Chunk, Message, MessageIndex
from mcap.writer import CompressionType, Writer
from mcap_protobuf.decoder import DecoderFactory
from mcap_protobuf.schema import build_file_descriptor_set

from vrx.v1 import episode_pb2, input_pb2, state_pb2
from vrx_schemas import trajectory
from vrx_schemas.trajectory import EpisodeHeader, EpisodeOutcome
from vrx_sim.files import WRITE_BEHIND
from vrx_sim.recording import Trajectory, TrajectoryError, TrajectoryWriter, read_summary, read_trajectory
from vrx_sim.recording import writer as recording_writer
from vrx_sim.recording.ticks import sim_arrays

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
            trajectory.ATTACHMENT_MODEL_XML: (trajectory.MEDIA_XML, trajectory.compress_xml(MODEL_XML)),
        }
        # One chunk per 50 ticks: the crash-safety granularity.
        assert len(summary.chunk_indexes) == TICKS // 50


def wire(message: object) -> bytes:
    assert isinstance(message, ProtoMessage)
    return message.SerializeToString(deterministic=True)


def metadata_record_end(path: Path, name: str = trajectory.METADATA_OUTCOME) -> int:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    (index,) = [m for m in summary.metadata_indexes if m.name == name]
    return int(index.offset + index.length)


def test_truncated_file_yields_a_prefix_of_the_ticks(episode: tuple[Path, Recorded], tmp_path: Path) -> None:
    path, rec = episode
    data = path.read_bytes()
    outcome_end = metadata_record_end(path)
    header_end = metadata_record_end(path, trajectory.METADATA_EPISODE)
    cuts = [int(len(data) * 0.6), int(len(data) * 0.9), len(data) - 1, outcome_end - 1, outcome_end]
    cuts += list(range(600, len(data), 1_733))  # arbitrary bytes through attachments, chunks and summary
    cuts += [header_end - 1, header_end]
    recovered = []
    for cut in cuts:
        cut_path = tmp_path / f"cut-{cut}.mcap"
        cut_path.write_bytes(data[:cut])
        if cut < header_end:
            # Cut in the file's start (model attachments, then the episode header), which the writer makes
            # durable before the first tick: only a writer killed while starting leaves this, with no tick in it.
            with pytest.raises(TrajectoryError, match=r"lacks the episode header .*the file is cut before it"):
                read_trajectory(cut_path)
            continue
        traj = read_trajectory(cut_path)
        assert traj.truncated, cut
        # The outcome survives exactly when its record (written after the last chunk) is complete.
        assert traj.outcome == (OUTCOME if cut >= outcome_end else None), cut
        assert traj.header == HEADER
        assert (traj.model_mjb, traj.model_xml) == (MODEL_MJB, MODEL_XML)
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


LEFT_OPEN = """
import sys, time
from pathlib import Path
import numpy as np
sys.path.insert(0, {tests!r})
from test_recording import HEADER, MODEL_MJB_ZST, MODEL_XML, make_tick
from vrx_sim.recording import TrajectoryWriter

rng = np.random.default_rng(7)
writers = []  # still referenced when the interpreter shuts down: their finalisers close them then
for k in range(3):
    writer = TrajectoryWriter(Path(sys.argv[1]) / f"{{k}}.mcap", HEADER, MODEL_MJB_ZST, MODEL_XML)
    for i in range(40):
        writer.write_tick(time.time_ns(), *make_tick(i, rng), None)
    writers.append(writer)
"""


def test_writers_left_open_at_exit_keep_every_tick_and_do_not_hold_the_exit(tmp_path: Path) -> None:
    # At interpreter shutdown the write-behind thread no longer runs: each open writer waited ABORT_WAIT_S (10 s)
    # for it and its chunk in progress never landed (a file of no ticks). The finaliser now writes the queue.
    script = tmp_path / "left_open.py"
    script.write_text(textwrap.dedent(LEFT_OPEN.format(tests=str(Path(__file__).parent))))
    start = time.monotonic()
    subprocess.run([sys.executable, str(script), str(tmp_path)], check=True, timeout=120)
    assert time.monotonic() - start < recording_writer.ABORT_WAIT_S  # no writer waited its timeout out
    for k in range(3):
        traj = read_trajectory(tmp_path / f"{k}.mcap")
        assert traj.interrupted and traj.header == HEADER
        assert np.array_equal(traj.tick, np.arange(40, dtype=np.uint64)), k


def test_summary_gives_header_and_outcome_of_closed_files_only(episode: tuple[Path, Recorded], tmp_path: Path) -> None:
    path, _ = episode
    assert read_summary(path) == (HEADER, OUTCOME) == (read_trajectory(path).header, read_trajectory(path).outcome)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) - 100])  # the footer and part of the summary are gone
    aborted = tmp_path / "aborted.mcap"
    write_episode(aborted, ticks=20, outcome=None)
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"not an mcap file at all")
    for path in (cut, aborted, garbage):
        assert read_summary(path) is None, path.name  # read those whole: read_trajectory


def test_closed_writer_knows_its_files_checksum_and_an_aborted_one_does_not(tmp_path: Path) -> None:
    """The digest is taken as the bytes go out (from the shared start on), so it must be the file's exactly:
    the uploader takes it instead of reading the file again."""
    rng = np.random.default_rng(3)
    for i, close in enumerate((True, True, False)):  # the later files start from the cached shared start
        path = tmp_path / f"{i}.mcap"
        writer = TrajectoryWriter(path, HEADER, MODEL_MJB_ZST, MODEL_XML, flush_interval_ticks=7)
        for t in range(40):
            writer.write_tick(T0_NS + t, *make_tick(t, rng), make_input(t, rng) if t % 2 else None)
        writer.write_event(T0_NS + 40, episode_pb2.EpisodeEvent(tick=40, detail="done"))
        assert writer.digest is None
        if close:
            writer.close(OUTCOME, durable=False)
            data = path.read_bytes()
            assert writer.digest == (hashlib.sha256(data).hexdigest(), len(data))
            assert len(read_trajectory(path)) == 40
        else:
            writer.abort()
            assert writer.digest is None


def test_close_without_fsync_still_leaves_a_complete_file(tmp_path: Path) -> None:
    path = tmp_path / "fast.mcap"
    rng = np.random.default_rng(1)
    writer = TrajectoryWriter(path, HEADER, MODEL_MJB_ZST, MODEL_XML)
    for i in range(60):
        writer.write_tick(T0_NS + i, *make_tick(i, rng), None)
    writer.close(OUTCOME, durable=False)
    traj = read_trajectory(path)
    assert not traj.truncated and traj.outcome == OUTCOME and len(traj) == 60


def test_end_hands_the_last_bytes_over_without_waiting_on_the_disk_and_settle_waits(tmp_path: Path) -> None:
    """end() (the tick thread's part) returns while the kernel holds the writes up, the file's digest known;
    settle() (the closing thread's) returns once the file is complete, and comes once."""
    fifo = tmp_path / "slow-disk"
    os.mkfifo(fifo)
    reader = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
    fd = os.open(fifo, os.O_WRONLY)  # a pipe's writer waits in the kernel once its buffer (64 kB) is full
    path = tmp_path / "held.mcap"
    rng = np.random.default_rng(4)
    try:
        writer = TrajectoryWriter(path, HEADER, MODEL_MJB_ZST, MODEL_XML, flush_interval_ticks=7)
        for t in range(30):
            writer.write_tick(T0_NS + t, *make_tick(t, rng), None)
        WRITE_BEHIND.write(fd, b"x" * 200_000)  # what comes after waits behind a write the kernel holds
        start = time.monotonic()
        writer.end(OUTCOME)
        assert time.monotonic() - start < 0.5 and writer.digest is not None
        assert read_trajectory(path).truncated  # its last bytes are not written yet
        os.set_blocking(reader, True)
        got = 0
        while got < 200_000:
            got += len(os.read(reader, 1 << 16))
        writer.settle(durable=False)
        data = path.read_bytes()
        assert writer.digest == (hashlib.sha256(data).hexdigest(), len(data))
        traj = read_trajectory(path)
        assert not traj.truncated and traj.outcome == OUTCOME and len(traj) == 30
        with pytest.raises(RuntimeError, match="once, after end"):
            writer.settle()
    finally:
        os.close(fd)
        os.close(reader)


def test_header_part_is_on_disk_before_the_first_tick(tmp_path: Path) -> None:
    """The header goes out first, through the same in-order write-behind queue as every chunk after it: a file
    whose ticks reached the disk holds its header."""
    path = tmp_path / "fresh.mcap"
    writer = TrajectoryWriter(path, HEADER, MODEL_MJB_ZST, MODEL_XML)
    try:
        assert WRITE_BEHIND.wait(writer._raw.fileno(), timeout_s=10.0)  # what the write-behind thread holds landed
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
    with pytest.raises(TypeError, match="XML"):
        TrajectoryWriter(path, HEADER, MODEL_MJB, None)  # type: ignore[arg-type]
    assert not path.exists()


def test_summary_counts_every_message_and_its_chunk_indexes_locate_every_message(
    episode: tuple[Path, Recorded],
) -> None:
    """The chunks are built by TrajectoryWriter, the summary by mcap's Writer: they must agree exactly."""
    path, rec = episode
    by_topic: dict[str, Sequence[ProtoMessage]] = {
        trajectory.TOPIC_SIM_STATE: rec.states,
        trajectory.TOPIC_TASK_STATUS: rec.statuses,
        trajectory.TOPIC_OPERATOR_INPUT: rec.inputs,
        trajectory.TOPIC_EVENTS: rec.events,
    }
    total = sum(len(m) for m in by_topic.values())
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        stats = summary.statistics
        channel_of = {c.topic: c.id for c in summary.channels.values()}
        assert stats.message_count == total == 300 + 300 + 200 + 8
        assert stats.channel_message_counts == {channel_of[t]: len(m) for t, m in by_topic.items()}
        assert (stats.message_start_time, stats.message_end_time) == (rec.log_times[0], rec.log_times[-1])
        assert stats.chunk_count == len(summary.chunk_indexes) == TICKS // 50
        assert (stats.schema_count, stats.channel_count, stats.attachment_count, stats.metadata_count) == (4, 4, 2, 2)

        # Seek-read every chunk through its index alone: together they hold every message, in write order.
        seen: dict[int, list[bytes]] = {c: [] for c in summary.channels}
        for index in summary.chunk_indexes:
            f.seek(index.chunk_start_offset)
            ((_, opcode, body),) = split_records(f.read(index.chunk_length))
            assert opcode == Opcode.CHUNK
            chunk = Chunk.read(ReadDataStream(BytesIO(body)))
            assert (chunk.compression, len(chunk.data)) == (index.compression, index.compressed_size)
            assert (chunk.message_start_time, chunk.message_end_time) == (
                index.message_start_time,
                index.message_end_time,
            )
            records = lz4.frame.decompress(chunk.data)
            assert len(records) == chunk.uncompressed_size == index.uncompressed_size
            assert zlib.crc32(records) == chunk.uncompressed_crc
            messages: dict[int, Message] = {}
            for at, opcode, body in split_records(records):
                if opcode == Opcode.MESSAGE:
                    messages[at] = message = Message.read(ReadDataStream(BytesIO(body)), len(body))
                    seen[message.channel_id].append(message.data)
                    assert index.message_start_time <= message.log_time <= index.message_end_time
            assert min(m.log_time for m in messages.values()) == index.message_start_time
            assert max(m.log_time for m in messages.values()) == index.message_end_time
            # The message indexes follow the chunk back to back, one per channel, and locate each of its messages.
            chunk_end = index.chunk_start_offset + index.chunk_length
            f.seek(chunk_end)
            indexes = split_records(f.read(index.message_index_length))
            assert {opcode for _, opcode, _ in indexes} == {Opcode.MESSAGE_INDEX}
            located: dict[int, int] = {}
            for at, _, body in indexes:
                message_index = MessageIndex.read(ReadDataStream(BytesIO(body)))
                assert index.message_index_offsets[message_index.channel_id] == chunk_end + at
                for log_time, offset in message_index.records:
                    assert (messages[offset].channel_id, messages[offset].log_time) == (
                        message_index.channel_id,
                        log_time,
                    )
                    located[offset] = message_index.channel_id
            assert len(indexes) == len(index.message_index_offsets) and sorted(located) == sorted(messages)
        for topic, expected in by_topic.items():
            assert seen[channel_of[topic]] == [m.SerializeToString() for m in expected], topic
            # mcap's seeking reader picks the chunks of a topic by their message index offsets.
            assert [m.data for _, _, m in reader.iter_messages(topics=[topic])] == seen[channel_of[topic]]


def split_records(data: bytes) -> list[tuple[int, int, bytes]]:
    """(offset, opcode, body) of each record in `data`, which the records must fill exactly."""
    out, at = [], 0
    while at < len(data):
        opcode, length = struct.unpack_from("<BQ", data, at)
        out.append((at, opcode, data[at + 9 : at + 9 + length]))
        at += 9 + length
    assert at == len(data)
    return out


MESSAGE_TYPES: dict[str, type[ProtoMessage]] = {
    trajectory.TOPIC_SIM_STATE: state_pb2.SimState,
    trajectory.TOPIC_TASK_STATUS: state_pb2.TaskStatus,
    trajectory.TOPIC_OPERATOR_INPUT: input_pb2.OperatorInput,
    trajectory.TOPIC_EVENTS: episode_pb2.EpisodeEvent,
}


def reference_episode(
    path: Path,
    script: list[tuple[str, int, list[ProtoMessage]]],
    interval: int,
    close: bool,
    compression: CompressionType,
    plain_xml: bool = False,
) -> bytes:
    """What the recorder wrote through mcap's Writer.add_message before it framed its chunks itself (plain_xml:
    with the scene's XML uncompressed, as it was recorded before)."""
    with path.open("wb") as f:
        writer = Writer(f, chunk_size=4 * 1024 * 1024, compression=compression)
        writer.start(profile=trajectory.PROFILE, library="vrx-sim-worker")
        ids: dict[str, int] = {}
        for topic, cls in MESSAGE_TYPES.items():
            data = build_file_descriptor_set(cls).SerializeToString()
            schema_id = writer.register_schema(name=cls.DESCRIPTOR.full_name, encoding="protobuf", data=data)
            ids[topic] = writer.register_channel(topic=topic, message_encoding="protobuf", schema_id=schema_id)
        writer.add_attachment(T0_NS, T0_NS, trajectory.ATTACHMENT_MODEL_MJB, trajectory.MEDIA_MJB, MODEL_MJB_ZST)
        if plain_xml:  # as files were recorded before the XML was compressed
            xml = (trajectory.ATTACHMENT_MODEL_XML_PLAIN, trajectory.MEDIA_XML_PLAIN, MODEL_XML.encode())
        else:
            xml = (trajectory.ATTACHMENT_MODEL_XML, trajectory.MEDIA_XML, trajectory.compress_xml(MODEL_XML))
        writer.add_attachment(T0_NS, T0_NS, *xml)
        writer.add_metadata(trajectory.METADATA_EPISODE, HEADER.to_metadata())
        writer.flush()  # type: ignore[no-untyped-call]
        ticks = 0
        for kind, log_time, messages in script:
            if kind == "event":
                writer.add_message(ids[trajectory.TOPIC_EVENTS], log_time, messages[0].SerializeToString(), log_time, 0)
                continue
            for topic, message in zip(MESSAGE_TYPES, messages, strict=False):
                writer.add_message(ids[topic], log_time, message.SerializeToString(), log_time, ticks)
            ticks += 1
            if ticks % interval == 0:
                writer.flush()  # type: ignore[no-untyped-call]
        writer.flush()  # type: ignore[no-untyped-call]
        if close:
            writer.add_metadata(trajectory.METADATA_OUTCOME, OUTCOME.to_metadata())
            writer.finish()  # type: ignore[no-untyped-call]
    return path.read_bytes()


@pytest.mark.parametrize(
    ("ticks", "interval", "close", "compression"),
    [
        (300, 50, True, CompressionType.LZ4),
        (123, 7, False, CompressionType.LZ4),
        (61, 20, True, CompressionType.ZSTD),
        (45, 50, True, CompressionType.NONE),
        (0, 50, True, CompressionType.LZ4),
    ],
)
def test_file_is_byte_for_byte_what_mcap_add_message_writes(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    ticks: int,
    interval: int,
    close: bool,
    compression: CompressionType,
) -> None:
    """The hand-built chunks change nothing in the file: same records, offsets, indexes, statistics, summary."""
    rng = np.random.default_rng(5)
    script: list[tuple[str, int, list[ProtoMessage]]] = []
    for i in range(ticks):
        log_time = T0_NS + i * 10_000_000 - (3_000_000 if i % 13 == 0 else 0)  # wall clocks step back at times
        if i % 17 == 0:  # an event before the tick: its channel comes first in that chunk's indexes
            script.append(("event", log_time - 1, [episode_pb2.EpisodeEvent(tick=i, detail=f"before {i}")]))
        state, status = make_tick(i, rng)
        script.append(("tick", log_time, [state, status] + ([make_input(i, rng)] if i % 4 else [])))
    monkeypatch.setattr(recording_writer, "time", SimpleNamespace(time_ns=lambda: T0_NS))
    monkeypatch.setattr(recording_writer, "_PREFIXES", {})  # the shared start is built again, at T0_NS
    writer = TrajectoryWriter(
        tmp_path / "fast.mcap", HEADER, MODEL_MJB_ZST, MODEL_XML, interval, compression=compression
    )
    for kind, log_time, messages in script:
        if kind == "event":
            writer.write_event(log_time, messages[0])  # type: ignore[arg-type]
        else:
            tick_state, tick_status, *tick_input = messages
            operator_input = tick_input[0] if tick_input else None
            writer.write_tick(log_time, tick_state, tick_status, operator_input)  # type: ignore[arg-type]
    if close:
        writer.close(OUTCOME)
    else:
        writer.abort()
    expected = reference_episode(tmp_path / "reference.mcap", script, interval, close, compression)
    assert (tmp_path / "fast.mcap").read_bytes() == expected


def test_files_recorded_with_the_plain_xml_attachment_still_read(tmp_path: Path) -> None:
    rng = np.random.default_rng(8)
    ticks = [make_tick(i, rng) for i in range(60)]
    script: list[tuple[str, int, list[ProtoMessage]]] = [
        ("tick", T0_NS + i * 10_000_000, [state, status]) for i, (state, status) in enumerate(ticks)
    ]
    path = tmp_path / "plain.mcap"
    reference_episode(path, script, 50, True, CompressionType.LZ4, plain_xml=True)
    traj = read_trajectory(path)
    assert traj.model_xml == MODEL_XML and traj.model_mjb == trajectory.decompress_model(MODEL_MJB_ZST)
    assert len(traj) == 60 and traj.outcome == OUTCOME


def test_an_oversized_chunk_is_cut_between_ticks(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(recording_writer, "_MAX_CHUNK_BYTES", 20_000)
    path = tmp_path / "big.mcap"
    rng = np.random.default_rng(3)
    writer = TrajectoryWriter(path, HEADER, MODEL_MJB_ZST, MODEL_XML, flush_interval_ticks=1_000_000)
    states = []
    for i in range(100):
        state, status = make_tick(i, rng)
        writer.write_tick(T0_NS + i, state, status, make_input(i, rng))
        states.append(state)
    writer.close(OUTCOME)
    traj = read_trajectory(path)
    assert len(traj) == 100 and np.array_equal(bits(traj.qpos), bits(np.array([s.qpos for s in states])))
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.chunk_count == len(summary.chunk_indexes) > 1
        assert all(c.uncompressed_size < 20_000 + 2_000 for c in summary.chunk_indexes)
        counts = [0] * 100
        for _, _, message in reader.iter_messages():
            counts[message.sequence] += 1
        assert counts == [3] * 100 == [summary.statistics.message_count // 100] * 100


@pytest.mark.parametrize("scene", ["stack", "mocap"])
def test_sim_ticks_write_the_bytes_of_their_messages(
    scene: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`write_sim_tick` (arrays and values, compiled) writes the file `write_tick` writes from the messages that
    SerializeToString encodes: ticks 0 and beyond 2^7, 2^14, 2^35; times +0.0, -0.0, NaN; an empty phase name;
    inputs on some ticks; models with and without mocap and act; chunks cut by ticks and buffers that grow."""
    import mujoco

    from vrx_sim.world import shared_world

    if scene == "stack":
        model = shared_world("panda", "stack").model
    else:
        model = mujoco.MjModel.from_xml_string(
            '<mujoco><worldbody><body mocap="true"/><body mocap="true"/><body><joint name="j"/><geom size=".1"/></body>'
            '</worldbody><actuator><general joint="j" dyntype="filter" dynprm="0.1"/></actuator></mujoco>'
        )
        assert model.nmocap == 2 and model.na == 1
    monkeypatch.setattr(recording_writer, "_INITIAL_CHUNK_BYTES", 64)  # every buffer and index grows
    monkeypatch.setattr(recording_writer, "_INITIAL_INDEX_ROWS", 1)
    data = mujoco.MjData(model)
    arrays = sim_arrays(
        (data.qpos, data.qvel, data.act, data.ctrl, data.mocap_pos.reshape(-1), data.mocap_quat.reshape(-1))
    )
    phases = ["", "reach", "grasp \u00e9"]
    fast = TrajectoryWriter(tmp_path / "fast.mcap", HEADER, MODEL_MJB_ZST, MODEL_XML, flush_interval_ticks=4)
    slow = TrajectoryWriter(tmp_path / "slow.mcap", HEADER, MODEL_MJB_ZST, MODEL_XML, flush_interval_ticks=4)
    rng = np.random.default_rng(0)
    ticks = [(0, 0.0), (1, -0.0), (127, 0.37), (128, 1e-300), (20_000, 12.5), (2**35 + 3, float("nan"))] * 2
    for i, (tick, t) in enumerate(ticks):
        for name in ("qpos", "qvel", "act", "ctrl", "mocap_pos", "mocap_quat"):
            getattr(data, name)[...] = rng.normal(size=getattr(data, name).shape)
        data.qvel[0] = float("nan")
        data.time = t
        phase, grasped, success, episode_time = i % 3, i % 2 == 1, i % 4 == 3, [0.0, -0.0, t][i % 3]
        operator_input = make_input(i + 1, rng) if i % 3 else None
        input_seq = operator_input.seq if operator_input is not None else 0
        state = state_pb2.SimState(
            tick=tick,
            time=data.time,
            qpos=data.qpos.tolist(),
            qvel=data.qvel.tolist(),
            act=data.act.tolist(),
            ctrl=data.ctrl.tolist(),
            mocap_pos=data.mocap_pos.ravel().tolist(),
            mocap_quat=data.mocap_quat.ravel().tolist(),
        )
        status = state_pb2.TaskStatus(
            tick=tick, phase=phase, phase_name=phases[phase], grasped=grasped, success=success,
            episode_time=episode_time, input_seq=input_seq,
        )  # fmt: skip
        log_time = T0_NS + i * 10_000_000
        slow.write_tick(log_time, state, status, operator_input)
        wire_input = None if operator_input is None else np.frombuffer(operator_input.SerializeToString(), np.uint8)
        name = np.frombuffer(phases[phase].encode(), np.uint8)
        fast.write_sim_tick(
            log_time, tick, data.time, arrays, phase, name, grasped, success, episode_time, input_seq, wire_input
        )
        if i == 5:
            event = episode_pb2.EpisodeEvent(tick=tick, kind=episode_pb2.EVENT_KIND_GRASPED)
            slow.write_event(log_time, event)
            fast.write_event(log_time, event)
    slow.close(OUTCOME)
    fast.close(OUTCOME)
    assert (tmp_path / "fast.mcap").read_bytes() == (tmp_path / "slow.mcap").read_bytes()
    traj = read_trajectory(tmp_path / "fast.mcap")
    assert len(traj) == len(ticks) and traj.tick.tolist() == [tick for tick, _ in ticks]
    assert np.array_equal(bits(traj.qvel[:, 0]), bits(np.full(len(ticks), np.nan)))


def test_sim_arrays_take_only_what_the_compiled_writer_reads() -> None:
    """The writer reads the arrays through their addresses: anything but six 1-D contiguous float64 arrays is
    refused with what was wrong, before an address is taken."""
    good = [np.zeros(3) for _ in range(6)]
    table = sim_arrays(tuple(good)).table
    assert table.tolist() == [[a.ctypes.data, 3] for a in good]
    with pytest.raises(ValueError, match="six arrays"):
        sim_arrays(tuple(good[:5]))
    with pytest.raises(ValueError, match=r"mocap_quat is float64 \(2, 4\)"):  # not flattened
        sim_arrays((*good[:5], np.zeros((2, 4))))
    with pytest.raises(ValueError, match="mocap_quat is float32"):
        sim_arrays((*good[:5], np.zeros(3, dtype=np.float32)))
    with pytest.raises(ValueError, match=r"qpos is float64 \(3,\), not contiguous"):
        sim_arrays((np.zeros(6)[::2], *good[1:]))


def test_inputs_that_came_as_bytes_are_recorded_as_they_came(tmp_path: Path) -> None:
    """A session given an input's wire bytes records those bytes (here in another field order than
    SerializeToString's), once each, and records a message given alone by serialising it."""
    from vrx_sim.collect import scripted_operator
    from vrx_sim.session import SimSession
    from vrx_sim.world import shared_world

    session = SimSession(shared_world("panda", "push"), out_dir=tmp_path)
    session.start_episode(0)
    operator = scripted_operator(session, 0)
    sent: list[bytes] = []
    for tick in range(60):
        msg = operator.act(tick / 100)
        if msg is not None:
            if tick % 2:  # the stamp before the sequence number: valid protobuf, not SerializeToString's order
                rest = input_pb2.OperatorInput()
                rest.CopyFrom(msg)
                rest.ClearField("stamp_ns")
                wire = input_pb2.OperatorInput(stamp_ns=msg.stamp_ns).SerializeToString() + rest.SerializeToString()
                assert input_pb2.OperatorInput.FromString(wire) == msg and wire != msg.SerializeToString()
                session.offer_input(input_pb2.OperatorInput.FromString(wire), wire)
            else:
                wire = msg.SerializeToString()
                session.offer_input(msg)
            sent.append(wire)
        session.tick()
    session.end_episode()
    assert session.path is not None
    with session.path.open("rb") as f:
        recorded = [m.data for _, c, m in make_reader(f).iter_messages() if c.topic == trajectory.TOPIC_OPERATOR_INPUT]
    assert len(sent) > 20 and recorded == sent
