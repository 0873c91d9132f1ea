"""Episode reader: turns a trajectory MCAP file, complete or cut short, into numpy arrays and messages.

Why it walks the records itself instead of using ``mcap.reader``: the library readers either need the summary
(absent when the recorder was killed) or read a cut-off record as a short one without saying so, which would
turn a truncated tail into a spurious CRC error or silently wrong data. Here the record framing is checked
against the file size first, so the three cases stay distinct:

* a record that runs past the end of a file without a footer is truncation: every complete record before it
  is kept and ``truncated`` is set; this never raises;
* a complete chunk whose CRC or compression does not check out is corruption: ``TrajectoryError`` names the
  chunk's byte offset (a bad chunk is never skipped, since the arrays would silently miss ticks);
* a file that is not an MCAP trajectory of this profile, or lacks the episode header: ``TrajectoryError``.

A file whose footer is intact but whose records do not frame up to it is corrupted, not truncated.
"""

from __future__ import annotations

import hashlib
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any, TypeVar

import lz4.frame  # type: ignore[import-untyped]
import numpy as np
import zstandard
from google.protobuf.message import DecodeError
from google.protobuf.message import Message as ProtoMessage
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Header, Metadata, Schema

from vrx.v1 import episode_pb2, input_pb2, state_pb2
from vrx_schemas import trajectory
from vrx_schemas.trajectory import EpisodeHeader, EpisodeOutcome

_MAGIC = b"\x89MCAP0\r\n"
_RECORD = struct.Struct("<BQ")  # opcode, body length
_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK = struct.Struct("<QQQII")  # start time, end time, uncompressed size, uncompressed crc, compression len
_U64 = struct.Struct("<Q")
_U32 = struct.Struct("<I")
_FOOTER_RECORD = 9 + 20
_TOP_LEVEL = frozenset(
    (Opcode.HEADER, Opcode.METADATA, Opcode.ATTACHMENT, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE)
)
_PARSE_ERRORS = (McapError, struct.error, UnicodeDecodeError, IndexError, ValueError)

_P = TypeVar("_P", bound=ProtoMessage)


class TrajectoryError(ValueError):
    """The file is not a readable trajectory: not MCAP, not this profile, no episode header, or corrupted."""


@dataclass(frozen=True, eq=False)
class Trajectory:
    """One recorded episode. Arrays have one row per recorded tick, in the order the ticks were written."""

    header: EpisodeHeader
    outcome: EpisodeOutcome | None  # None when the episode was interrupted before its outcome was recorded
    truncated: bool  # the file ended mid-record or without a footer (killed, aborted or cut)
    model_mjb: bytes  # b"" only in a file truncated before its attachments
    model_xml: str
    tick: np.ndarray[Any, np.dtype[np.uint64]]
    log_time_ns: np.ndarray[Any, np.dtype[np.int64]]
    time: np.ndarray[Any, np.dtype[np.float64]]
    qpos: np.ndarray[Any, np.dtype[np.float64]]
    qvel: np.ndarray[Any, np.dtype[np.float64]]
    act: np.ndarray[Any, np.dtype[np.float64]]
    ctrl: np.ndarray[Any, np.dtype[np.float64]]
    mocap_pos: np.ndarray[Any, np.dtype[np.float64]]
    mocap_quat: np.ndarray[Any, np.dtype[np.float64]]
    statuses: list[state_pb2.TaskStatus] = field(repr=False)
    inputs: list[input_pb2.OperatorInput] = field(repr=False)
    events: list[episode_pb2.EpisodeEvent] = field(repr=False)

    @property
    def model_intact(self) -> bool:
        """The carried model hashes to the header's model_sha256: it is the model the episode ran on."""
        return hashlib.sha256(self.model_mjb).hexdigest() == self.header.model_sha256

    @property
    def interrupted(self) -> bool:
        return self.outcome is None

    @property
    def effective_outcome(self) -> EpisodeOutcome:
        """The recorded outcome, or for an interrupted file the one its last tick implies (a failed trial)."""
        if self.outcome is not None:
            return self.outcome
        ticks = int(self.tick[-1]) if len(self) else 0
        return EpisodeOutcome.interrupted(ticks, ticks / self.header.tick_hz)

    def __len__(self) -> int:
        return int(self.tick.shape[0])


@dataclass
class _Scan:
    """What the record walk found, undecoded: metadata, attachments, channels and message payloads."""

    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    schemas: dict[int, Schema] = field(default_factory=dict)
    messages: list[tuple[int, int, bytes]] = field(default_factory=list)  # channel id, log time, payload
    complete: bool = False


