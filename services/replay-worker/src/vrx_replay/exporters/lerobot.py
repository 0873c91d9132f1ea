"""LeRobot dataset v3.0 exporter, written with the lerobot library (LeRobotDataset.create / add_frame /
save_episode / finalize), loadable with ``LeRobotDataset(repo_id, root=out_dir)`` and trainable with lerobot-train.

Features (``<camera>`` for each camera of the spec, in the spec's order):
- ``observation.state`` float32 (n,), names = the episode's state_names; ``action`` float32 (n,), same names.
- ``observation.images.<camera>``: RGB as MP4 video, encoded while frames are added (in lerobot's streaming-encoder
  slot, no PNG round trip, see _lerobot_video), h264 (x264 ultrafast, crf 23) by default: the cheapest CPU codec
  at 256x256 (about 1 ms a frame against 2.4 ms for SVT-AV1 preset 12), lossy (the tests bound the PSNR).
- ``observation.depth.<camera>``: depth as a lossless 16-bit PNG image feature, uint16 millimetres (0 = nothing
  hit, beyond the far plane; values clip at 65.535 m). Not a video: lerobot 0.4.4 decodes every video to 8-bit
  RGB (torchcodec / pyav, divided by 255), so no video codec, lossless or not, round-trips 16-bit depth through
  its reader; a 16-bit PNG in the parquet does, to the millimetre. The reader (torchvision's ToTensor) returns it
  as an int16 (1, H, W) tensor, exact below 32.768 m (far beyond a tabletop camera's far plane).
- ``observation.segmentation.<camera>`` (when the spec asks for it): geom id + 1 as a 16-bit PNG, 0 = background.
- The task string is the episode's natural-language instruction.

Depth and segmentation are image features of the data files like any lerobot image feature, but the exporter
writes them itself (PNG in threads, joined to the rows after finalize, see _lerobot_files): lerobot's writer would
spend 12 ms a 256x256 frame on statistics of an 8-bit RGB conversion of them. They carry ``info``
{"is_depth_map"/"is_segmentation", unit} in meta/info.json and exact statistics in their unit in meta/stats.json
(no per-episode stats/ columns in meta/episodes). Policies whose backbones take 3-channel images (ACT, diffusion)
are trained on the RGB cameras by naming their input features (``policy.input_features``); see
``policy_input_features``.

Episode metadata (episode_id, operator_id, campaign_id, success, seed, split, interrupted, robot, task) are columns
of meta/episodes; meta/info.json "splits" holds the episode ranges of each split ("train": "0:8"), several ranges
joined by "," when the splits were interleaved in the order episodes were added.
"""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vrx_replay.episode import EpisodeData
from vrx_replay.exporters import _lerobot_files as files
from vrx_replay.exporters._lerobot_rlds_planes import UINT16_MAX, depth_to_mm, segmentation_to_uint16
from vrx_replay.exporters._lerobot_video import EpisodeVideoEncoder, VideoSettings
from vrx_replay.exporters.base import DatasetSpec, ExportError, register_exporter
from vrx_replay.exporters.hdf5_rosbag_checks import EpisodeLayout, check_episode

FORMAT = "lerobot"
Histogram = np.ndarray[Any, np.dtype[np.int64]]
PNG_THREADS = 2  # depth/segmentation PNGs compress in threads (zlib releases the GIL), beside the video encoder
METADATA_COLUMNS = (
    "episode_id",
    "operator_id",
    "campaign_id",
    "success",
    "seed",
    "split",
    "interrupted",
    "robot",
    "task",
)


def image_key(camera: str) -> str:
    return f"observation.images.{camera}"


def depth_key(camera: str) -> str:
    return f"observation.depth.{camera}"


def segmentation_key(camera: str) -> str:
    return f"observation.segmentation.{camera}"


