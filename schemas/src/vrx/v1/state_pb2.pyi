from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable
from typing import ClassVar as _ClassVar, Optional as _Optional

DESCRIPTOR: _descriptor.FileDescriptor

class SimState(_message.Message):
    __slots__ = ("tick", "time", "qpos", "qvel", "act", "ctrl", "mocap_pos", "mocap_quat")
    TICK_FIELD_NUMBER: _ClassVar[int]
    TIME_FIELD_NUMBER: _ClassVar[int]
    QPOS_FIELD_NUMBER: _ClassVar[int]
    QVEL_FIELD_NUMBER: _ClassVar[int]
    ACT_FIELD_NUMBER: _ClassVar[int]
    CTRL_FIELD_NUMBER: _ClassVar[int]
    MOCAP_POS_FIELD_NUMBER: _ClassVar[int]
    MOCAP_QUAT_FIELD_NUMBER: _ClassVar[int]
    tick: int
    time: float
    qpos: _containers.RepeatedScalarFieldContainer[float]
    qvel: _containers.RepeatedScalarFieldContainer[float]
    act: _containers.RepeatedScalarFieldContainer[float]
    ctrl: _containers.RepeatedScalarFieldContainer[float]
    mocap_pos: _containers.RepeatedScalarFieldContainer[float]
    mocap_quat: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, tick: _Optional[int] = ..., time: _Optional[float] = ..., qpos: _Optional[_Iterable[float]] = ..., qvel: _Optional[_Iterable[float]] = ..., act: _Optional[_Iterable[float]] = ..., ctrl: _Optional[_Iterable[float]] = ..., mocap_pos: _Optional[_Iterable[float]] = ..., mocap_quat: _Optional[_Iterable[float]] = ...) -> None: ...

class TaskStatus(_message.Message):
    __slots__ = ("tick", "phase", "phase_name", "grasped", "success", "episode_time", "input_seq")
    TICK_FIELD_NUMBER: _ClassVar[int]
    PHASE_FIELD_NUMBER: _ClassVar[int]
    PHASE_NAME_FIELD_NUMBER: _ClassVar[int]
    GRASPED_FIELD_NUMBER: _ClassVar[int]
    SUCCESS_FIELD_NUMBER: _ClassVar[int]
    EPISODE_TIME_FIELD_NUMBER: _ClassVar[int]
    INPUT_SEQ_FIELD_NUMBER: _ClassVar[int]
    tick: int
    phase: int
    phase_name: str
    grasped: bool
    success: bool
    episode_time: float
    input_seq: int
    def __init__(self, tick: _Optional[int] = ..., phase: _Optional[int] = ..., phase_name: _Optional[str] = ..., grasped: _Optional[bool] = ..., success: _Optional[bool] = ..., episode_time: _Optional[float] = ..., input_seq: _Optional[int] = ...) -> None: ...

class SessionState(_message.Message):
    __slots__ = ("tick", "sim_time", "body_pos", "body_quat", "phase", "phase_name", "episode_time", "success", "input_seq", "input_stamp_ns", "state_stamp_ns", "grasped")
    TICK_FIELD_NUMBER: _ClassVar[int]
    SIM_TIME_FIELD_NUMBER: _ClassVar[int]
    BODY_POS_FIELD_NUMBER: _ClassVar[int]
    BODY_QUAT_FIELD_NUMBER: _ClassVar[int]
    PHASE_FIELD_NUMBER: _ClassVar[int]
    PHASE_NAME_FIELD_NUMBER: _ClassVar[int]
    EPISODE_TIME_FIELD_NUMBER: _ClassVar[int]
    SUCCESS_FIELD_NUMBER: _ClassVar[int]
    INPUT_SEQ_FIELD_NUMBER: _ClassVar[int]
    INPUT_STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    STATE_STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    GRASPED_FIELD_NUMBER: _ClassVar[int]
    tick: int
    sim_time: float
    body_pos: _containers.RepeatedScalarFieldContainer[float]
    body_quat: _containers.RepeatedScalarFieldContainer[float]
    phase: int
    phase_name: str
    episode_time: float
    success: bool
    input_seq: int
    input_stamp_ns: int
    state_stamp_ns: int
    grasped: bool
    def __init__(self, tick: _Optional[int] = ..., sim_time: _Optional[float] = ..., body_pos: _Optional[_Iterable[float]] = ..., body_quat: _Optional[_Iterable[float]] = ..., phase: _Optional[int] = ..., phase_name: _Optional[str] = ..., episode_time: _Optional[float] = ..., success: _Optional[bool] = ..., input_seq: _Optional[int] = ..., input_stamp_ns: _Optional[int] = ..., state_stamp_ns: _Optional[int] = ..., grasped: _Optional[bool] = ...) -> None: ...
