"""The ROS 2 bag export, read back by two independent readers: rosbags' rosbag2 Reader (with its CDR
deserialiser) and the mcap library with the mcap_ros2 decoder (which decodes from the message definitions
stored in the file)."""

from __future__ import annotations

import hashlib
import json
from collections import Counter, defaultdict
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from vrx_replay.episode import EpisodeData, optical_from_mujoco
from vrx_replay.exporters import DatasetSpec, ExportError, make_exporter
from vrx_replay.testing import synthetic_episode

SPEC = DatasetSpec(name="vrobotix/stack-demo", robot="panda", fps=30.0, cameras=("front", "wrist"))
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
START_NS = 1_765_000_000_123_456_789


def episodes() -> list[tuple[EpisodeData, str]]:
    first = synthetic_episode(n_frames=5, cameras=SPEC.cameras, size=(16, 12), seed=0, episode_id="ep-a")
    first = replace(first, header={**first.header, "start_time_ns": START_NS})
    second = synthetic_episode(n_frames=4, cameras=SPEC.cameras, size=(16, 12), seed=1, episode_id="ep-b")
    return [(first, "train"), (second, "validation")]


def export(out_dir: Path, items: list[tuple[EpisodeData, str]], spec: DatasetSpec = SPEC) -> list[str]:
    exporter = make_exporter("rosbag", out_dir, spec)
    for episode, split in items:
        exporter.add_episode(episode, split)
    return exporter.finish()


def expected_stamps(episode: EpisodeData) -> list[int]:
    start = int(episode.header.get("start_time_ns", 0))
    return [start + round(t * 1e9) for t in episode.timestamps]


def rosbags_messages(bag: Path) -> dict[str, list[tuple[int, Any]]]:
    out: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    with Reader(bag) as reader:
        for connection, timestamp, raw in reader.messages():
            out[connection.topic].append((timestamp, TYPESTORE.deserialize_cdr(raw, connection.msgtype)))
    return out


def stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def test_export_is_one_bag_per_episode_with_an_index(tmp_path: Path) -> None:
    files = export(tmp_path, episodes())
    assert files == [
        "train/ep-a/ep-a.mcap",
        "train/ep-a/metadata.yaml",
        "validation/ep-b/ep-b.mcap",
        "validation/ep-b/metadata.yaml",
        "bags.json",
    ]
    assert all((tmp_path / f).is_file() for f in files)
    index = json.loads((tmp_path / "bags.json").read_text())
    assert [(b["path"], b["split"], b["frames"]) for b in index["bags"]] == [
        ("train/ep-a", "train", 5),
        ("validation/ep-b", "validation", 4),
    ]


