"""ROS 2 bags: one rosbag2 folder per episode, MCAP storage with CDR messages of ROS 2 Jazzy's types.

Layout of the export:
    <split>/<episode_id>/<episode_id>.mcap, metadata.yaml   one bag per episode (rosbags' Writer names)
    bags.json                                               the dataset: its bags, splits and cameras

One bag per episode because that is what a ROS recording is: ``ros2 bag play`` replays one demonstration from
its start, tf buffers never mix two episodes, and every bag's clock starts at the episode's own epoch (the
header's ``start_time_ns`` if present, else 0: deterministic, never the wall clock).

Topics of a bag (frame ids: ``world``, the body names (``body_frames``), cameras ``<camera>_optical_frame``):
    /joint_states                 sensor_msgs/msg/JointState   every robot joint: position, velocity
    /action                       sensor_msgs/msg/JointState   the commanded targets (``state_names``: arm joints
                                                               and the gripper opening in [0, 1])
    /tf                           tf2_msgs/msg/TFMessage       world -> each body, world -> each camera's optical
                                                               frame (z forward, y down)
    /<camera>/image_raw           sensor_msgs/msg/Image        rgb8
    /<camera>/depth/image_raw     sensor_msgs/msg/Image        32FC1 metres (REP 118); +inf where nothing was
                                                               hit (the episode's 0), so depth_image_proc drops it
    /<camera>/segmentation/image_raw  sensor_msgs/msg/Image    32SC1 MuJoCo geom ids, -1 background (if asked)
    /<camera>/camera_info, /<camera>/depth/camera_info  sensor_msgs/msg/CameraInfo  pinhole K and P, no
                                                               distortion (plumb_bob, all zero)
    /episode                      std_msgs/msg/String          JSON metadata once, at the first frame, latched
                                                               (transient local) so a late subscriber gets it
Every message of frame k is stamped (header and log time) epoch + timestamps[k].
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np
from rosbags.interfaces import Connection, Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import Stores, get_typestore

from vrx_replay.episode import CameraFrames, EpisodeData, optical_from_mujoco
from vrx_replay.exporters.base import DatasetSpec, ExportError, register_exporter
from vrx_replay.exporters.hdf5_rosbag_checks import EpisodeLayout, check_episode, dataset_stem, path_component

FORMAT = "rosbag"
ROS_DISTRO_TYPES = Stores.ROS2_JAZZY
# rosbag2 metadata version: the lower of the two rosbags writes (they differ only in how QoS profiles are spelled).
BAG_VERSION: Final[Literal[8]] = 8
WORLD_FRAME = "world"
INDEX_FILE = "bags.json"
TYPESTORE = get_typestore(ROS_DISTRO_TYPES)

JOINT_STATE = "sensor_msgs/msg/JointState"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
STRING = "std_msgs/msg/String"

_INFINITE = QosTime(sec=2147483647, nsec=4294967295)  # rosbag2's "no deadline / lifespan" duration
LATCHED = Qos(
    history=QosHistory.KEEP_LAST,
    depth=1,
    reliability=QosReliability.RELIABLE,
    durability=QosDurability.TRANSIENT_LOCAL,
    deadline=_INFINITE,
    lifespan=_INFINITE,
    liveliness=QosLiveliness.AUTOMATIC,
    liveliness_lease_duration=_INFINITE,
    avoid_ros_namespace_conventions=False,
)

_T = TYPESTORE.types
Msg = Any


def optical_frame(camera: str) -> str:
    return f"{camera}_optical_frame"


def episode_epoch_ns(episode: EpisodeData) -> int:
    """The bag clock's origin: the recording's start time if its header has one, else 0."""
    return int(episode.header.get("start_time_ns", 0))


def stamps_ns(episode: EpisodeData) -> np.ndarray[Any, np.dtype[np.int64]]:
    return episode_epoch_ns(episode) + np.round(episode.timestamps * 1e9).astype(np.int64)


def header(stamp_ns: int, frame_id: str) -> Msg:
    time = _T["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    return _T["std_msgs/msg/Header"](stamp=time, frame_id=frame_id)


def joint_state(stamp_ns: int, names: tuple[str, ...], position: Any, velocity: Any | None = None) -> Msg:
    empty = np.zeros(0, dtype=np.float64)
    return _T[JOINT_STATE](
        header=header(stamp_ns, ""),
        name=list(names),
        position=np.asarray(position, dtype=np.float64),
        velocity=empty if velocity is None else np.asarray(velocity, dtype=np.float64),
        effort=empty,
    )


def transform(stamp_ns: int, child: str, pose: Any) -> Msg:
    """world -> child from a pose (x, y, z, qw, qx, qy, qz)."""
    p = [float(v) for v in pose]
    return _T["geometry_msgs/msg/TransformStamped"](
        header=header(stamp_ns, WORLD_FRAME),
        child_frame_id=child,
        transform=_T["geometry_msgs/msg/Transform"](
            translation=_T["geometry_msgs/msg/Vector3"](x=p[0], y=p[1], z=p[2]),
            rotation=_T["geometry_msgs/msg/Quaternion"](x=p[4], y=p[5], z=p[6], w=p[3]),
        ),
    )


def body_frames(body_names: tuple[str, ...]) -> list[str]:
    """tf frame ids of the bodies: their names; ``body<id>`` (MuJoCo's body id) for an unnamed body."""
    return [name or f"body{i + 1}" for i, name in enumerate(body_names)]


def tf_message(episode: EpisodeData, k: int, stamp_ns: int, optical: dict[str, Any]) -> Msg:
    """Every body's world pose at frame k, then every camera's optical frame."""
    frames = body_frames(episode.body_names)
    transforms = [transform(stamp_ns, frame, episode.body_pose[k, i]) for i, frame in enumerate(frames)]
    for name, cam in sorted(episode.cameras.items()):
        transforms.append(transform(stamp_ns, optical_frame(name), np.concatenate([cam.position[k], optical[name][k]])))
    return _T[TF_MESSAGE](transforms=transforms)


def image(stamp_ns: int, frame_id: str, pixels: np.ndarray[Any, Any], encoding: str) -> Msg:
    """A little-endian Image of an (H, W[, C]) array whose dtype matches ``encoding``."""
    data = np.ascontiguousarray(pixels, dtype=pixels.dtype.newbyteorder("<"))
    height, width = data.shape[:2]
    return _T[IMAGE](
        header=header(stamp_ns, frame_id),
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=0,
        step=data.nbytes // height,
        data=data.reshape(-1).view(np.uint8),
    )


def ros_depth(depth: np.ndarray[Any, np.dtype[np.float32]]) -> np.ndarray[Any, np.dtype[np.float32]]:
    """REP 118 depth: metres, +inf where the ray hit nothing (the episode's convention is 0 there)."""
    return np.where(depth > 0.0, depth, np.float32(np.inf)).astype(np.float32)


def camera_info(stamp_ns: int, cam: CameraFrames) -> Msg:
    """Pinhole intrinsics, no distortion, no rectification (R identity, P = [K | 0])."""
    k = cam.intrinsics.matrix()
    return _T[CAMERA_INFO](
        header=header(stamp_ns, optical_frame(cam.name)),
        height=cam.intrinsics.height,
        width=cam.intrinsics.width,
        distortion_model="plumb_bob",
        d=np.zeros(5),
        k=k.reshape(-1),
        r=np.eye(3).reshape(-1),
        p=np.hstack([k, np.zeros((3, 1))]).reshape(-1),
        binning_x=0,
        binning_y=0,
        roi=_T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )


def episode_metadata(episode: EpisodeData, split: str, spec: DatasetSpec) -> dict[str, Any]:
    return {
        "dataset": spec.name,
        **episode.metadata(split),
        "frames": len(episode),
        "state_names": list(episode.state_names),
        "header": episode.header,
    }


@dataclass(frozen=True)
class Topics:
    """The bag's connections, in the order messages of one frame are written."""

    joints: Connection
    action: Connection
    tf: Connection
    episode: Connection
    cameras: dict[str, dict[str, Connection]]  # camera -> stream ("rgb", "depth", ...) -> connection


def _add_topics(writer: Writer, spec: DatasetSpec) -> Topics:
    def add(topic: str, msgtype: str, qos: tuple[Qos, ...] = ()) -> Connection:
        return writer.add_connection(topic, msgtype, typestore=TYPESTORE, offered_qos_profiles=qos)

    joints, action, tf = add("/joint_states", JOINT_STATE), add("/action", JOINT_STATE), add("/tf", TF_MESSAGE)
    episode = add("/episode", STRING, (LATCHED,))
    cameras: dict[str, dict[str, Connection]] = {}
    for name in spec.cameras:
        streams = {"info": add(f"/{name}/camera_info", CAMERA_INFO)}
        if "rgb" in spec.modalities:
            streams["rgb"] = add(f"/{name}/image_raw", IMAGE)
        if "depth" in spec.modalities:
            streams["depth"] = add(f"/{name}/depth/image_raw", IMAGE)
            streams["depth_info"] = add(f"/{name}/depth/camera_info", CAMERA_INFO)
        if "segmentation" in spec.modalities:
            streams["segmentation"] = add(f"/{name}/segmentation/image_raw", IMAGE)
        cameras[name] = streams
    return Topics(joints, action, tf, episode, cameras)


def write_bag(path: Path, episode: EpisodeData, split: str, spec: DatasetSpec) -> None:
    """Write one episode as a rosbag2 folder at ``path`` (which must not exist yet)."""
    ser = TYPESTORE.serialize_cdr
    writer = Writer(path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
    # MCAP chunk compression (zstd), what ``ros2 bag record --storage-preset-profile`` does; readers decompress.
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    meta = json.dumps(episode_metadata(episode, split, spec), sort_keys=True, default=str)
    writer.set_custom_data("vrobotix.episode", meta)
    stamps = stamps_ns(episode)
    optical = {name: optical_from_mujoco(cam.quaternion) for name, cam in episode.cameras.items()}
    with writer:
        topics = _add_topics(writer, spec)
        writer.write(topics.episode, int(stamps[0]), ser(_T[STRING](data=meta), STRING))
        for k in range(len(episode)):
            t = int(stamps[k])
            js = joint_state(t, episode.joint_names, episode.joint_position[k], episode.joint_velocity[k])
            writer.write(topics.joints, t, ser(js, JOINT_STATE))
            writer.write(topics.action, t, ser(joint_state(t, episode.state_names, episode.action[k]), JOINT_STATE))
            writer.write(topics.tf, t, ser(tf_message(episode, k, t, optical), TF_MESSAGE))
            for name, streams in topics.cameras.items():
                _write_camera(writer, streams, episode.cameras[name], k, t)


def _write_camera(writer: Writer, streams: dict[str, Connection], cam: CameraFrames, k: int, t: int) -> None:
    ser = TYPESTORE.serialize_cdr
    frame = optical_frame(cam.name)
    info = ser(camera_info(t, cam), CAMERA_INFO)
    writer.write(streams["info"], t, info)
    if "rgb" in streams and cam.rgb is not None:
        writer.write(streams["rgb"], t, ser(image(t, frame, cam.rgb[k], "rgb8"), IMAGE))
    if "depth" in streams and cam.depth is not None:
        writer.write(streams["depth"], t, ser(image(t, frame, ros_depth(cam.depth[k]), "32FC1"), IMAGE))
        writer.write(streams["depth_info"], t, info)
    if "segmentation" in streams and cam.segmentation is not None:
        writer.write(streams["segmentation"], t, ser(image(t, frame, cam.segmentation[k], "32SC1"), IMAGE))


class RosbagExporter:
    """Writes each added episode as its own rosbag2 folder under ``<split>/<episode_id>/``."""

    format = FORMAT

    def __init__(self, out_dir: Path, spec: DatasetSpec) -> None:
        self.spec = spec
        self.out_dir = Path(out_dir)
        self._layout: EpisodeLayout | None = None
        self._bags: list[dict[str, Any]] = []
        self._files: list[str] | None = None

    def add_episode(self, episode: EpisodeData, split: str) -> None:
        if self._files is not None:
            raise ExportError(f"export {self.spec.name!r} is finished; start a new exporter to add episodes")
        layout = check_episode(self.spec, episode, split, self._layout)
        self._layout = self._layout or layout
        name = path_component(episode.episode_id, "episode id")
        if any(bag["episode_id"] == name for bag in self._bags):
            raise ExportError(f"episode {name!r} is in the export twice; each trajectory may be selected once")
        relative = f"{split}/{name}"
        path = self.out_dir / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            write_bag(path, episode, split, self.spec)
        except WriterError as err:
            raise ExportError(f"cannot write the bag of episode {name!r}: {err}; export into an empty folder") from err
        self._bags.append(
            {
                "path": relative,
                "episode_id": name,
                "split": split,
                "frames": len(episode),
                "duration_s": episode.duration_s,
                "success": episode.success,
                "files": [f"{relative}/{name}.mcap", f"{relative}/metadata.yaml"],
            }
        )

    def finish(self) -> list[str]:
        if self._files is not None:
            return list(self._files)
        if not self._bags:
            raise ExportError(f"export {self.spec.name!r} has no episodes; select at least one trajectory")
        index = {
            "dataset": dataset_stem(self.spec),
            "name": self.spec.name,
            "robot": self.spec.robot,
            "fps": self.spec.fps,
            "cameras": list(self.spec.cameras),
            "modalities": list(self.spec.modalities),
            "ros_types": ROS_DISTRO_TYPES.value,
            "bags": self._bags,
        }
        (self.out_dir / INDEX_FILE).write_text(json.dumps(index, indent=2, sort_keys=True) + "\n")
        self._files = [*(f for bag in self._bags for f in bag["files"]), INDEX_FILE]
        return list(self._files)


register_exporter(FORMAT, RosbagExporter)
