"""robomimic HDF5: one ``<dataset>.hdf5`` file in the layout robomimic's readers expect (robomimic itself is not
needed to write or read it; h5py is). <dataset> is the dataset's name, or its last part for a repository id.

Layout (robomimic's names; what we add is marked "ours"):
    data                attrs total (frames of all demos), env_args (JSON: env_name, type, env_kwargs)
    data/demo_<i>       i from 0 in the order episodes were added
        attrs           num_samples, model_file (the scene's MJCF, target markers placed: ``episode_model_file``),
                        ours: episode_id, operator_id, success, ...
        states          (T, 1 + nq + nv) float64: time, qpos, qvel (robomimic's flattened MuJoCo state)
        actions         (T, A) the commanded joint targets + gripper opening (``EpisodeData.action``)
        rewards, dones  (T,) reward as replayed; done is 1 on the last frame only (the episode ends there)
        obs/<key>       see ``observations``; images chunked per frame and gzip-compressed
        next_obs/<key>  obs shifted by one frame, the last frame repeated: HDF5 virtual datasets over obs, so the
                        next observations cost no space (robomimic loads them by default)
    mask/train, mask/valid   demo names (bytes) of each split, robomimic's filter keys

Quaternions in obs are x, y, z, w (robomimic's and robosuite's order); ``EpisodeData`` holds w, x, y, z.
Depth is float32 metres, lossless, 0 where nothing was hit, shaped (T, H, W, 1) as robomimic's depth modality.
The file is byte-identical for the same episodes in the same order (no times stored in objects or attributes).
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from dataclasses import replace
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from vrx_replay.episode import EpisodeData, optical_from_mujoco
from vrx_replay.exporters.base import DatasetSpec, ExportError, register_exporter
from vrx_replay.exporters.hdf5_rosbag_checks import EpisodeLayout, check_episode, dataset_stem

FORMAT = "hdf5"
# Not one of robomimic's EnvType values (1 robosuite, 2 gym, 3 ig_momart): training reads the file as is, but a
# robomimic rollout needs an environment class for VRobotix scenes registered under this type.
ENV_TYPE = 4
MASK_NAMES = {"train": "train", "validation": "valid"}
IMAGE_COMPRESSION: dict[str, Any] = {"compression": "gzip", "compression_opts": 4}
# h5py's default (earliest) cannot hold virtual datasets; 1.10 is the oldest HDF5 that can (2017).
LIBVER = ("v110", "v110")


def xyzw(quaternion: np.ndarray[Any, Any]) -> np.ndarray[Any, Any]:
    """w, x, y, z -> x, y, z, w along the last axis."""
    return np.ascontiguousarray(quaternion[..., [1, 2, 3, 0]])


def _parse(model_xml: str) -> ET.Element:
    try:
        return ET.fromstring(model_xml)
    except ET.ParseError as err:
        raise ExportError(f"model_xml is not valid MJCF ({err}); the replay must carry MjSpec.to_xml") from None


def free_bodies(model_xml: str) -> set[str]:
    """Names of the bodies with a free joint in an MJCF: the task's loose objects (cubes), not robot links."""
    names = set()
    for body in _parse(model_xml).iter("body"):
        joints = [j for j in body if j.tag == "freejoint" or (j.tag == "joint" and j.get("type") == "free")]
        if joints and body.get("name"):
            names.add(str(body.get("name")))
    return names


def mocap_bodies(model_xml: str) -> set[str]:
    """Names of the mocap bodies of an MJCF: the task's markers (targets), placed per episode."""
    return {str(b.get("name")) for b in _parse(model_xml).iter("body") if b.get("mocap") == "true" and b.get("name")}


def episode_model_file(episode: EpisodeData) -> str:
    """The scene's MJCF with each mocap body at its pose of the episode's first frame.

    robomimic restores a demo from ``model_file`` and ``states`` (qpos, qvel) alone; mocap poses are in neither,
    and the tasks move their target markers per episode without recompiling, so they are written into the model
    (as robosuite's per-episode model files hold their object placements). Unchanged without mocap bodies."""
    mocap = mocap_bodies(episode.model_xml)
    if not mocap:
        return episode.model_xml
    root = _parse(episode.model_xml)
    for body in root.iter("body"):
        name = body.get("name")
        if name not in mocap or name not in episode.body_names:
            continue
        pose = episode.body_pose[0, episode.body_names.index(name)]
        for alternative in ("euler", "axisangle", "xyaxes", "zaxis"):  # the orientation is given as quat only
            body.attrib.pop(alternative, None)
        body.set("pos", " ".join(repr(float(v)) for v in pose[:3]))
        body.set("quat", " ".join(repr(float(v)) for v in pose[3:]))
    return ET.tostring(root, encoding="unicode")


def mujoco_states(episode: EpisodeData) -> np.ndarray[Any, np.dtype[np.float64]]:
    """robomimic's ``states``: time, qpos, qvel per frame (what robosuite's ``sim.get_state().flatten()`` holds)."""
    return np.concatenate([episode.timestamps[:, None], episode.qpos, episode.qvel], axis=1).astype(np.float64)


