"""Episode recorder: one MCAP file per episode, written on the 100 Hz hot path.

Why it is shaped like this:

* ``write_tick`` runs once per simulation tick for every session (30 sessions per CPU core), so it does
  the bare minimum: three ``SerializeToString`` calls and three ``add_message`` calls on pre-registered
  channel ids of the raw ``mcap`` writer (no per-call topic or schema lookups, no per-call syscalls).
* Crash safety comes from closing a chunk every ``flush_interval_ticks`` ticks and handing it to the OS.
  The OS page cache survives a SIGKILL of the process, so a killed worker loses at most the chunk in
  progress (0.5 s at the default of 50 ticks at 100 Hz) and readers recover every earlier chunk. An fsync
  per chunk would only add power-loss safety at a cost the hot path cannot pay; the file is fsynced after
  its header part and in ``close()``.
* Chunks are LZ4-compressed by default: it costs about 30 µs per 50-tick chunk (< 1 µs per tick) and saves
  10-20 % on typical states; zstd saves a little more at six times the CPU, so it is left to offline tools.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from types import TracebackType
from typing import IO

from google.protobuf.message import Message as ProtoMessage
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set
from vrx.v1 import episode_pb2, input_pb2, state_pb2
from vrx_schemas import trajectory
from vrx_schemas.trajectory import EpisodeHeader, EpisodeOutcome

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
        self._flush_interval = flush_interval_ticks
        self._ticks_since_flush = 0
        self._ticks = 0
        self._closed = True  # until the file exists: __del__ must not touch what was never opened
        self._file: IO[bytes] = self.path.open("xb")
        self._closed = False
        try:
            self._writer = Writer(self._file, chunk_size=_MAX_CHUNK_BYTES, compression=compression)
            self._writer.start(profile=trajectory.PROFILE, library=_LIBRARY)
            ids = {topic: self._register(topic, cls) for topic, cls in _MESSAGE_TYPES.items()}
            self._state_id = ids[trajectory.TOPIC_SIM_STATE]
            self._status_id = ids[trajectory.TOPIC_TASK_STATUS]
            self._input_id = ids[trajectory.TOPIC_OPERATOR_INPUT]
            self._event_id = ids[trajectory.TOPIC_EVENTS]
            self._writer.add_metadata(trajectory.METADATA_EPISODE, header.to_metadata())
            now = time.time_ns()
            self._writer.add_attachment(
                now, now, trajectory.ATTACHMENT_MODEL_MJB, trajectory.MEDIA_MJB, bytes(model_mjb_zst)
            )
            self._writer.add_attachment(
                now, now, trajectory.ATTACHMENT_MODEL_XML, trajectory.MEDIA_XML, model_xml.encode()
            )
            self._sync()
            _fsync_directory(self.path.parent)
        except BaseException:
            # Nothing was recorded yet: remove the stub so that a retry can create the file again.
            self._closed = True
            self._file.close()
            self.path.unlink(missing_ok=True)
            raise
        # Bound once: the hot path must not pay attribute lookups through the writer.
        self._add_message = self._writer.add_message

    def _register(self, topic: str, cls: type[ProtoMessage]) -> int:
        """Registers a protobuf channel the way mcap-protobuf does, so Foxglove and mcap readers decode it."""
        schema_id: int = self._writer.register_schema(
            name=cls.DESCRIPTOR.full_name,
            encoding=SchemaEncoding.Protobuf,
            data=_SCHEMAS[topic],
        )
        channel_id: int = self._writer.register_channel(
            topic=topic, message_encoding=MessageEncoding.Protobuf, schema_id=schema_id
        )
        return channel_id

    @property
    def ticks_written(self) -> int:
        return self._ticks

    def write_tick(
        self,
        log_time_ns: int,
        state: state_pb2.SimState,
        status: state_pb2.TaskStatus,
        operator_input: input_pb2.OperatorInput | None,
    ) -> None:
        """Records one tick. Hot path: no lookups, allocations or syscalls beyond the minimum."""
        if self._closed:
            raise RuntimeError(f"trajectory {self.path} is closed")
        add = self._add_message
        seq = self._ticks & 0xFFFFFFFF
        add(self._state_id, log_time_ns, state.SerializeToString(), log_time_ns, seq)
        add(self._status_id, log_time_ns, status.SerializeToString(), log_time_ns, seq)
        if operator_input is not None:
            add(self._input_id, log_time_ns, operator_input.SerializeToString(), log_time_ns, seq)
        self._ticks += 1
        self._ticks_since_flush += 1
        if self._ticks_since_flush >= self._flush_interval:
            self._ticks_since_flush = 0
            self._writer.flush()  # type: ignore[no-untyped-call]

    def write_event(self, log_time_ns: int, event: episode_pb2.EpisodeEvent) -> None:
        """Records an episode event; it goes into the chunk in progress, in order with the ticks."""
        if self._closed:
            raise RuntimeError(f"trajectory {self.path} is closed")
        self._add_message(self._event_id, log_time_ns, event.SerializeToString(), log_time_ns, 0)

    def close(self, outcome: EpisodeOutcome) -> None:
        """Writes the outcome after the last chunk, then the summary and footer, and makes the file durable.

        The chunk in progress is closed first so that a file holding the outcome record holds every tick.
        """
        if self._closed:
            raise RuntimeError(f"trajectory {self.path} is already closed")
        self._closed = True
        try:
            self._writer.flush()  # type: ignore[no-untyped-call]
            self._writer.add_metadata(trajectory.METADATA_OUTCOME, outcome.to_metadata())
            self._writer.finish()  # type: ignore[no-untyped-call]
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()

    def abort(self) -> None:
        """Stops without outcome or summary: the file reads back as interrupted (``truncated``, no outcome).

        The chunk in progress is still handed to the OS (well under a millisecond) so that no tick is lost; a
        failing disk must not prevent closing the handle, so write errors are swallowed here.
        """
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.flush()  # type: ignore[no-untyped-call]
        except (OSError, ValueError):
            pass
        finally:
            self._file.close()

    def _sync(self) -> None:
        self._writer.flush()  # type: ignore[no-untyped-call]
        os.fsync(self._file.fileno())

    def __enter__(self) -> TrajectoryWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.abort()

    def __del__(self) -> None:
        # A writer dropped without close() still hands its last chunk to the OS, as abort() does.
        if not getattr(self, "_closed", True):
            self.abort()


def _fsync_directory(directory: Path) -> None:
    """Makes the new directory entry durable too: a fsynced file in an unsynced directory can vanish."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