def read_trajectory(path: Path) -> Trajectory:
    """Reads a trajectory file; see the module docstring for how truncation and corruption are told apart."""
    path = Path(path)
    scan = _scan(path, path.read_bytes())
    return _assemble(path, scan)


def _scan(path: Path, data: bytes) -> _Scan:
    if data[:8] != _MAGIC:
        raise TrajectoryError(f"{path}: not an MCAP file (bad magic)")
    scan = _Scan()
    end = len(data)
    pos = 8
    first = True
    while True:
        if pos + 9 > end:
            break
        opcode, length = _RECORD.unpack_from(data, pos)
        body_end = pos + 9 + length
        if opcode == 0 or body_end > end:  # a cut-off record, or zero fill after the last write
            break
        body = memoryview(data)[pos + 9 : body_end]
        if first and opcode != Opcode.HEADER:
            raise TrajectoryError(f"{path}: not an MCAP file (no header record)")
        first = False
        if opcode == Opcode.FOOTER:
            scan.complete = data[body_end : body_end + 8] == _MAGIC
            break
        _read_record(path, pos, opcode, body, scan)
        pos = body_end
    if not scan.complete and _ends_with_footer(data):
        raise TrajectoryError(f"{path}: corrupted record framing at offset {pos} in a file with a footer")
    return scan


def _ends_with_footer(data: bytes) -> bool:
    at = len(data) - 8 - _FOOTER_RECORD
    return at >= 8 and data[-8:] == _MAGIC and _RECORD.unpack_from(data, at) == (Opcode.FOOTER, 20)


def _read_record(path: Path, pos: int, opcode: int, body: memoryview, scan: _Scan) -> None:
    if opcode == Opcode.CHUNK:
        _read_chunk(path, pos, body, scan)
        return
    if opcode not in _TOP_LEVEL:
        return  # indexes, statistics, data end: the walk does not need them
    try:
        stream = ReadDataStream(BytesIO(body))
        if opcode == Opcode.MESSAGE:  # not written by TrajectoryWriter (it chunks), but valid MCAP
            scan.messages.append(_message(body, 0, len(body)))
        elif opcode == Opcode.HEADER:
            profile = Header.read(stream).profile
            if profile != trajectory.PROFILE:
                raise TrajectoryError(f"{path}: MCAP profile {profile!r} is not {trajectory.PROFILE!r}")
        elif opcode == Opcode.METADATA:
            metadata = Metadata.read(stream)
            scan.metadata[metadata.name] = metadata.metadata
        elif opcode == Opcode.ATTACHMENT:
            (crc,) = _U32.unpack_from(body, len(body) - 4)
            if crc and crc != zlib.crc32(body[:-4]):
                raise TrajectoryError(f"{path}: CRC mismatch in the attachment at offset {pos}")
            attachment = Attachment.read(stream)
            scan.attachments[attachment.name] = attachment.data
        else:
            _add_definition(stream, opcode, scan)
    except _PARSE_ERRORS as exc:
        if isinstance(exc, TrajectoryError):
            raise
        raise TrajectoryError(f"{path}: corrupted {Opcode(opcode).name} record at offset {pos}: {exc}") from exc


def _add_definition(stream: ReadDataStream, opcode: int, scan: _Scan) -> None:
    if opcode == Opcode.SCHEMA:
        schema = Schema.read(stream)
        scan.schemas[schema.id] = schema
    else:
        channel = Channel.read(stream)
        scan.channels[channel.id] = channel


def _message(buf: bytes | memoryview, start: int, stop: int) -> tuple[int, int, bytes]:
    channel_id, _sequence, log_time, _publish_time = _MESSAGE.unpack_from(buf, start)
    return channel_id, log_time, bytes(buf[start + _MESSAGE.size : stop])


def _read_chunk(path: Path, pos: int, body: memoryview, scan: _Scan) -> None:
    where = f"{path}: chunk at offset {pos}"
    try:
        _start, _end, size, crc, name_len = _CHUNK.unpack_from(body, 0)
        compression = bytes(body[_CHUNK.size : _CHUNK.size + name_len]).decode()
        at = _CHUNK.size + name_len
        (records_len,) = _U64.unpack_from(body, at)
    except (struct.error, UnicodeDecodeError) as exc:
        raise TrajectoryError(f"{where}: corrupted chunk header: {exc}") from exc
    compressed = body[at + 8 : at + 8 + records_len]
    if len(compressed) != records_len:
        raise TrajectoryError(f"{where}: records length {records_len} exceeds the chunk record")
    records = _decompress(where, compression, compressed, size)
    if len(records) != size:
        raise TrajectoryError(f"{where}: decompressed to {len(records)} bytes, header says {size}")
    if crc and (actual := zlib.crc32(records)) != crc:
        raise TrajectoryError(f"{where}: CRC mismatch (stored {crc:#010x}, computed {actual:#010x})")
    _walk_chunk(where, records, scan)