def test_metadata_yaml_lists_every_topic_with_its_count(tmp_path: Path) -> None:
    export(tmp_path, episodes())
    info = yaml.safe_load((tmp_path / "train/ep-a/metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["ep-a.mcap"]
    assert info["starting_time"]["nanoseconds_since_epoch"] == START_NS
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    per_frame = ["/joint_states", "/action", "/tf"]
    for cam in SPEC.cameras:
        per_frame += [
            f"/{cam}/camera_info",
            f"/{cam}/image_raw",
            f"/{cam}/depth/image_raw",
            f"/{cam}/depth/camera_info",
        ]
    assert counts == {"/episode": 1, **dict.fromkeys(per_frame, 5)}
    assert info["message_count"] == sum(counts.values())
    types = {t["topic_metadata"]["name"]: t["topic_metadata"]["type"] for t in info["topics_with_message_count"]}
    assert types["/tf"] == "tf2_msgs/msg/TFMessage" and types["/front/image_raw"] == "sensor_msgs/msg/Image"
    assert json.loads(info["custom_data"]["vrobotix.episode"])["episode_id"] == "ep-a"


def test_rosbags_reader_reads_back_the_episode_values(tmp_path: Path) -> None:
    export(tmp_path, episodes())
    episode = episodes()[0][0]
    messages = rosbags_messages(tmp_path / "train/ep-a")
    stamps = expected_stamps(episode)

    joints = messages["/joint_states"]
    assert [t for t, _ in joints] == stamps and [stamp_ns(m) for _, m in joints] == stamps
    for k, (_, msg) in enumerate(joints):
        assert msg.name == list(episode.joint_names)
        np.testing.assert_array_equal(msg.position, episode.joint_position[k])
        np.testing.assert_array_equal(msg.velocity, episode.joint_velocity[k])
    for k, (_, msg) in enumerate(messages["/action"]):
        assert msg.name == list(episode.state_names)
        np.testing.assert_array_equal(msg.position, episode.action[k].astype(np.float64))

    for k, (_, msg) in enumerate(messages["/tf"]):
        by_child = {tr.child_frame_id: tr for tr in msg.transforms}
        assert {tr.header.frame_id for tr in msg.transforms} == {"world"}
        for i, body in enumerate(episode.body_names):
            tr = by_child[body].transform
            got = [tr.translation.x, tr.translation.y, tr.translation.z, tr.rotation.w, tr.rotation.x]
            got += [tr.rotation.y, tr.rotation.z]
            np.testing.assert_array_equal(got, episode.body_pose[k, i])
        for cam, frames in episode.cameras.items():
            tr = by_child[f"{cam}_optical_frame"].transform
            q = optical_from_mujoco(frames.quaternion[k])
            np.testing.assert_array_equal([tr.translation.x, tr.translation.y, tr.translation.z], frames.position[k])
            np.testing.assert_array_equal([tr.rotation.w, tr.rotation.x, tr.rotation.y, tr.rotation.z], q)

    for cam, frames in episode.cameras.items():
        rgb = messages[f"/{cam}/image_raw"]
        depth = messages[f"/{cam}/depth/image_raw"]
        for k in range(len(episode)):
            image = rgb[k][1]
            assert (image.encoding, image.height, image.width, image.step) == ("rgb8", 12, 16, 48)
            assert image.header.frame_id == f"{cam}_optical_frame"
            assert image.data.tobytes() == frames.rgb[k].tobytes()  # type: ignore[index]
            d = depth[k][1]
            assert (d.encoding, d.step, d.is_bigendian) == ("32FC1", 64, 0)
            metres = np.frombuffer(d.data.tobytes(), dtype="<f4").reshape(12, 16)
            want = frames.depth[k]  # type: ignore[index]
            np.testing.assert_array_equal(metres[want > 0], want[want > 0])
            assert np.isposinf(metres[want == 0]).all() and (want == 0).any()  # nothing hit: +inf (REP 118)
        info = messages[f"/{cam}/camera_info"][0][1]
        intr = frames.intrinsics
        np.testing.assert_array_equal(info.k.reshape(3, 3), intr.matrix())
        np.testing.assert_array_equal(info.p.reshape(3, 4)[:, :3], intr.matrix())
        assert (info.width, info.height, info.distortion_model) == (16, 12, "plumb_bob")
        assert not info.d.any()

    ((_, meta),) = messages["/episode"]
    assert json.loads(meta.data)["episode_id"] == "ep-a" and json.loads(meta.data)["success"] is True


@dataclass(frozen=True)
class Decoded:
    topic: str
    schema: str
    log_time_ns: int
    msg: Any


def mcap_messages(path: Path) -> tuple[list[Decoded], Any]:
    """Every message decoded by mcap_ros2 from the ros2msg schemas the file carries, and the file's summary."""
    with path.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        decoded = [
            Decoded(channel.topic, schema.name, message.log_time, msg)
            for schema, channel, message, msg in reader.iter_decoded_messages(log_time_order=True)
        ]
        return decoded, reader.get_summary()


def test_mcap_ros2_decoder_reads_the_same_messages(tmp_path: Path) -> None:
    export(tmp_path, episodes())
    episode = episodes()[1][0]
    decoded, summary = mcap_messages(tmp_path / "validation/ep-b/ep-b.mcap")
    counts = Counter(m.topic for m in decoded)
    assert counts["/episode"] == 1
    assert counts["/joint_states"] == counts["/tf"] == counts["/wrist/image_raw"] == len(episode)
    assert summary.statistics.message_count == len(decoded)
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    assert {m.schema for m in decoded if m.topic == "/tf"} == {"tf2_msgs/msg/TFMessage"}
    stamps = expected_stamps(episode)
    assert stamps[0] == 0  # no start time in the header: the bag's clock starts at 0
    joints = [m for m in decoded if m.topic == "/joint_states"]
    assert [m.log_time_ns for m in joints] == stamps
    for k, m in enumerate(joints):
        assert list(m.msg.name) == list(episode.joint_names)
        np.testing.assert_array_equal(np.asarray(m.msg.position), episode.joint_position[k])
    images = [m.msg for m in decoded if m.topic == "/wrist/image_raw"]
    for k, msg in enumerate(images):
        assert bytes(msg.data) == episode.cameras["wrist"].rgb[k].tobytes()  # type: ignore[index]
    info = next(m.msg for m in decoded if m.topic == "/front/camera_info")
    np.testing.assert_array_equal(np.reshape(info.k, (3, 3)), episode.cameras["front"].intrinsics.matrix())
    tf = next(m.msg for m in decoded if m.topic == "/tf")
    cube = next(t for t in tf.transforms if t.child_frame_id == "cube").transform
    pose = episode.body_pose[0, episode.body_names.index("cube")]
    got = [cube.translation.x, cube.translation.y, cube.translation.z, cube.rotation.w, cube.rotation.x]
    np.testing.assert_array_equal([*got, cube.rotation.y, cube.rotation.z], pose)


def test_segmentation_topic_when_the_spec_asks_for_it(tmp_path: Path) -> None:
    spec = replace(SPEC, cameras=("front",), modalities=("rgb", "depth", "segmentation"))
    episode = synthetic_episode(n_frames=3, cameras=("front",), size=(16, 12), episode_id="ep-s")
    export(tmp_path, [(episode, "train")], spec)
    seg = rosbags_messages(tmp_path / "train/ep-s")["/front/segmentation/image_raw"]
    assert len(seg) == 3 and seg[0][1].encoding == "32SC1"
    ids = np.frombuffer(seg[2][1].data.tobytes(), dtype="<i4").reshape(12, 16)
    np.testing.assert_array_equal(ids, episode.cameras["front"].segmentation[2])  # type: ignore[index]


def test_same_episodes_give_the_same_bytes(tmp_path: Path) -> None:
    digests = []
    for run in ("a", "b"):
        files = export(tmp_path / run, episodes())
        digests.append([hashlib.sha256((tmp_path / run / f).read_bytes()).hexdigest() for f in files])
    assert digests[0] == digests[1]


def test_refuses_what_it_cannot_write(tmp_path: Path) -> None:
    exporter = make_exporter("rosbag", tmp_path, SPEC)
    first, _ = episodes()[0]
    exporter.add_episode(first, "train")
    with pytest.raises(ExportError, match="twice"):
        exporter.add_episode(first, "validation")
    with pytest.raises(ExportError, match="episode id"):
        exporter.add_episode(replace(episodes()[1][0], episode_id="../escape"), "train")
    with pytest.raises(ExportError, match="fps is 15"):
        exporter.add_episode(replace(episodes()[1][0], fps=15.0), "train")
    assert exporter.finish() == ["train/ep-a/ep-a.mcap", "train/ep-a/metadata.yaml", "bags.json"]
    with pytest.raises(ExportError, match="no episodes"):
        make_exporter("rosbag", tmp_path / "empty", SPEC).finish()
    with pytest.raises(ExportError, match="empty folder"):  # a staging folder that was not cleared
        make_exporter("rosbag", tmp_path, SPEC).add_episode(first, "train")


def test_unnamed_bodies_get_a_frame_id_of_their_body_id(tmp_path: Path) -> None:
    episode = synthetic_episode(n_frames=2, cameras=("front",), size=(8, 6), episode_id="ep-u")
    episode = replace(episode, body_names=("link0", "", "hand", "cube"))
    export(tmp_path, [(episode, "train")], replace(SPEC, cameras=("front",)))
    (_, tf), _ = rosbags_messages(tmp_path / "train/ep-u")["/tf"]
    children = [t.child_frame_id for t in tf.transforms]
    assert children == ["link0", "body2", "hand", "cube", "front_optical_frame"]