def observations(episode: EpisodeData, spec: DatasetSpec) -> dict[str, np.ndarray[Any, Any]]:
    """robomimic's obs keys for one episode, in a fixed order.

    robot0_joint_pos/vel: the arm joints (``state_names`` without the gripper) from the full joint state;
    robot0_gripper_qpos/qvel: the remaining robot joints (the fingers), as robosuite's; robot0_gripper_opening:
    the policy's gripper value in [0, 1] (ours); robot0_eef_pos/quat: the TCP site; <body>_pos/_quat for each
    loose object (free joint) and marker (mocap body: the task's target) and ``object`` (their poses
    concatenated, robosuite's object-state key); per camera
    <camera>_image (uint8 RGB), <camera>_depth (float32 m), <camera>_segmentation_element (int32 geom ids, -1
    background; robosuite's element level) and <camera>_cam_pos/_cam_quat (ours: camera-to-world pose in the
    optical convention of OpenCV, z forward, y down, to unproject depth with the intrinsics of env_args).
    """
    arm = episode.state_names[:-1]
    missing = [name for name in arm if name not in episode.joint_names]
    if missing:
        raise ExportError(
            f"episode {episode.episode_id!r}: arm joints {missing} of state_names are not in joint_names "
            f"{list(episode.joint_names)}; the replay must list every robot joint"
        )
    arm_idx = [episode.joint_names.index(name) for name in arm]
    rest_idx = [i for i, name in enumerate(episode.joint_names) if name not in arm]
    obs: dict[str, np.ndarray[Any, Any]] = {
        "robot0_joint_pos": episode.joint_position[:, arm_idx],
        "robot0_joint_vel": episode.joint_velocity[:, arm_idx],
        "robot0_gripper_qpos": episode.joint_position[:, rest_idx],
        "robot0_gripper_qvel": episode.joint_velocity[:, rest_idx],
        "robot0_gripper_opening": episode.state[:, -1:],
        "robot0_eef_pos": episode.ee_pose[:, :3],
        "robot0_eef_quat": xyzw(episode.ee_pose[:, 3:]),
    }
    loose = free_bodies(episode.model_xml) | mocap_bodies(episode.model_xml)
    objects = [i for i, name in enumerate(episode.body_names) if name in loose]
    for i in objects:
        obs[f"{episode.body_names[i]}_pos"] = episode.body_pose[:, i, :3]
        obs[f"{episode.body_names[i]}_quat"] = xyzw(episode.body_pose[:, i, 3:])
    if objects:
        poses = episode.body_pose[:, objects, :]
        obs["object"] = np.concatenate([poses[..., :3], xyzw(poses[..., 3:])], axis=-1).reshape(len(episode), -1)
    for name in spec.cameras:
        cam = episode.cameras[name]
        if "rgb" in spec.modalities and cam.rgb is not None:
            obs[f"{name}_image"] = cam.rgb
        if "depth" in spec.modalities and cam.depth is not None:
            obs[f"{name}_depth"] = cam.depth[..., None]
        if "segmentation" in spec.modalities and cam.segmentation is not None:
            obs[f"{name}_segmentation_element"] = cam.segmentation[..., None]
        obs[f"{name}_cam_pos"] = cam.position
        obs[f"{name}_cam_quat"] = xyzw(optical_from_mujoco(cam.quaternion))
    return {key: np.ascontiguousarray(value) for key, value in obs.items()}


def demo_attrs(episode: EpisodeData, split: str) -> dict[str, Any]:
    """Per-demo attributes: robomimic's (num_samples, model_file) and our episode metadata."""
    return {
        "num_samples": len(episode),
        "model_file": episode_model_file(episode),
        **episode.metadata(split),
        "header": json.dumps(episode.header, sort_keys=True, default=str),
    }


