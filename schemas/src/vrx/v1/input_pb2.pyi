from vrx.v1 import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Controller(_message.Message):
    __slots__ = ("tracked", "pose", "trigger", "grip", "thumbstick_x", "thumbstick_y", "thumbstick_click", "primary", "secondary")
    TRACKED_FIELD_NUMBER: _ClassVar[int]
    POSE_FIELD_NUMBER: _ClassVar[int]
    TRIGGER_FIELD_NUMBER: _ClassVar[int]
    GRIP_FIELD_NUMBER: _ClassVar[int]
    THUMBSTICK_X_FIELD_NUMBER: _ClassVar[int]
    THUMBSTICK_Y_FIELD_NUMBER: _ClassVar[int]
    THUMBSTICK_CLICK_FIELD_NUMBER: _ClassVar[int]
    PRIMARY_FIELD_NUMBER: _ClassVar[int]
    SECONDARY_FIELD_NUMBER: _ClassVar[int]
    tracked: bool
    pose: _common_pb2.Pose
    trigger: float
    grip: float
    thumbstick_x: float
    thumbstick_y: float
    thumbstick_click: bool
    primary: bool
    secondary: bool
    def __init__(self, tracked: _Optional[bool] = ..., pose: _Optional[_Union[_common_pb2.Pose, _Mapping]] = ..., trigger: _Optional[float] = ..., grip: _Optional[float] = ..., thumbstick_x: _Optional[float] = ..., thumbstick_y: _Optional[float] = ..., thumbstick_click: _Optional[bool] = ..., primary: _Optional[bool] = ..., secondary: _Optional[bool] = ...) -> None: ...

class Hand(_message.Message):
    __slots__ = ("tracked", "wrist", "joints", "pinch")
    TRACKED_FIELD_NUMBER: _ClassVar[int]
    WRIST_FIELD_NUMBER: _ClassVar[int]
    JOINTS_FIELD_NUMBER: _ClassVar[int]
    PINCH_FIELD_NUMBER: _ClassVar[int]
    tracked: bool
    wrist: _common_pb2.Pose
    joints: _containers.RepeatedCompositeFieldContainer[_common_pb2.Pose]
    pinch: float
    def __init__(self, tracked: _Optional[bool] = ..., wrist: _Optional[_Union[_common_pb2.Pose, _Mapping]] = ..., joints: _Optional[_Iterable[_Union[_common_pb2.Pose, _Mapping]]] = ..., pinch: _Optional[float] = ...) -> None: ...

class OperatorInput(_message.Message):
    __slots__ = ("seq", "stamp_ns", "head", "left", "right", "left_hand", "right_hand")
    SEQ_FIELD_NUMBER: _ClassVar[int]
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    HEAD_FIELD_NUMBER: _ClassVar[int]
    LEFT_FIELD_NUMBER: _ClassVar[int]
    RIGHT_FIELD_NUMBER: _ClassVar[int]
    LEFT_HAND_FIELD_NUMBER: _ClassVar[int]
    RIGHT_HAND_FIELD_NUMBER: _ClassVar[int]
    seq: int
    stamp_ns: int
    head: _common_pb2.Pose
    left: Controller
    right: Controller
    left_hand: Hand
    right_hand: Hand
    def __init__(self, seq: _Optional[int] = ..., stamp_ns: _Optional[int] = ..., head: _Optional[_Union[_common_pb2.Pose, _Mapping]] = ..., left: _Optional[_Union[Controller, _Mapping]] = ..., right: _Optional[_Union[Controller, _Mapping]] = ..., left_hand: _Optional[_Union[Hand, _Mapping]] = ..., right_hand: _Optional[_Union[Hand, _Mapping]] = ...) -> None: ...