def _decompress(where: str, compression: str, data: memoryview, size: int) -> bytes:
    try:
        if compression == "":
            return bytes(data)
        if compression == "lz4":
            out: bytes = lz4.frame.decompress(data)
            return out
        if compression == "zstd":
            return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    except (RuntimeError, zstandard.ZstdError) as exc:
        raise TrajectoryError(f"{where}: {compression} data does not decompress: {exc}") from exc
    raise TrajectoryError(f"{where}: unsupported compression {compression!r}")


def _walk_chunk(where: str, records: bytes, scan: _Scan) -> None:
    """Splits a verified chunk into its records. The CRC held, so a framing error here is a writer bug."""
    pos, end = 0, len(records)
    append = scan.messages.append
    while pos < end:
        if pos + 9 > end:
            raise TrajectoryError(f"{where}: record framing broken at chunk byte {pos}")
        opcode, length = _RECORD.unpack_from(records, pos)
        stop = pos + 9 + length
        if stop > end:
            raise TrajectoryError(f"{where}: record at chunk byte {pos} runs past the chunk")
        if opcode == Opcode.MESSAGE:
            append(_message(records, pos + 9, stop))
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            try:
                _add_definition(ReadDataStream(BytesIO(records[pos + 9 : stop])), opcode, scan)
            except _PARSE_ERRORS as exc:
                raise TrajectoryError(f"{where}: corrupted {Opcode(opcode).name} record: {exc}") from exc
        pos = stop


def _assemble(path: Path, scan: _Scan) -> Trajectory:
    """Decodes the scanned records into the episode's header, outcome, arrays and message lists."""
    try:
        header = EpisodeHeader.from_metadata(scan.metadata[trajectory.METADATA_EPISODE])
    except KeyError as exc:
        if trajectory.METADATA_EPISODE not in scan.metadata:
            cut = " (the file is cut before it)" if not scan.complete else ""
            raise TrajectoryError(
                f"{path}: lacks the episode header (metadata {trajectory.METADATA_EPISODE!r}){cut}"
            ) from exc
        raise TrajectoryError(f"{path}: episode header misses field {exc}") from exc
    except ValueError as exc:
        raise TrajectoryError(f"{path}: malformed episode header: {exc}") from exc
    outcome = None
    if (raw_outcome := scan.metadata.get(trajectory.METADATA_OUTCOME)) is not None:
        try:
            outcome = EpisodeOutcome.from_metadata(raw_outcome)
        except (KeyError, ValueError) as exc:
            raise TrajectoryError(f"{path}: malformed episode outcome: {exc!r}") from exc
    mjb = scan.attachments.get(trajectory.ATTACHMENT_MODEL_MJB)
    xml_zst = scan.attachments.get(trajectory.ATTACHMENT_MODEL_XML)
    xml = scan.attachments.get(trajectory.ATTACHMENT_MODEL_XML_PLAIN)  # files recorded before it was compressed
    if scan.complete and (mjb is None or (xml is None and xml_zst is None)):
        raise TrajectoryError(f"{path}: lacks the model attachments")
    model_mjb = b""
    try:
        if mjb:
            model_mjb = trajectory.decompress_model(mjb)
        if xml_zst:
            xml = trajectory.decompress_model(xml_zst)  # the XML's bytes: decoded once, below
    except Exception as exc:  # zstandard raises its own error type
        raise TrajectoryError(f"{path}: a model attachment does not decompress: {exc}") from exc
    by_topic = _group_by_topic(path, scan)
    states = _decode(path, trajectory.TOPIC_SIM_STATE, by_topic, state_pb2.SimState.FromString)
    matrix = _matrix_builder(path, states)
    return Trajectory(
        header=header,
        outcome=outcome,
        truncated=not scan.complete,
        model_mjb=model_mjb,
        model_xml=(xml or b"").decode(),
        tick=np.fromiter((s.tick for s in states), dtype=np.uint64, count=len(states)),
        log_time_ns=np.array(by_topic[trajectory.TOPIC_SIM_STATE][0], dtype=np.int64),
        time=np.fromiter((s.time for s in states), dtype=np.float64, count=len(states)),
        qpos=matrix("qpos"),
        qvel=matrix("qvel"),
        act=matrix("act"),
        ctrl=matrix("ctrl"),
        mocap_pos=matrix("mocap_pos"),
        mocap_quat=matrix("mocap_quat"),
        statuses=_decode(path, trajectory.TOPIC_TASK_STATUS, by_topic, state_pb2.TaskStatus.FromString),
        inputs=_decode(path, trajectory.TOPIC_OPERATOR_INPUT, by_topic, input_pb2.OperatorInput.FromString),
        events=_decode(path, trajectory.TOPIC_EVENTS, by_topic, episode_pb2.EpisodeEvent.FromString),
    )