def features_for(spec: DatasetSpec, episode: EpisodeData) -> dict[str, dict[str, Any]]:
    """The lerobot feature dictionary of the export, from the spec and the first episode's layout (the 16-bit
    plane features included; ``is_plane`` tells them apart)."""
    names = list(episode.state_names)
    features: dict[str, dict[str, Any]] = {
        "observation.state": {"dtype": "float32", "shape": (len(names),), "names": names},
        "action": {"dtype": "float32", "shape": (int(episode.action.shape[1]),), "names": names},
    }
    for camera in spec.cameras:
        intr = episode.cameras[camera].intrinsics
        hw = (intr.height, intr.width)
        if "rgb" in spec.modalities:
            features[image_key(camera)] = {
                "dtype": "video",
                "shape": (*hw, 3),
                "names": ["height", "width", "channels"],
            }
        if "depth" in spec.modalities:
            features[depth_key(camera)] = {
                "dtype": "image",
                "shape": (*hw, 1),
                "names": ["height", "width", "channels"],
                "info": {"is_depth_map": True, "depth_unit": "mm", "encoding": "png-uint16"},
            }
        if "segmentation" in spec.modalities:
            features[segmentation_key(camera)] = {
                "dtype": "image",
                "shape": (*hw, 1),
                "names": ["height", "width", "channels"],
                "info": {"is_segmentation": True, "ids": "mujoco geom id + 1, 0 = background"},
            }
    return features


def is_plane(feature: dict[str, Any]) -> bool:
    """A 16-bit plane (depth, segmentation): written by the exporter itself, not by lerobot's writer."""
    info = feature.get("info", {})
    return bool(info.get("is_depth_map") or info.get("is_segmentation"))


def policy_input_features(root: Path) -> dict[str, dict[str, Any]]:
    """The ``policy.input_features`` that train an RGB policy (ACT, diffusion...) on an export: the state and the
    RGB cameras, channel-first, leaving the 1-channel depth and segmentation images out of the image backbone."""
    info = json.loads((root / "meta" / "info.json").read_text())
    out: dict[str, dict[str, Any]] = {}
    for key, ft in info["features"].items():
        if key == "observation.state":
            out[key] = {"type": "STATE", "shape": list(ft["shape"])}
        elif key.startswith("observation.images."):
            h, w, c = ft["shape"]
            out[key] = {"type": "VISUAL", "shape": [c, h, w]}
    return out


@dataclass
class _PlaneStats:
    """Statistics of a 16-bit plane in its own unit (mm, ids), for meta/stats.json, from its value histogram (one
    bincount per frame; mean, std and quantiles are exact from it)."""

    histogram: Histogram = field(default_factory=lambda: np.zeros(UINT16_MAX + 1, dtype=np.int64))

    def as_stats(self, frames: int) -> dict[str, Any]:
        count = int(self.histogram.sum())
        values = np.arange(UINT16_MAX + 1, dtype=np.float64)
        mean = float(values @ self.histogram) / max(count, 1)
        var = float(np.square(values - mean) @ self.histogram) / max(count, 1)
        seen = np.flatnonzero(self.histogram)
        cdf = np.cumsum(self.histogram)

        def one(value: float) -> list[list[list[float]]]:
            return [[[float(value)]]]

        return {
            "min": one(float(seen[0]) if seen.size else 0.0),
            "max": one(float(seen[-1]) if seen.size else 0.0),
            "mean": one(mean),
            "std": one(math.sqrt(var)),
            "count": [frames],
            **{
                f"q{round(q * 100):02d}": one(float(np.searchsorted(cdf, q * count)))
                for q in (0.01, 0.10, 0.50, 0.90, 0.99)
            },
        }


