"""Episode recorder: one MCAP file per episode, written on the 100 Hz hot path.

Why it is shaped like this:

* A tick is written once per simulation tick for every session (30 sessions per CPU core), so it is one
  compiled call (``write_sim_tick``, ``ticks.put_sim_tick``): the SimState straight from MjData's arrays, the
  TaskStatus from its values, the input from its wire bytes, each framed as a Message record into the chunk's
  buffer, their offsets into its index rows. It does not go through ``mcap.writer.Writer.add_message``, whose
  pure-Python record framing costs about 4 µs per message, nor through protobuf messages; no lookups, clock
  reads or syscalls happen per message. ``write_tick`` writes the same bytes from messages.
* The file is still a plain MCAP file, byte for byte what ``Writer.add_attachment`` and ``Writer.add_message``
  would have produced (a test holds the two side by side): the ``mcap`` writer still writes the header,
  metadata, summary and footer. The Attachment, Chunk and MessageIndex records are built here
  (``_model_prefix``, ``_Chunk``, ``ticks`` and ``_close_chunk``); each closed chunk's ChunkIndex and statistics are
  handed to the writer (see ``_WriterIndexes``) so that the summary ``Writer.finish`` writes lists every
  chunk and counts every message. The one difference: a chunk that outgrows ``_MAX_CHUNK_BYTES`` (never at
  50-tick chunks) is cut after the tick that crossed it, where mcap would cut after the message, so a tick
  never straddles chunks.
* Every file of one model starts with the same bytes: magic, header and the model attachments (3 MB), built
  once per model with their CRCs and the sha256 state after them. The rest of the file goes through a running
  sha256 as it is written, so a closed writer knows its file's checksum (``digest``) and the upload does not
  read the file again to learn it.
* Crash safety comes from closing a chunk every ``flush_interval_ticks`` ticks and handing it to the OS.
  The OS page cache survives a SIGKILL of the process, so a killed worker loses at most the chunk in
  progress (0.5 s at the default of 50 ticks at 100 Hz) and readers recover every earlier chunk. The chunks
  reach the OS through one write-behind thread (``files.WRITE_BEHIND``), milliseconds behind: a write can wait
  in the kernel for seconds while the file system's journal commits, and a real-time tick thread that wrote
  them itself was seen blocked 2-3 s with all its sessions; a disk stalled that long at a SIGKILL takes what it
  held back too. ``close()`` and ``abort()`` wait for the file's writes before its fsync and its close. An fsync
  per chunk would only add power-loss safety at a cost the hot path cannot pay; the file is fsynced in
  ``close()``. Not after its header part: a file that holds nothing else has nothing a power loss could take,
  and that fsync at every episode start waited for the file system's journal (up to 0.8 s at 40 operators),
  holding up the thread that opens sessions and starts episodes.
* Chunks are LZ4-compressed by default: it costs about 30 µs per 50-tick chunk (< 1 µs per tick) and saves
  10-20 % on typical states; zstd saves a little more at six times the CPU, so it is left to offline tools.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import struct
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, cast

import lz4.frame  # type: ignore[import-untyped]
import mcap
import numpy as np
import zstandard
from google.protobuf.message import Message as ProtoMessage
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import AttachmentIndex, Channel, ChunkIndex, Schema, Statistics
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from vrx.v1 import episode_pb2, input_pb2, state_pb2
from vrx_schemas import trajectory
from vrx_schemas.trajectory import EpisodeHeader, EpisodeOutcome
from vrx_sim.files import WRITE_BEHIND, fsync_fd, write_through
from vrx_sim.protowire import as_uint8
from vrx_sim.recording import ticks

# Message classes of the channels, by topic; must match trajectory.CHANNELS (checked at import).
_MESSAGE_TYPES: dict[str, type[ProtoMessage]] = {
    trajectory.TOPIC_SIM_STATE: state_pb2.SimState,
    trajectory.TOPIC_TASK_STATUS: state_pb2.TaskStatus,
    trajectory.TOPIC_OPERATOR_INPUT: input_pb2.OperatorInput,
    trajectory.TOPIC_EVENTS: episode_pb2.EpisodeEvent,
}
if {t: m.DESCRIPTOR.full_name for t, m in _MESSAGE_TYPES.items()} != trajectory.CHANNELS:
    raise ImportError("vrx_sim.recording is out of step with vrx_schemas.trajectory.CHANNELS")
# Schemas as mcap-protobuf writes them (a FileDescriptorSet with dependencies), built once per process.
_SCHEMAS: dict[str, bytes] = {
    topic: build_file_descriptor_set(cls).SerializeToString() for topic, cls in _MESSAGE_TYPES.items()
}

# Upper bound of one chunk; chunks are normally cut by flush_interval_ticks long before this.
_MAX_CHUNK_BYTES = 4 * 1024 * 1024
_LIBRARY = "vrx-sim-worker"

# MCAP record framing (https://mcap.dev/spec), little endian throughout. Message records are framed by the
# compiled writers of `ticks`.
if int(Opcode.MESSAGE) != ticks.OP_MESSAGE:
    raise ImportError("vrx_sim.recording.ticks frames Message records with another opcode than mcap's")
_OP_MESSAGE_INDEX = int(Opcode.MESSAGE_INDEX)
# Chunk record up to its compression name: opcode, record length, message start time, message end time,
# uncompressed size, uncompressed CRC, compression name length; then the name, the records length, the records.
_CHUNK_HEAD = struct.Struct("<BQQQQII")
_U64 = struct.Struct("<Q")
_MESSAGE_INDEX_FIELDS = 2 + 4  # channel id, entries length in bytes; then (log time, offset) pairs
_MESSAGE_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, record length, then the fields above
# A chunk's buffer and index rows to start with (they grow as needed, and serve every chunk of the file).
_INITIAL_CHUNK_BYTES = 64 * 1024
_INITIAL_INDEX_ROWS = 256
_NO_BYTES = np.empty(0, dtype=np.uint8)


# Chunk compression exactly as mcap.writer.Writer applies it: the MCAP name and the function.
_COMPRESSORS: dict[CompressionType, tuple[bytes, Callable[[memoryview], bytes]]] = {
    CompressionType.NONE: (b"", bytes),
    CompressionType.LZ4: (b"lz4", lz4.frame.compress),
    CompressionType.ZSTD: (b"zstd", zstandard.compress),
}


@dataclass(frozen=True)
class _WriterIndexes:
    """The pieces of ``mcap.writer.Writer`` state that ``Writer.finish()`` writes the summary from and that
    ``Writer.add_message`` and ``Writer.add_attachment`` would otherwise keep: the statistics, the ChunkIndex list
    and the AttachmentIndex list.

    ``Writer`` has no public way to add a chunk built elsewhere, so they are reached through its (name-mangled)
    private attributes. Their names and types are checked when this module is imported, against a probe
    writer, so an mcap release that renames them fails at import with this message instead of writing a file
    with a wrong summary; the recording tests then compare the summary against what was written.
    """

    statistics: Statistics
    chunk_indexes: list[ChunkIndex]
    attachment_indexes: list[AttachmentIndex]

    @staticmethod
    def of(writer: Writer) -> _WriterIndexes:
        statistics = getattr(writer, "_Writer__statistics", None)
        chunk_indexes = getattr(writer, "_Writer__chunk_indices", None)
        attachment_indexes = getattr(writer, "_Writer__attachment_indexes", None)
        if (
            not isinstance(statistics, Statistics)
            or not isinstance(chunk_indexes, list)
            or not isinstance(attachment_indexes, list)
        ):
            raise ImportError(
                f"vrx_sim.recording hands its chunks and attachments to mcap.writer.Writer through the private "
                f"attributes __statistics, __chunk_indices and __attachment_indexes, which mcap "
                f"{mcap.__version__} does not have as expected"
            )
        return _WriterIndexes(statistics, chunk_indexes, attachment_indexes)


_WriterIndexes.of(Writer(io.BytesIO()))  # fail at import, not in the middle of an episode


@dataclass(frozen=True)
class _ModelPrefix:
    """The start every episode file of one model shares: magic, Header, and the two model attachments (the
    compiled model, 2.6 MB for the Panda scenes, and its XML), with the sha256 state after them and their
    summary index entries."""

    pieces: tuple[bytes, ...]
    sha256: hashlib._Hash
    attachment_indexes: tuple[AttachmentIndex, ...]


# Prefixes by the identity of the model bytes they hold (kept referenced here, so an id is never reused while
# cached). A process records a handful of worlds; the cap only bounds a process that records many models.
_PREFIXES: dict[tuple[int, int], tuple[bytes, str, _ModelPrefix]] = {}
_PREFIX_CACHE_SIZE = 16


def _model_prefix(model_mjb_zst: bytes, model_xml: str) -> _ModelPrefix:
    """The shared start of episode files of this model, built once per model (its CRCs and hash are ~60 ms of
    work on 12 MB, which every episode start used to repeat)."""
    key = (id(model_mjb_zst), id(model_xml))
    cached = _PREFIXES.get(key)
    if cached is not None and cached[0] is model_mjb_zst and cached[1] is model_xml:
        return cached[2]
    if not isinstance(model_mjb_zst, bytes) or not isinstance(model_xml, str):
        raise TypeError(
            f"the model attachments are bytes (compressed MJB) and str (XML), got "
            f"{type(model_mjb_zst).__name__} and {type(model_xml).__name__}"
        )
    start = io.BytesIO()
    writer = Writer(start)
    writer.start(profile=trajectory.PROFILE, library=_LIBRARY)
    writer.flush()  # type: ignore[no-untyped-call]
    pieces = [start.getvalue()]
    offset = len(pieces[0])
    now = time.time_ns()
    indexes = []
    for name, media_type, data in (
        (trajectory.ATTACHMENT_MODEL_MJB, trajectory.MEDIA_MJB, model_mjb_zst),
        (trajectory.ATTACHMENT_MODEL_XML, trajectory.MEDIA_XML, trajectory.compress_xml(model_xml)),
    ):
        # The Attachment record as Writer.add_attachment(now, now, name, media_type, data) frames it, without its
        # four in-memory copies of the data.
        head = RecordBuilder()
        head.write8(now)
        head.write8(now)
        head.write_prefixed_string(name)
        head.write_prefixed_string(media_type)
        head.write8(len(data))
        fields = head.end()  # type: ignore[no-untyped-call]
        length = len(fields) + len(data) + 4
        pieces += [bytes([Opcode.ATTACHMENT]) + _U64.pack(length) + fields, data]
        pieces.append(struct.pack("<I", zlib.crc32(data, zlib.crc32(fields))))
        indexes.append(
            AttachmentIndex(
                offset=offset, length=9 + length, create_time=now, log_time=now, data_size=len(data),
                name=name, media_type=media_type,
            )
        )  # fmt: skip
        offset += 9 + length
    digest = hashlib.sha256()
    for piece in pieces:
        digest.update(piece)
    prefix = _ModelPrefix(tuple(pieces), digest, tuple(indexes))
    if len(_PREFIXES) >= _PREFIX_CACHE_SIZE:
        _PREFIXES.pop(next(iter(_PREFIXES)))
    _PREFIXES[key] = (model_mjb_zst, model_xml, prefix)
    return prefix


# How long closing a handle waits for the write-behind thread (TrajectoryWriter._release), and the handles left
# open when that ran out.
ABORT_WAIT_S = 10.0
_UNWRITTEN: list[IO[bytes]] = []


class _HashingFile:
    """The episode file as the mcap writer and the chunk writer see it: what they write also updates the file's
    running sha256 (hashlib releases the GIL on blocks this size; ~0.1 ms per chunk), and goes to the file through
    the write-behind thread (files.WRITE_BEHIND), so that the tick thread that closes a chunk never waits on the
    disk; `wait` is where the file meets it (before the closing fsync). Its position is counted here."""

    def __init__(self, raw: IO[bytes], digest: hashlib._Hash) -> None:
        raw.flush()
        self._raw = raw
        self._fd = raw.fileno()
        self._position = raw.tell()
        self._digest = digest
        self._unwaited = False  # written since the last wait

    def write(self, data: bytes | bytearray | memoryview) -> int:
        self._digest.update(data)
        WRITE_BEHIND.write(self._fd, bytes(data))
        self._position += len(data)
        self._unwaited = True
        return len(data)

    def tell(self) -> int:
        return self._position

    def flush(self) -> None:
        """Nothing to do: what was written is on its way to the OS already (`wait` waits until it is there)."""

    def wait(self, timeout_s: float | None = None) -> bool:
        """True once everything written is in the OS's hands (at once where nothing was written since the last
        wait), False if timeout_s passed first; raises the error a write met."""
        if self._unwaited:
            if not WRITE_BEHIND.wait(self._fd, timeout_s):
                return False
            self._unwaited = False
        return True

    def fileno(self) -> int:
        return self._fd

    def digest(self) -> tuple[str, int]:
        """(sha256 hex, size) of everything written."""
        return self._digest.hexdigest(), self._position


class _Chunk:
    """The chunk in progress: its framed Message records in a uint8 buffer, and the index entries that locate
    them, as the compiled tick writers (`ticks`) keep them.

    Records and offsets are exactly those ``mcap``'s ChunkBuilder produces (offsets count from the start of the
    uncompressed records, and the first chunk starts with the Schema and Channel records). ``ticks`` holds
    ``log_time, state offset, status offset`` per tick, ``inputs`` ``log_time, offset`` per input (int64 rows,
    ``counts`` says how many), ``events`` the same flat in a list. ``index()`` turns them into the per-channel
    entries of the MessageIndex records, in order of each channel's first message (the order mcap writes them
    in). One buffer serves every chunk of a file: cleared once its chunk is written, grown when a tick finds no
    room.
    """

    __slots__ = ("buffer", "counts", "events", "inputs", "ticks")

    def __init__(self, prefix: bytes, flush_ticks: int) -> None:
        self.buffer = np.empty(max(_INITIAL_CHUNK_BYTES, 2 * len(prefix)), dtype=np.uint8)
        self.counts = np.zeros(ticks.CHUNK_COUNTERS, dtype=np.int64)
        self.counts[ticks.CHUNK_FLUSH_TICKS] = flush_ticks
        self.counts[ticks.CHUNK_LIMIT] = _MAX_CHUNK_BYTES
        rows = min(flush_ticks, _INITIAL_INDEX_ROWS)
        self.ticks = np.empty((rows, 3), dtype=np.int64)
        self.inputs = np.empty((rows, 2), dtype=np.int64)
        self.events: list[int] = []
        self.buffer[: len(prefix)] = np.frombuffer(prefix, dtype=np.uint8)
        self.counts[ticks.CHUNK_BYTES] = len(prefix)

    @property
    def empty(self) -> bool:
        return not self.counts[ticks.CHUNK_TICKS] and not self.events

    def records(self) -> memoryview:
        return self.buffer[: self.counts[ticks.CHUNK_BYTES]].data

    def clear(self) -> None:
        self.counts[[ticks.CHUNK_BYTES, ticks.CHUNK_TICKS, ticks.CHUNK_INPUTS]] = 0
        self.events = []

    def grow(self) -> None:
        """Room for more: twice the buffer, and twice the index rows where they are full (a kernel that found
        no room wrote nothing; it is called again after this)."""
        used = int(self.counts[ticks.CHUNK_BYTES])
        buffer = np.empty(2 * self.buffer.shape[0], dtype=np.uint8)
        buffer[:used] = self.buffer[:used]
        self.buffer = buffer
        for name, count in (("ticks", ticks.CHUNK_TICKS), ("inputs", ticks.CHUNK_INPUTS)):
            rows = getattr(self, name)
            if self.counts[count] >= rows.shape[0]:
                setattr(self, name, np.concatenate([rows, np.empty_like(rows)]))

    def index(
        self, state_id: int, status_id: int, input_id: int, event_id: int
    ) -> tuple[list[tuple[int, np.ndarray]], int, int]:
        """Per channel that has messages here, its ``(log_time, offset)`` rows, by first message; and the
        chunk's message start and end times (inputs share their tick's log time)."""
        rows = self.ticks[: self.counts[ticks.CHUNK_TICKS]]
        events = np.array(self.events, dtype=np.int64).reshape(-1, 2)
        channels = [
            (state_id, rows[:, [0, 1]]),
            (status_id, rows[:, [0, 2]]),
            (input_id, self.inputs[: self.counts[ticks.CHUNK_INPUTS]]),
            (event_id, events),
        ]
        entries = sorted(((c, e) for c, e in channels if len(e)), key=lambda item: int(item[1][0, 1]))
        times = np.concatenate([rows[:, 0], events[:, 0]])
        return entries, int(times.min()), int(times.max())


class TrajectoryWriter:
    """Writes one episode to ``path`` (which must not exist yet: a recorded episode is never overwritten).

    ``close(outcome)`` finishes a complete, indexed file; ``abort()`` (or leaving a ``with`` block without
    ``close``) stops quickly and leaves a file that readers report as interrupted.
    """

    def __init__(
        self,
        path: Path,
        header: EpisodeHeader,
        model_mjb_zst: bytes,
        model_xml: str,
        flush_interval_ticks: int = 50,
        *,
        compression: CompressionType = CompressionType.LZ4,
    ) -> None:
        if flush_interval_ticks < 1:
            raise ValueError(f"flush_interval_ticks must be >= 1, got {flush_interval_ticks}")
        self.path = Path(path)
        self._ticks = 0
        self._compression_name, self._compress = _COMPRESSORS[compression]
        self._closed = True  # until the file exists: __del__ must not touch what was never opened
        prefix = _model_prefix(model_mjb_zst, model_xml)
        self._raw: IO[bytes] = self.path.open("xb")
        self._closed = False
        self.digest: tuple[str, int] | None = None  # (sha256, size) of the file, once closed
        self._unsettled = False  # ended, its handle still open (see settle)
        try:
            # The file opens with the part every episode of this model shares (magic, header, the model
            # attachments: 3 MB), written as it is (in slices the kernel writes back as they go: see
            # files.write_through), its sha256 taken over from the shared part; everything after goes through the
            # file's running hash, so a closed file's checksum costs nothing to know.
            write_through(self._raw, prefix.pieces)
            self._file = _HashingFile(self._raw, prefix.sha256.copy())
            # The writer's own chunking stays on, so that the summary carries chunk indexes, but it never sees a
            # message, so it never writes a chunk: the Schema and Channel records it keeps for its first chunk
            # are written by _close_chunk instead (a copy in _Chunk's prefix). Chunks go straight to self._file,
            # which the writer also writes to directly; its own record buffer is empty between its calls, so the
            # records interleave as they would have. Its data-section CRC (off by default) would not cover them.
            # Its start() (magic and header) is in the shared part, and so are the attachments it indexes.
            self._writer = Writer(cast(IO[bytes], self._file), chunk_size=_MAX_CHUNK_BYTES, compression=compression)
            self._indexes = _WriterIndexes.of(self._writer)
            self._indexes.attachment_indexes.extend(prefix.attachment_indexes)
            self._indexes.statistics.attachment_count += len(prefix.attachment_indexes)
            definitions = RecordBuilder()  # the same records, for the first chunk built here
            ids = {topic: self._register(topic, cls, definitions) for topic, cls in _MESSAGE_TYPES.items()}
            self._state_id = ids[trajectory.TOPIC_SIM_STATE]
            self._status_id = ids[trajectory.TOPIC_TASK_STATUS]
            self._input_id = ids[trajectory.TOPIC_OPERATOR_INPUT]
            self._event_id = ids[trajectory.TOPIC_EVENTS]
            self._channels = np.array([self._state_id, self._status_id, self._input_id], dtype=np.int64)
            self._chunk = _Chunk(definitions.end(), flush_interval_ticks)  # type: ignore[no-untyped-call]
            self._writer.add_metadata(trajectory.METADATA_EPISODE, header.to_metadata())
            self._writer.flush()  # type: ignore[no-untyped-call]
        except BaseException:
            # Nothing was recorded yet: remove the stub so that a retry can create the file again.
            self._closed = True
            self._release()
            self.path.unlink(missing_ok=True)
            raise

    def _register(self, topic: str, cls: type[ProtoMessage], definitions: RecordBuilder) -> int:
        """Registers a protobuf channel the way mcap-protobuf does, so Foxglove and mcap readers decode it."""
        name, encoding, data = cls.DESCRIPTOR.full_name, SchemaEncoding.Protobuf, _SCHEMAS[topic]
        schema_id: int = self._writer.register_schema(name=name, encoding=encoding, data=data)
        Schema(id=schema_id, name=name, encoding=encoding, data=data).write(definitions)
        message_encoding = MessageEncoding.Protobuf
        channel_id: int = self._writer.register_channel(
            topic=topic, message_encoding=message_encoding, schema_id=schema_id
        )
        channel = Channel(
            id=channel_id, topic=topic, message_encoding=message_encoding, schema_id=schema_id, metadata={}
        )
        channel.write(definitions)
        return channel_id

    @property
    def ticks_written(self) -> int:
        return self._ticks

    def write_tick(
        self,
        log_time_ns: int,
        state: state_pb2.SimState | bytes,
        status: state_pb2.TaskStatus,
        operator_input: input_pb2.OperatorInput | None,
    ) -> None:
        """Records one tick from its messages (the state may come serialised). A session records through
        `write_sim_tick`, which writes the same bytes from the arrays and values."""
        self._check_open()
        data = state if isinstance(state, bytes) else state.SerializeToString()
        has_input = operator_input is not None
        payload = as_uint8(operator_input.SerializeToString()) if operator_input is not None else _NO_BYTES
        self._written(
            ticks.put_encoded_tick,
            log_time_ns, self._ticks, as_uint8(data), as_uint8(status.SerializeToString()), payload, has_input,
        )  # fmt: skip

    def write_sim_tick(
        self,
        log_time_ns: int,
        tick: int,
        time_s: float,
        state: ticks.SimArrays,
        phase: int,
        phase_name: np.ndarray,
        grasped: bool,
        success: bool,
        episode_time: float,
        input_seq: int,
        operator_input: np.ndarray | None,
    ) -> None:
        """Records one tick of a simulation: the SimState from MjData's arrays (`ticks.sim_arrays` of qpos, qvel,
        act, ctrl, and mocap_pos and mocap_quat flattened), the TaskStatus from its values (the phase name as UTF-8
        bytes), the operator input from its wire bytes (None: no new input). Hot path: one compiled call
        (`ticks.put_sim_tick`), the bytes `write_tick` writes for the same messages."""
        if self._closed:
            self._check_open()
        chunk = self._chunk
        has_input = 0 if operator_input is None else 1
        payload = operator_input if operator_input is not None else _NO_BYTES
        values = (self._ticks, tick, time_s, state.table, phase, phase_name, 1 if grasped else 0,
                  1 if success else 0, episode_time, input_seq, payload, has_input)  # fmt: skip
        result = ticks.put_sim_tick(chunk.buffer, chunk.counts, chunk.ticks, chunk.inputs, self._channels, log_time_ns,
                                    *values)  # fmt: skip
        if result == ticks.WRITTEN:
            self._ticks += 1
        else:  # DUE (written) or NO_ROOM (not): the rest as for any tick
            self._written(ticks.put_sim_tick, log_time_ns, *values, result=result)

    def _written(
        self, kernel: Callable[..., int], log_time_ns: int, *values: object, result: int | None = None
    ) -> None:
        """One tick through `kernel` into the chunk (its buffer grown until the tick fits), counted; the chunk
        closed if it is due. `result`: what the caller's own first call of the kernel returned."""
        chunk = self._chunk

        def call() -> int:
            return kernel(chunk.buffer, chunk.counts, chunk.ticks, chunk.inputs, self._channels, log_time_ns, *values)

        if result is None:
            result = call()
        while result == ticks.NO_ROOM:
            chunk.grow()
            result = call()
        self._ticks += 1
        if result == ticks.DUE:
            self._close_chunk()

    def write_event(self, log_time_ns: int, event: episode_pb2.EpisodeEvent) -> None:
        """Records an episode event; it goes into the chunk in progress, in order with the ticks."""
        self._check_open()
        payload = as_uint8(event.SerializeToString())
        chunk = self._chunk
        at = ticks.put_message(chunk.buffer, chunk.counts, self._event_id, 0, log_time_ns, payload)
        while at == ticks.NO_ROOM:
            chunk.grow()
            at = ticks.put_message(chunk.buffer, chunk.counts, self._event_id, 0, log_time_ns, payload)
        chunk.events += (log_time_ns, at)
        if chunk.counts[ticks.CHUNK_BYTES] > _MAX_CHUNK_BYTES:
            self._close_chunk()

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"trajectory {self.path} is closed")

    def _close_chunk(self) -> None:
        """Writes the chunk in progress (if it holds a message) and its message indexes, hands them to the OS,
        and registers its ChunkIndex and statistics with the mcap writer for the summary.

        Produces what ``Writer.flush()`` does for a chunk filled by ``Writer.add_message``. The chunk is cleared
        before it is written: a failed write loses it (as a crash would) rather than writing it twice.
        """
        chunk = self._chunk
        if chunk.empty:
            return
        records = chunk.records()
        size, crc = len(records), zlib.crc32(records)
        entries, start, end = chunk.index(self._state_id, self._status_id, self._input_id, self._event_id)
        name = self._compression_name
        compressed = self._compress(records)
        chunk.clear()
        body_length = _CHUNK_HEAD.size - 9 + len(name) + 8 + len(compressed)
        head = _CHUNK_HEAD.pack(Opcode.CHUNK, body_length, start, end, size, crc, len(name))
        chunk_length = 9 + body_length
        chunk_offset = self._file.tell()
        parts = [head, name, _U64.pack(len(compressed)), compressed]
        index_offsets: dict[int, int] = {}
        at = chunk_offset + chunk_length
        for channel_id, rows in entries:
            index_offsets[channel_id] = at
            n = 16 * len(rows)
            parts += (_MESSAGE_INDEX_HEAD.pack(_OP_MESSAGE_INDEX, _MESSAGE_INDEX_FIELDS + n, channel_id, n),
                      rows.astype("<u8").tobytes())  # fmt: skip
            at += 9 + _MESSAGE_INDEX_FIELDS + n
        self._file.write(b"".join(parts))
        self._indexes.chunk_indexes.append(
            ChunkIndex(
                message_start_time=start,
                message_end_time=end,
                chunk_start_offset=chunk_offset,
                chunk_length=chunk_length,
                message_index_offsets=index_offsets,
                message_index_length=at - chunk_offset - chunk_length,
                compression=name.decode(),
                compressed_size=len(compressed),
                uncompressed_size=size,
            )
        )
        stats = self._indexes.statistics
        stats.message_start_time = min(stats.message_start_time, start) if stats.message_count else start
        stats.message_end_time = max(stats.message_end_time, end)
        stats.chunk_count += 1
        counts = stats.channel_message_counts
        for channel_id, rows in entries:
            counts[channel_id] = counts.get(channel_id, 0) + len(rows)
            stats.message_count += len(rows)

    def close(self, outcome: EpisodeOutcome, durable: bool = True) -> None:
        """Writes the outcome after the last chunk, then the summary and footer, and makes the file durable: `end`
        then `settle`, for a caller that may wait on the disk."""
        self.end(outcome)
        self.settle(durable)

    def end(self, outcome: EpisodeOutcome) -> None:
        """Hands the outcome, summary and footer over after the last chunk, without waiting for the disk: the
        file's digest is known from here on, and the file is complete once `settle` (off a real-time thread, for
        one) has returned. The chunk in progress is closed first, so that a file holding the outcome record
        holds every tick."""
        if self._closed:
            raise RuntimeError(f"trajectory {self.path} is already closed")
        self._closed = True
        try:
            self._close_chunk()
            self._writer.add_metadata(trajectory.METADATA_OUTCOME, outcome.to_metadata())
            self._writer.finish()  # type: ignore[no-untyped-call]
        except BaseException:
            self._release()
            raise
        self.digest = self._file.digest()
        self._unsettled = True

    def settle(self, durable: bool = True) -> None:
        """After `end`: waits until every byte of the file is in the OS's hands, fsyncs it (`durable`) and closes
        the handle; raises the error a write met (the file then lacks what came after it)."""
        if not self._unsettled:
            raise RuntimeError(f"trajectory {self.path}: settle() comes once, after end()")
        self._unsettled = False
        try:
            self._file.wait()
            if durable:
                fsync_fd(self._file.fileno(), self.path)
        finally:
            self._release()

    def abort(self) -> None:
        """Stops without outcome or summary: the file reads back as interrupted (``truncated``, no outcome).

        The chunk in progress is still handed to the OS (well under a millisecond) so that no tick is lost; a
        failing disk must not prevent closing the handle, so write errors are swallowed here.
        """
        if self._closed:
            return
        self._closed = True
        try:
            self._close_chunk()
        except (OSError, ValueError):
            pass
        finally:
            self._release()

    def _release(self) -> None:
        """Closes the handle once the writes queued for it have landed: closed before, its number could be another
        file's when they do. Bounded (ABORT_WAIT_S), since the write-behind thread may be held in the kernel by
        a stalled disk: the handle then stays open for the bytes still to come. (At interpreter shutdown that
        thread no longer runs, and the wait writes the queue itself: `WriteBehind.wait`.) A failed write is not
        raised here (close() raised it already, abort() swallows it)."""
        written = True
        if hasattr(self, "_file"):  # a writer that failed before its file was set up has queued nothing
            with contextlib.suppress(OSError):
                written = self._file.wait(ABORT_WAIT_S)
        if written:
            self._raw.close()
        else:
            _UNWRITTEN.append(self._raw)

    def __enter__(self) -> TrajectoryWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.abort()

    def __del__(self) -> None:
        # A writer dropped without close() still hands its last chunk to the OS, as abort() does; at interpreter
        # shutdown (modules half torn down) the handle is closed all the same, by abort()'s finally.
        if not getattr(self, "_closed", True):
            with contextlib.suppress(Exception):  # nothing to report to at shutdown; the file reads as interrupted
                self.abort()
        elif getattr(self, "_unsettled", False):  # ended, never settled: its handle still waits for its writes
            self._unsettled = False
            with contextlib.suppress(Exception):
                self._release()
