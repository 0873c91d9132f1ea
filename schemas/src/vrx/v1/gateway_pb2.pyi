from vrx.v1 import episode_pb2 as _episode_pb2
from vrx.v1 import input_pb2 as _input_pb2
from vrx.v1 import state_pb2 as _state_pb2
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class NoticeKind(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    NOTICE_KIND_UNSPECIFIED: _ClassVar[NoticeKind]
    NOTICE_KIND_WORKER_LOST: _ClassVar[NoticeKind]
    NOTICE_KIND_INPUT_DROPPED: _ClassVar[NoticeKind]
NOTICE_KIND_UNSPECIFIED: NoticeKind
NOTICE_KIND_WORKER_LOST: NoticeKind
NOTICE_KIND_INPUT_DROPPED: NoticeKind

class Hello(_message.Message):
    __slots__ = ("token", "resume_token", "client")
    TOKEN_FIELD_NUMBER: _ClassVar[int]
    RESUME_TOKEN_FIELD_NUMBER: _ClassVar[int]
    CLIENT_FIELD_NUMBER: _ClassVar[int]
    token: str
    resume_token: str
    client: str
    def __init__(self, token: _Optional[str] = ..., resume_token: _Optional[str] = ..., client: _Optional[str] = ...) -> None: ...

class OpenSession(_message.Message):
    __slots__ = ("campaign_id", "robot", "task", "mode")
    CAMPAIGN_ID_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    TASK_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    campaign_id: str
    robot: str
    task: str
    mode: _episode_pb2.ControlMode
    def __init__(self, campaign_id: _Optional[str] = ..., robot: _Optional[str] = ..., task: _Optional[str] = ..., mode: _Optional[_Union[_episode_pb2.ControlMode, str]] = ...) -> None: ...

class Welcome(_message.Message):
    __slots__ = ("operator_id", "role", "name")
    OPERATOR_ID_FIELD_NUMBER: _ClassVar[int]
    ROLE_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    operator_id: str
    role: str
    name: str
    def __init__(self, operator_id: _Optional[str] = ..., role: _Optional[str] = ..., name: _Optional[str] = ...) -> None: ...

class SessionAssigned(_message.Message):
    __slots__ = ("session_id", "worker_id", "resume_token", "resumed", "robot", "task", "mode", "campaign_id", "reason")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    WORKER_ID_FIELD_NUMBER: _ClassVar[int]
    RESUME_TOKEN_FIELD_NUMBER: _ClassVar[int]
    RESUMED_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    TASK_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    CAMPAIGN_ID_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    worker_id: str
    resume_token: str
    resumed: bool
    robot: str
    task: str
    mode: _episode_pb2.ControlMode
    campaign_id: str
    reason: str
    def __init__(self, session_id: _Optional[str] = ..., worker_id: _Optional[str] = ..., resume_token: _Optional[str] = ..., resumed: _Optional[bool] = ..., robot: _Optional[str] = ..., task: _Optional[str] = ..., mode: _Optional[_Union[_episode_pb2.ControlMode, str]] = ..., campaign_id: _Optional[str] = ..., reason: _Optional[str] = ...) -> None: ...

class Notice(_message.Message):
    __slots__ = ("kind", "detail", "count")
    KIND_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    COUNT_FIELD_NUMBER: _ClassVar[int]
    kind: NoticeKind
    detail: str
    count: int
    def __init__(self, kind: _Optional[_Union[NoticeKind, str]] = ..., detail: _Optional[str] = ..., count: _Optional[int] = ...) -> None: ...

class GatewayError(_message.Message):
    __slots__ = ("code", "reason", "fatal")
    CODE_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    FATAL_FIELD_NUMBER: _ClassVar[int]
    code: int
    reason: str
    fatal: bool
    def __init__(self, code: _Optional[int] = ..., reason: _Optional[str] = ..., fatal: _Optional[bool] = ...) -> None: ...

class ClientMessage(_message.Message):
    __slots__ = ("hello", "open", "input", "control")
    HELLO_FIELD_NUMBER: _ClassVar[int]
    OPEN_FIELD_NUMBER: _ClassVar[int]
    INPUT_FIELD_NUMBER: _ClassVar[int]
    CONTROL_FIELD_NUMBER: _ClassVar[int]
    hello: Hello
    open: OpenSession
    input: _input_pb2.OperatorInput
    control: _episode_pb2.ControlRequest
    def __init__(self, hello: _Optional[_Union[Hello, _Mapping]] = ..., open: _Optional[_Union[OpenSession, _Mapping]] = ..., input: _Optional[_Union[_input_pb2.OperatorInput, _Mapping]] = ..., control: _Optional[_Union[_episode_pb2.ControlRequest, _Mapping]] = ...) -> None: ...

class ServerMessage(_message.Message):
    __slots__ = ("welcome", "session", "state", "event", "control", "notice", "error", "sent_ns")
    WELCOME_FIELD_NUMBER: _ClassVar[int]
    SESSION_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    EVENT_FIELD_NUMBER: _ClassVar[int]
    CONTROL_FIELD_NUMBER: _ClassVar[int]
    NOTICE_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    SENT_NS_FIELD_NUMBER: _ClassVar[int]
    welcome: Welcome
    session: SessionAssigned
    state: _state_pb2.SessionState
    event: _episode_pb2.EpisodeEvent
    control: _episode_pb2.ControlReply
    notice: Notice
    error: GatewayError
    sent_ns: int
    def __init__(self, welcome: _Optional[_Union[Welcome, _Mapping]] = ..., session: _Optional[_Union[SessionAssigned, _Mapping]] = ..., state: _Optional[_Union[_state_pb2.SessionState, _Mapping]] = ..., event: _Optional[_Union[_episode_pb2.EpisodeEvent, _Mapping]] = ..., control: _Optional[_Union[_episode_pb2.ControlReply, _Mapping]] = ..., notice: _Optional[_Union[Notice, _Mapping]] = ..., error: _Optional[_Union[GatewayError, _Mapping]] = ..., sent_ns: _Optional[int] = ...) -> None: ...