def _group_by_topic(path: Path, scan: _Scan) -> dict[str, tuple[list[int], list[bytes]]]:
    """Log times and payloads per known topic, in file order; checks channel schemas against the layout."""
    topic_of: dict[int, str] = {}
    for channel in scan.channels.values():
        expected = trajectory.CHANNELS.get(channel.topic)
        if expected is None:
            continue  # a channel this layout does not define: left to whoever added it
        schema = scan.schemas.get(channel.schema_id)
        if schema is None or schema.name != expected or channel.message_encoding != "protobuf":
            found = schema.name if schema else f"schema id {channel.schema_id}"
            raise TrajectoryError(f"{path}: channel {channel.topic!r} carries {found}, expected {expected}")
        topic_of[channel.id] = channel.topic
    grouped: dict[str, tuple[list[int], list[bytes]]] = {t: ([], []) for t in trajectory.CHANNELS}
    for channel_id, log_time, payload in scan.messages:
        topic = topic_of.get(channel_id)
        if topic is None:
            if channel_id in scan.channels:
                continue
            raise TrajectoryError(f"{path}: message on undefined channel id {channel_id}")
        times, payloads = grouped[topic]
        times.append(log_time)
        payloads.append(payload)
    return grouped


def _decode(
    path: Path,
    topic: str,
    by_topic: dict[str, tuple[list[int], list[bytes]]],
    parse: Callable[[bytes], _P],
) -> list[_P]:
    payloads = by_topic[topic][1]
    try:
        return [parse(p) for p in payloads]
    except DecodeError as exc:
        raise TrajectoryError(f"{path}: undecodable message on {topic}: {exc}") from exc


def _matrix_builder(
    path: Path, states: list[state_pb2.SimState]
) -> Callable[[str], np.ndarray[Any, np.dtype[np.float64]]]:
    """Stacks one repeated field of every state into a (T, width) float64 array; widths must not change."""

    def matrix(name: str) -> np.ndarray[Any, np.dtype[np.float64]]:
        rows = [getattr(s, name) for s in states]
        width = len(rows[0]) if rows else 0
        out = np.empty((len(rows), width), dtype=np.float64)
        for i, row in enumerate(rows):
            if len(row) != width:
                raise TrajectoryError(f"{path}: {name} of tick row {i} has {len(row)} values, row 0 has {width}")
            out[i] = row
        return out

    return matrix


def read_summary(path: Path) -> tuple[EpisodeHeader, EpisodeOutcome] | None:
    """Header and outcome of a cleanly closed trajectory, from its summary section alone (a few kB read: no
    chunk, attachment or model is decoded); None for a file without a usable summary or without an outcome
    (cut short, interrupted): read those with read_trajectory."""
    from mcap.reader import SeekingReader

    try:
        with path.open("rb") as f:
            found = {m.name: m.metadata for m in SeekingReader(f).iter_metadata()}
        return (
            EpisodeHeader.from_metadata(found[trajectory.METADATA_EPISODE]),
            EpisodeOutcome.from_metadata(found[trajectory.METADATA_OUTCOME]),
        )
    except (McapError, KeyError, ValueError, struct.error):
        return None


def read_outline(path: Path) -> tuple[EpisodeHeader, EpisodeOutcome, bool]:
    """Header, effective outcome and whether the file is truncated: from the summary when the file was closed
    cleanly (~1 ms), else by reading it whole (read_trajectory: an interrupted file's outcome follows from its last
    tick). Raises TrajectoryError for a file that is not a readable trajectory."""
    summary = read_summary(path)
    if summary is not None:
        return (*summary, False)
    traj = read_trajectory(path)
    return traj.header, traj.effective_outcome, traj.truncated
