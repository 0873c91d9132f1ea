from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable
from typing import ClassVar as _ClassVar, Optional as _Optional

DESCRIPTOR: _descriptor.FileDescriptor

class WorkerLoad(_message.Message):
    __slots__ = ("worker_id", "sessions", "capacity", "scenes", "tick_rate_hz", "late_ticks_pct", "draining", "tick_busy_pct", "working_ticks", "late_ticks", "tick_oncpu_pct", "realtime", "tick_phase", "zenoh_realtime", "realtime_cap_pct", "session_tick_us", "late_ticks_host", "late_ticks_behind")
    WORKER_ID_FIELD_NUMBER: _ClassVar[int]
    SESSIONS_FIELD_NUMBER: _ClassVar[int]
    CAPACITY_FIELD_NUMBER: _ClassVar[int]
    SCENES_FIELD_NUMBER: _ClassVar[int]
    TICK_RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    LATE_TICKS_PCT_FIELD_NUMBER: _ClassVar[int]
    DRAINING_FIELD_NUMBER: _ClassVar[int]
    TICK_BUSY_PCT_FIELD_NUMBER: _ClassVar[int]
    WORKING_TICKS_FIELD_NUMBER: _ClassVar[int]
    LATE_TICKS_FIELD_NUMBER: _ClassVar[int]
    TICK_ONCPU_PCT_FIELD_NUMBER: _ClassVar[int]
    REALTIME_FIELD_NUMBER: _ClassVar[int]
    TICK_PHASE_FIELD_NUMBER: _ClassVar[int]
    ZENOH_REALTIME_FIELD_NUMBER: _ClassVar[int]
    REALTIME_CAP_PCT_FIELD_NUMBER: _ClassVar[int]
    SESSION_TICK_US_FIELD_NUMBER: _ClassVar[int]
    LATE_TICKS_HOST_FIELD_NUMBER: _ClassVar[int]
    LATE_TICKS_BEHIND_FIELD_NUMBER: _ClassVar[int]
    worker_id: str
    sessions: int
    capacity: int
    scenes: _containers.RepeatedScalarFieldContainer[str]
    tick_rate_hz: float
    late_ticks_pct: float
    draining: bool
    tick_busy_pct: float
    working_ticks: int
    late_ticks: int
    tick_oncpu_pct: float
    realtime: bool
    tick_phase: float
    zenoh_realtime: bool
    realtime_cap_pct: float
    session_tick_us: float
    late_ticks_host: int
    late_ticks_behind: int
    def __init__(self, worker_id: _Optional[str] = ..., sessions: _Optional[int] = ..., capacity: _Optional[int] = ..., scenes: _Optional[_Iterable[str]] = ..., tick_rate_hz: _Optional[float] = ..., late_ticks_pct: _Optional[float] = ..., draining: _Optional[bool] = ..., tick_busy_pct: _Optional[float] = ..., working_ticks: _Optional[int] = ..., late_ticks: _Optional[int] = ..., tick_oncpu_pct: _Optional[float] = ..., realtime: _Optional[bool] = ..., tick_phase: _Optional[float] = ..., zenoh_realtime: _Optional[bool] = ..., realtime_cap_pct: _Optional[float] = ..., session_tick_us: _Optional[float] = ..., late_ticks_host: _Optional[int] = ..., late_ticks_behind: _Optional[int] = ...) -> None: ...
