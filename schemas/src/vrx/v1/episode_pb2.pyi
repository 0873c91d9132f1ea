from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class ControlMode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    CONTROL_MODE_UNSPECIFIED: _ClassVar[ControlMode]
    CONTROL_MODE_CONTROLLER: _ClassVar[ControlMode]
    CONTROL_MODE_POSTURE: _ClassVar[ControlMode]
    CONTROL_MODE_HANDLE: _ClassVar[ControlMode]
    CONTROL_MODE_HYBRID: _ClassVar[ControlMode]

class EventKind(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    EVENT_KIND_UNSPECIFIED: _ClassVar[EventKind]
    EVENT_KIND_STARTED: _ClassVar[EventKind]
    EVENT_KIND_GRASPED: _ClassVar[EventKind]
    EVENT_KIND_RELEASED: _ClassVar[EventKind]
    EVENT_KIND_PHASE: _ClassVar[EventKind]
    EVENT_KIND_SUCCEEDED: _ClassVar[EventKind]
    EVENT_KIND_FAILED: _ClassVar[EventKind]
    EVENT_KIND_ENDED: _ClassVar[EventKind]
    EVENT_KIND_INPUT_REJECTED: _ClassVar[EventKind]
    EVENT_KIND_CLUTCH: _ClassVar[EventKind]
CONTROL_MODE_UNSPECIFIED: ControlMode
CONTROL_MODE_CONTROLLER: ControlMode
CONTROL_MODE_POSTURE: ControlMode
CONTROL_MODE_HANDLE: ControlMode
CONTROL_MODE_HYBRID: ControlMode
EVENT_KIND_UNSPECIFIED: EventKind
EVENT_KIND_STARTED: EventKind
EVENT_KIND_GRASPED: EventKind
EVENT_KIND_RELEASED: EventKind
EVENT_KIND_PHASE: EventKind
EVENT_KIND_SUCCEEDED: EventKind
EVENT_KIND_FAILED: EventKind
EVENT_KIND_ENDED: EventKind
EVENT_KIND_INPUT_REJECTED: EventKind
EVENT_KIND_CLUTCH: EventKind

class StartEpisode(_message.Message):
    __slots__ = ("task", "seed", "mode", "campaign_id", "robot")
    TASK_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    CAMPAIGN_ID_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    task: str
    seed: int
    mode: ControlMode
    campaign_id: str
    robot: str
    def __init__(self, task: _Optional[str] = ..., seed: _Optional[int] = ..., mode: _Optional[_Union[ControlMode, str]] = ..., campaign_id: _Optional[str] = ..., robot: _Optional[str] = ...) -> None: ...

class ControlRequest(_message.Message):
    __slots__ = ("seq", "start", "reset", "end")
    SEQ_FIELD_NUMBER: _ClassVar[int]
    START_FIELD_NUMBER: _ClassVar[int]
    RESET_FIELD_NUMBER: _ClassVar[int]
    END_FIELD_NUMBER: _ClassVar[int]
    seq: int
    start: StartEpisode
    reset: bool
    end: str
    def __init__(self, seq: _Optional[int] = ..., start: _Optional[_Union[StartEpisode, _Mapping]] = ..., reset: _Optional[bool] = ..., end: _Optional[str] = ...) -> None: ...

class EpisodeEvent(_message.Message):
    __slots__ = ("tick", "time", "kind", "detail")
    TICK_FIELD_NUMBER: _ClassVar[int]
    TIME_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    tick: int
    time: float
    kind: EventKind
    detail: str
    def __init__(self, tick: _Optional[int] = ..., time: _Optional[float] = ..., kind: _Optional[_Union[EventKind, str]] = ..., detail: _Optional[str] = ...) -> None: ...

class ControlReply(_message.Message):
    __slots__ = ("seq", "ok", "error", "episode_id")
    SEQ_FIELD_NUMBER: _ClassVar[int]
    OK_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    EPISODE_ID_FIELD_NUMBER: _ClassVar[int]
    seq: int
    ok: bool
    error: str
    episode_id: str
    def __init__(self, seq: _Optional[int] = ..., ok: _Optional[bool] = ..., error: _Optional[str] = ..., episode_id: _Optional[str] = ...) -> None: ...