def env_args(spec: DatasetSpec, episodes: list[EpisodeData]) -> dict[str, Any]:
    """robomimic's env metadata. env_name is the task (tasks joined by '+' if the dataset mixes them)."""
    first = episodes[0]
    tasks = sorted({e.task for e in episodes})
    cameras = {name: first.cameras[name].intrinsics for name in spec.cameras}
    return {
        "env_name": "+".join(tasks),
        "type": ENV_TYPE,
        "env_kwargs": {
            "robots": [spec.robot],
            "robot": spec.robot,
            "tasks": tasks,
            "control_modes": sorted({e.control_mode for e in episodes}),
            "control_freq": spec.fps,
            "fps": spec.fps,
            "source_hz": first.source_hz,
            "camera_names": list(spec.cameras),
            "camera_widths": [c.width for c in cameras.values()],
            "camera_heights": [c.height for c in cameras.values()],
            "camera_depths": "depth" in spec.modalities,
            "camera_segmentations": "element" if "segmentation" in spec.modalities else None,
            "camera_intrinsics": {
                name: {"fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy, "near": c.near, "far": c.far}
                for name, c in cameras.items()
            },
            "modalities": list(spec.modalities),
            "state_names": list(first.state_names),
            "dataset": spec.name,
            "description": spec.description,
            "extra": dict(sorted(spec.extra.items())),
        },
    }


def _write_obs(demo: h5py.Group, obs: dict[str, np.ndarray[Any, Any]]) -> None:
    group = demo.create_group("obs", track_order=True)
    for key, value in obs.items():
        if value.ndim >= 3:  # images: one chunk per frame, so reading a frame decompresses only that frame
            shuffle = value.dtype != np.uint8
            group.create_dataset(key, data=value, chunks=(1, *value.shape[1:]), shuffle=shuffle, **IMAGE_COMPRESSION)
        else:
            group.create_dataset(key, data=value)
    nxt = demo.create_group("next_obs", track_order=True)
    for key in obs:
        _next_frames(nxt, key, group[key])


def _next_frames(group: h5py.Group, key: str, source: h5py.Dataset) -> None:
    """A virtual dataset ``key`` in ``group``: ``source`` one frame later, its last frame repeated.

    Built with the low-level API because h5py's VirtualLayout leaves HDF5's object timestamps on, which would
    make two exports of the same episodes differ."""
    shape = source.shape
    n, rest = shape[0], tuple(shape[1:])
    dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
    dcpl.set_obj_track_times(False)

    def select(start: int, count: int) -> Any:
        space = h5py.h5s.create_simple(shape)
        space.select_hyperslab((start, *([0] * len(rest))), (count, *rest))
        return space

    if n > 1:
        dcpl.set_virtual(select(0, n - 1), b".", source.name.encode(), select(1, n - 1))
    dcpl.set_virtual(select(n - 1, 1), b".", source.name.encode(), select(n - 1, 1))
    h5py.h5d.create(group.id, key.encode(), source.id.get_type(), h5py.h5s.create_simple(shape), dcpl=dcpl)


class RobomimicExporter:
    """Writes every added episode as the next ``demo_<i>`` of one robomimic HDF5 file."""

    format = FORMAT

    def __init__(self, out_dir: Path, spec: DatasetSpec) -> None:
        self.spec = spec
        self.relative_path = f"{dataset_stem(spec)}.hdf5"
        self.path = Path(out_dir) / self.relative_path
        self._file: h5py.File | None = None
        self._layout: EpisodeLayout | None = None
        self._episodes: list[EpisodeData] = []  # without images (written already): env_args is made at finish
        self._splits: list[str] = []
        self._files: list[str] | None = None

    def add_episode(self, episode: EpisodeData, split: str) -> None:
        if self._files is not None:
            raise ExportError(f"export {self.spec.name!r} is finished; start a new exporter to add episodes")
        layout = check_episode(self.spec, episode, split, self._layout)
        self._layout = self._layout or layout
        obs = observations(episode, self.spec)
        file = self._open()
        demo = file["data"].create_group(f"demo_{len(self._episodes)}", track_order=True)
        for key, value in demo_attrs(episode, split).items():
            demo.attrs[key] = value
        demo.create_dataset("states", data=mujoco_states(episode))
        demo.create_dataset("actions", data=episode.action)
        demo.create_dataset("rewards", data=episode.reward)
        dones = np.zeros(len(episode), dtype=np.int64)
        dones[-1] = 1
        demo.create_dataset("dones", data=dones)
        _write_obs(demo, obs)
        self._episodes.append(_metadata_only(episode))
        self._splits.append(split)

    def finish(self) -> list[str]:
        if self._files is not None:
            return list(self._files)
        if not self._episodes:
            raise ExportError(f"export {self.spec.name!r} has no episodes; select at least one trajectory")
        file = self._open()
        data = file["data"]
        data.attrs["total"] = sum(int(data[f"demo_{i}"].attrs["num_samples"]) for i in range(len(self._episodes)))
        data.attrs["env_args"] = json.dumps(env_args(self.spec, self._episodes), sort_keys=True)
        mask = file.create_group("mask", track_order=True)
        for split, key in MASK_NAMES.items():
            names = [f"demo_{i}".encode() for i, s in enumerate(self._splits) if s == split]
            mask.create_dataset(key, data=np.array(names, dtype=f"S{max((len(n) for n in names), default=1)}"))
        file.close()
        self._file = None
        self._files = [self.relative_path]
        return list(self._files)

    def _open(self) -> h5py.File:
        if self._file is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = h5py.File(self.path, "w", libver=LIBVER, track_order=True)
            self._file.create_group("data", track_order=True)
        return self._file


def _metadata_only(episode: EpisodeData) -> EpisodeData:
    """The episode without its images, kept until finish for env_args (tasks, control modes, intrinsics)."""
    cameras = {name: replace(cam, rgb=None, depth=None, segmentation=None) for name, cam in episode.cameras.items()}
    return replace(episode, cameras=cameras)


register_exporter(FORMAT, RobomimicExporter)