class LeRobotExporter:
    """Writes episodes into one LeRobot v3.0 dataset under ``out_dir`` (the dataset root)."""

    format = FORMAT

    def __init__(self, out_dir: Path, spec: DatasetSpec, video: VideoSettings | None = None) -> None:
        if not math.isclose(spec.fps, round(spec.fps), abs_tol=1e-9) or spec.fps <= 0:
            raise ExportError(f"LeRobot datasets have an integer frame rate; dataset {spec.name!r} is at {spec.fps:g}")
        if "rgb" not in spec.modalities:
            raise ExportError(f"dataset {spec.name!r}: a LeRobot export needs the rgb modality (policies see images)")
        self.out_dir = Path(out_dir)
        self.spec = spec
        self.video = video or VideoSettings()
        self._dataset: Any = None
        self._layout: EpisodeLayout | None = None
        self._features: dict[str, dict[str, Any]] = {}
        self._metadata: list[dict[str, Any]] = []
        self._plane_stats: dict[str, _PlaneStats] = {}
        self._frames = 0
        self._finished = False
        self._png_pool = ThreadPoolExecutor(PNG_THREADS, thread_name_prefix="lerobot-png")  # threads start on use

    def _create(self, episode: EpisodeData) -> Any:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        if self.out_dir.exists() and any(self.out_dir.iterdir()):
            raise ExportError(f"LeRobot export folder {self.out_dir} is not empty; export into a fresh staging folder")
        if self.out_dir.exists():
            self.out_dir.rmdir()  # lerobot creates the root itself and refuses an existing one
        self._features = features_for(self.spec, episode)
        dataset = LeRobotDataset.create(
            repo_id=self.spec.name,
            fps=round(self.spec.fps),
            features={key: ft for key, ft in self._features.items() if not is_plane(ft)},
            root=self.out_dir,
            robot_type=self.spec.robot,
            use_videos=True,
            vcodec=self.video.vcodec,
        )
        # RGB is encoded while frames are added, by our encoder in lerobot's streaming slot (see _lerobot_video)
        dataset._streaming_encoder = EpisodeVideoEncoder(round(self.spec.fps), self.video)
        return dataset

    def add_episode(self, episode: EpisodeData, split: str) -> None:
        if self._finished:
            raise ExportError("the LeRobot export is finished; start a new exporter for more episodes")
        self._layout = check_episode(self.spec, episode, split, self._layout)
        expected = np.arange(len(episode)) / round(self.spec.fps)
        if not np.allclose(episode.timestamps, expected, atol=1e-4):
            raise ExportError(
                f"episode {episode.episode_id!r}: timestamps are not k/fps (LeRobot frames are evenly spaced);"
                " replay it resampled to the dataset's rate"
            )
        if self._dataset is None:
            self._dataset = self._create(episode)
        episode_index = len(self._metadata)
        planes = self._planes_of(episode)
        for frame in self._frames_of(episode):
            self._dataset.add_frame(frame)
        self._dataset.save_episode()
        self._check_video_lengths(episode)
        pngs: dict[str, list[bytes]] = {}
        for key, jobs in planes.items():
            stats = self._plane_stats.setdefault(key, _PlaneStats())
            pngs[key] = []
            for job in jobs:
                png, histogram = job.result()
                pngs[key].append(png)
                stats.histogram += histogram
        files.write_side_file(self.out_dir, episode_index, pngs)
        self._metadata.append(
            {
                "episode_id": episode.episode_id,
                "operator_id": episode.operator_id,
                "campaign_id": episode.campaign_id,
                "success": bool(episode.success),
                "seed": int(episode.seed),
                "split": split,
                "interrupted": bool(episode.interrupted),
                "robot": episode.robot,
                "task": episode.task,
            }
        )
        self._frames += len(episode)

    def _planes_of(self, episode: EpisodeData) -> dict[str, list[Future[tuple[bytes, Histogram]]]]:
        """Start converting, compressing and counting every plane frame in the PNG threads (numpy and zlib release
        the GIL, so this runs beside the frame loop and the video encoders)."""
        jobs: dict[str, list[Future[tuple[bytes, Histogram]]]] = {}
        for camera in self.spec.cameras:
            cam = episode.cameras[camera]
            for key, frames, convert in (
                (depth_key(camera), cam.depth if "depth" in self.spec.modalities else None, depth_to_mm),
                (
                    segmentation_key(camera),
                    cam.segmentation if "segmentation" in self.spec.modalities else None,
                    segmentation_to_uint16,
                ),
            ):
                if frames is not None:
                    jobs[key] = [self._png_pool.submit(_plane_frame, convert, frame) for frame in frames]
        return jobs

    def _frames_of(self, episode: EpisodeData) -> Iterator[dict[str, Any]]:
        for k in range(len(episode)):
            frame: dict[str, Any] = {
                "observation.state": episode.state[k],
                "action": episode.action[k],
                "task": episode.instruction,
            }
            for camera in self.spec.cameras:
                rgb = episode.cameras[camera].rgb
                if rgb is not None:
                    frame[image_key(camera)] = rgb[k]
            yield frame

    def _check_video_lengths(self, episode: EpisodeData) -> None:
        """The encoded video of every camera spans the episode: no frame may be lost between the episode and its
        video (lerobot's own streaming encoder drops frames when it falls behind; this check keeps that out)."""
        latest = self._dataset.meta.latest_episode
        for camera in self.spec.cameras:
            key = image_key(camera)
            span = latest[f"videos/{key}/to_timestamp"][0] - latest[f"videos/{key}/from_timestamp"][0]
            want = len(episode) / round(self.spec.fps)
            if abs(span - want) > 0.5 / self.spec.fps:
                raise ExportError(
                    f"episode {episode.episode_id!r}: the {camera!r} video lasts {span:.3f} s, the episode {want:.3f} s"
                    " (frames were lost in encoding); this is a bug of the exporter, report it with the episode"
                )

    def finish(self) -> list[str]:
        if self._finished:
            return _files(self.out_dir)
        if self._dataset is None:
            raise ExportError(f"dataset {self.spec.name!r} has no episodes: nothing to export to LeRobot")
        self._dataset.finalize()
        self._finished = True
        self._png_pool.shutdown()
        planes = {key: ft for key, ft in self._features.items() if is_plane(ft)}
        for path in sorted((self.out_dir / "data").rglob("*.parquet")):
            files.rewrite_data_file(path, self.out_dir, list(planes))
        shutil.rmtree(self.out_dir / files.PLANES_DIR, ignore_errors=True)
        files.add_episode_columns(self.out_dir, self._metadata, METADATA_COLUMNS)
        features = {key: {**ft, "shape": list(ft["shape"])} for key, ft in planes.items()}
        splits = split_ranges([row["split"] for row in self._metadata])
        files.update_json(self.out_dir / "meta" / "info.json", {"splits": splits, "features": features})
        stats = {key: plane.as_stats(self._frames) for key, plane in self._plane_stats.items()}
        files.update_json(self.out_dir / "meta" / "stats.json", stats)
        for leftover in self.out_dir.glob("tmp*"):  # lerobot's per-episode encoding folders, normally removed
            if leftover.is_dir():
                shutil.rmtree(leftover)
        return _files(self.out_dir)


def split_ranges(splits: list[str]) -> dict[str, str]:
    """Episode-index ranges of each split in lerobot's notation ("train": "0:8"); an interleaved split gets its
    ranges joined by "," ("0:3,5:8")."""
    ranges: dict[str, list[list[int]]] = {}
    for index, split in enumerate(splits):
        spans = ranges.setdefault(split, [])
        if spans and spans[-1][1] == index:
            spans[-1][1] = index + 1
        else:
            spans.append([index, index + 1])
    return {split: ",".join(f"{a}:{b}" for a, b in spans) for split, spans in ranges.items()}


def _plane_frame(
    convert: Callable[[np.ndarray[Any, Any]], np.ndarray[Any, np.dtype[np.uint16]]], frame: np.ndarray[Any, Any]
) -> tuple[bytes, Histogram]:
    """One plane frame as uint16, its lossless PNG and its value histogram."""
    plane = convert(frame)
    return files.png16(plane), np.bincount(plane.reshape(-1), minlength=UINT16_MAX + 1)


def _files(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


register_exporter(FORMAT, LeRobotExporter)
