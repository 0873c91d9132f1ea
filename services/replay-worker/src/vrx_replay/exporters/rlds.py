"""RLDS / Open X-Embodiment exporter: a TFDS dataset, loadable with ``tfds.builder_from_directory``.

Written with TFDS's own ``SequentialWriter`` (its feature encoders and example serializer, TFRecord shards, and
its dataset_info.json / features.json), offline, with no dataset builder class to register. One example per
episode, in the OXE layout:

    steps: Dataset({
        observation: {image (the spec's first camera, uint8 HxWx3 PNG), <camera>_image (the others),
                      depth / <camera>_depth (uint16 HxWx1 PNG, millimetres, 0 = nothing hit),
                      segmentation / <camera>_segmentation (uint16 PNG, geom id + 1, 0 = background; when asked),
                      state (float32, the episode's state_names)},
        action (float32), language_instruction (string), reward (float32), discount (float32, 1),
        is_first, is_last, is_terminal (bool: the last step of an episode that was not interrupted)})
    episode_metadata: {episode_id, file_path (the trajectory's campaign/episode key), operator_id, campaign_id,
                       task, success, interrupted, seed}

PNG keeps every image exact (OXE datasets often use JPEG; exactness is worth the size here). Depth is uint16 mm,
the same plane as the LeRobot export's. Splits are the ones given to add_episode ("train", "validation").
TensorFlow is imported only here, on first use (it takes seconds and much memory).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from vrx_replay.episode import EpisodeData
from vrx_replay.exporters._lerobot_rlds_planes import depth_to_mm, segmentation_to_uint16
from vrx_replay.exporters.base import DatasetSpec, ExportError, register_exporter
from vrx_replay.exporters.hdf5_rosbag_checks import EpisodeLayout, check_episode

FORMAT = "rlds"
VERSION = "1.0.0"
EPISODES_PER_SHARD = 16  # ~300-frame 256x256 RGB-D episodes: shards of a few hundred MB at most


def dataset_name(spec: DatasetSpec) -> str:
    """The TFDS name of the export: the last part of the spec's name in snake_case ("vrx/stack-demo" ->
    "stack_demo"); TFDS names are Python identifiers."""
    stem = spec.name.strip("/").rsplit("/", 1)[-1]
    name = re.sub(r"[^0-9a-zA-Z]+", "_", stem).strip("_").lower()
    if not name:
        raise ExportError(f"dataset name {spec.name!r} has no letters or digits to name a TFDS dataset with")
    return name if name[0].isalpha() else f"d_{name}"


def dataset_dir(out_dir: Path, spec: DatasetSpec) -> Path:
    """Where the dataset lands (``tfds.builder_from_directory`` takes this folder): <out>/<name>/<version>."""
    return Path(out_dir) / dataset_name(spec) / VERSION


def observation_key(spec: DatasetSpec, camera: str, modality: str) -> str:
    """OXE naming: the first camera's planes are "image" / "depth", the others' "<camera>_image"..."""
    base = "image" if modality == "rgb" else modality
    return base if camera == spec.cameras[0] else f"{camera}_{base}"


def _features(spec: DatasetSpec, episode: EpisodeData) -> Any:
    import tensorflow as tf
    import tensorflow_datasets as tfds

    n = len(episode.state_names)
    observation: dict[str, Any] = {}
    for camera in spec.cameras:
        intr = episode.cameras[camera].intrinsics
        hw = (intr.height, intr.width)
        if "rgb" in spec.modalities:
            observation[observation_key(spec, camera, "rgb")] = tfds.features.Image(
                shape=(*hw, 3), dtype=tf.uint8, encoding_format="png", doc=f"{camera} RGB"
            )
        if "depth" in spec.modalities:
            observation[observation_key(spec, camera, "depth")] = tfds.features.Image(
                shape=(*hw, 1), dtype=tf.uint16, encoding_format="png", doc=f"{camera} depth, uint16 millimetres"
            )
        if "segmentation" in spec.modalities:
            observation[observation_key(spec, camera, "segmentation")] = tfds.features.Image(
                shape=(*hw, 1), dtype=tf.uint16, encoding_format="png", doc=f"{camera} geom id + 1, 0 = background"
            )
    names = ", ".join(episode.state_names)
    observation["state"] = tfds.features.Tensor(shape=(n,), dtype=tf.float32, doc=f"[{names}]")
    steps = {
        "observation": tfds.features.FeaturesDict(observation),
        "action": tfds.features.Tensor(shape=(int(episode.action.shape[1]),), dtype=tf.float32, doc=f"[{names}]"),
        "language_instruction": tfds.features.Text(),
        "reward": tfds.features.Scalar(dtype=tf.float32),
        "discount": tfds.features.Scalar(dtype=tf.float32),
        "is_first": tfds.features.Scalar(dtype=tf.bool),
        "is_last": tfds.features.Scalar(dtype=tf.bool),
        "is_terminal": tfds.features.Scalar(dtype=tf.bool),
    }
    metadata = {
        "episode_id": tfds.features.Text(),
        "file_path": tfds.features.Text(),
        "operator_id": tfds.features.Text(),
        "campaign_id": tfds.features.Text(),
        "task": tfds.features.Text(),
        "success": tfds.features.Scalar(dtype=tf.bool),
        "interrupted": tfds.features.Scalar(dtype=tf.bool),
        "seed": tfds.features.Scalar(dtype=tf.int64),
    }
    return tfds.features.FeaturesDict(
        {"steps": tfds.features.Dataset(steps), "episode_metadata": tfds.features.FeaturesDict(metadata)}
    )


def episode_example(spec: DatasetSpec, episode: EpisodeData) -> dict[str, Any]:
    """One RLDS episode as the nested dict TFDS encodes (steps as a dict of per-step arrays)."""
    n = len(episode)
    observation: dict[str, Any] = {"state": episode.state.astype(np.float32)}
    for camera in spec.cameras:
        cam = episode.cameras[camera]
        if "rgb" in spec.modalities and cam.rgb is not None:
            observation[observation_key(spec, camera, "rgb")] = cam.rgb
        if "depth" in spec.modalities and cam.depth is not None:
            observation[observation_key(spec, camera, "depth")] = depth_to_mm(cam.depth)[..., None]
        if "segmentation" in spec.modalities and cam.segmentation is not None:
            observation[observation_key(spec, camera, "segmentation")] = segmentation_to_uint16(cam.segmentation)[
                ..., None
            ]
    is_last = np.zeros(n, dtype=bool)
    is_last[-1] = True
    return {
        "steps": {
            "observation": observation,
            "action": episode.action.astype(np.float32),
            "language_instruction": [episode.instruction] * n,
            "reward": episode.reward.astype(np.float32),
            "discount": np.ones(n, dtype=np.float32),
            "is_first": np.arange(n) == 0,
            "is_last": is_last,
            "is_terminal": is_last & (not episode.interrupted),
        },
        "episode_metadata": {
            "episode_id": episode.episode_id,
            "file_path": f"{episode.campaign_id}/{episode.episode_id}",
            "operator_id": episode.operator_id,
            "campaign_id": episode.campaign_id,
            "task": episode.task,
            "success": bool(episode.success),
            "interrupted": bool(episode.interrupted),
            "seed": int(episode.seed),
        },
    }


class RldsExporter:
    """Writes episodes into one TFDS (RLDS) dataset under ``out_dir/<name>/<version>``."""

    format = FORMAT

    def __init__(self, out_dir: Path, spec: DatasetSpec) -> None:
        if "rgb" not in spec.modalities:
            raise ExportError(f"dataset {spec.name!r}: an RLDS export needs the rgb modality (observation/image)")
        self.out_dir = Path(out_dir)
        self.spec = spec
        self.data_dir = dataset_dir(self.out_dir, spec)
        self._writer: Any = None
        self._layout: EpisodeLayout | None = None
        self._finished = False

    def _create(self, episode: EpisodeData) -> Any:
        import tensorflow_datasets as tfds
        from tensorflow_datasets.core import dataset_info, sequential_writer

        if self.data_dir.exists() and any(self.data_dir.iterdir()):
            raise ExportError(f"RLDS export folder {self.data_dir} is not empty; export into a fresh staging folder")
        self.data_dir.mkdir(parents=True, exist_ok=True)
        info = dataset_info.DatasetInfo(
            builder=dataset_info.DatasetIdentity(
                name=dataset_name(self.spec), data_dir=str(self.data_dir), module_name="", version=VERSION
            ),
            description=self.spec.description or f"{self.spec.name}: {self.spec.robot} demonstrations (VRobotix)",
            features=_features(self.spec, episode),
            metadata=tfds.core.MetadataDict(
                robot=self.spec.robot,
                fps=self.spec.fps,
                cameras=list(self.spec.cameras),
                depth_unit="mm",
                **{f"extra_{k}": v for k, v in sorted(self.spec.extra.items())},
            ),
        )
        return sequential_writer.SequentialWriter(info, max_examples_per_shard=EPISODES_PER_SHARD)

    def add_episode(self, episode: EpisodeData, split: str) -> None:
        if self._finished:
            raise ExportError("the RLDS export is finished; start a new exporter for more episodes")
        self._layout = check_episode(self.spec, episode, split, self._layout)
        if self._writer is None:
            self._writer = self._create(episode)
        # a split exists once it has an episode (an empty split would be a split with no shards to read)
        self._writer.initialize_splits([split], fail_if_exists=False)
        self._writer.add_examples({split: [episode_example(self.spec, episode)]})

    def finish(self) -> list[str]:
        if not self._finished:
            if self._writer is None:
                raise ExportError(f"dataset {self.spec.name!r} has no episodes: nothing to export to RLDS")
            self._writer.close_all()
            self._finished = True
        return sorted(str(p.relative_to(self.out_dir)) for p in self.out_dir.rglob("*") if p.is_file())


register_exporter(FORMAT, RldsExporter)
