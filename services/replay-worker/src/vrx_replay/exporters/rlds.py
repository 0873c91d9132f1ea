"""RLDS / Open X-Embodiment exporter: a TFDS dataset, loadable with ``tfds.builder_from_directory``.

Written with TFDS's own ``SequentialWriter`` (its feature encoders and example serializer, TFRecord shards, and
its dataset_info.json / features.json), offline, with no dataset builder class to register, in a writer process
of its own (_rlds_writer: TensorFlow segfaults beside the EGL renderer). One example per episode, in the OXE
layout:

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
TensorFlow is imported only in the writer process, started at the first episode.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from vrx_replay.episode import EpisodeData
from vrx_replay.exporters._lerobot_rlds_planes import depth_to_mm, segmentation_to_uint16
from vrx_replay.exporters._rlds_writer import VERSION, WriterProcess
from vrx_replay.exporters.base import DatasetSpec, ExportError, register_exporter
from vrx_replay.exporters.hdf5_rosbag_checks import EpisodeLayout, check_episode

FORMAT = "rlds"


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


def feature_docs(spec: DatasetSpec, episode: EpisodeData) -> dict[str, str]:
    """The description of each observation and of the action, for features.json."""
    names = "[" + ", ".join(episode.state_names) + "]"
    docs = {"state": names, "action": names}
    for camera in spec.cameras:
        docs[observation_key(spec, camera, "rgb")] = f"{camera} RGB"
        docs[observation_key(spec, camera, "depth")] = f"{camera} depth, uint16 millimetres, 0 = nothing hit"
        docs[observation_key(spec, camera, "segmentation")] = f"{camera} MuJoCo geom id + 1, 0 = background"
    return docs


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
    """Writes episodes into one TFDS (RLDS) dataset under ``out_dir/<name>/<version>``, through a writer process
    (see _rlds_writer: TensorFlow cannot share the replay's process with the EGL renderer)."""

    format = FORMAT

    def __init__(self, out_dir: Path, spec: DatasetSpec) -> None:
        if "rgb" not in spec.modalities:
            raise ExportError(f"dataset {spec.name!r}: an RLDS export needs the rgb modality (observation/image)")
        self.out_dir = Path(out_dir)
        self.spec = spec
        self.data_dir = dataset_dir(self.out_dir, spec)
        self._writer: WriterProcess | None = None
        self._layout: EpisodeLayout | None = None
        self._finished = False

    def add_episode(self, episode: EpisodeData, split: str) -> None:
        if self._finished:
            raise ExportError("the RLDS export is finished; start a new exporter for more episodes")
        self._layout = check_episode(self.spec, episode, split, self._layout)
        example = episode_example(self.spec, episode)
        if self._writer is None:
            if self.data_dir.exists() and any(self.data_dir.iterdir()):
                raise ExportError(
                    f"RLDS export folder {self.data_dir} is not empty; export into a fresh staging folder"
                )
            self.data_dir.mkdir(parents=True, exist_ok=True)
            self._writer = WriterProcess()
            name = dataset_name(self.spec)
            self._writer.call("open", str(self.data_dir), self.spec, name, feature_docs(self.spec, episode), example)
        self._writer.call("add", example, split)

    def finish(self) -> list[str]:
        if not self._finished:
            if self._writer is None:
                raise ExportError(f"dataset {self.spec.name!r} has no episodes: nothing to export to RLDS")
            try:
                self._writer.call("close")
            finally:
                self._writer.close()
            self._finished = True
        return sorted(str(p.relative_to(self.out_dir)) for p in self.out_dir.rglob("*") if p.is_file())


register_exporter(FORMAT, RldsExporter)
