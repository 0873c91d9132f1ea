"""The RGB video encoder of the LeRobot exporter: plugged into lerobot's streaming-encoding slot
(``LeRobotDataset._streaming_encoder``, same four methods as ``lerobot.datasets.video_utils.StreamingVideoEncoder``).

Why not lerobot's own streaming encoder: it computes image statistics over every pixel of every frame (8 ms per
256x256 frame on one CPU core, twice the encoding itself) and drops frames when its queue is full, which an export
must never do. This one:
- encodes each camera in its own thread (PyAV releases the GIL) from an unbounded queue of references to the
  episode's frames (already in memory, never copied), so no frame is ever dropped;
- computes the statistics the way lerobot's non-streaming path does (``compute_episode_stats``: the frames at
  ``sample_indices``, ``get_feature_stats`` over (N, C, H, W)), on frames subsampled to about STATS_SIZE pixels a
  side (lerobot keeps every pixel below 300, 3.5 s per 300-frame 256x256 episode; per-channel normalisation
  statistics need far fewer samples);
- encodes with an explicit preset (lerobot's ``_get_codec_options`` passes a preset only to libsvtav1), one
  keyframe every ``gop`` frames as lerobot does (fast random access while training), yuv420p.
"""

from __future__ import annotations

import queue
import tempfile
import threading
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import numpy as np

from vrx_replay.exporters.base import ExportError

# PyAV encoder names and the presets that make them fast on a CPU (x264: ultrafast..placebo; SVT-AV1: 0..13).
ENCODERS = {"h264": "libx264", "libsvtav1": "libsvtav1", "hevc": "libx265"}
STATS_SIZE = 48


@dataclass(frozen=True)
class VideoSettings:
    vcodec: str = "h264"
    preset: str = "ultrafast"
    crf: int = 23
    gop: int = 2


def codec_options(settings: VideoSettings) -> dict[str, str]:
    if settings.vcodec not in ENCODERS:
        raise ExportError(f"video codec {settings.vcodec!r} is not one of {', '.join(sorted(ENCODERS))}")
    options = {"g": str(settings.gop), "crf": str(settings.crf), "preset": settings.preset}
    if settings.vcodec == "h264":
        # one thread per encoder: a 256x256 frame is too small to gain from x264's frame threads, and the cameras
        # are encoded in parallel threads already
        options["threads"] = "1"
    return options


class _CameraThread(threading.Thread):
    def __init__(self, path: Path, fps: int, settings: VideoSettings) -> None:
        super().__init__(daemon=True, name=f"lerobot-encode-{path.stem}")
        self.path = path
        self.fps = fps
        self.settings = settings
        self.frames: queue.Queue[np.ndarray[Any, np.dtype[np.uint8]] | None] = queue.Queue()
        self.sampled: list[np.ndarray[Any, np.dtype[np.uint8]]] = []
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            self._encode()
        except BaseException as exc:  # reported by finish_episode, in the caller's thread
            self.error = exc

    def _encode(self) -> None:
        container = None
        stream: Any = None
        count = 0
        try:
            while (frame := self.frames.get()) is not None:
                if container is None:
                    height, width = frame.shape[:2]
                    container = av.open(str(self.path), "w")
                    stream = container.add_stream(
                        ENCODERS[self.settings.vcodec], self.fps, options=codec_options(self.settings)
                    )
                    stream.pix_fmt = "yuv420p"
                    stream.width, stream.height = width, height
                    stream.time_base = Fraction(1, self.fps)
                video_frame = av.VideoFrame.from_ndarray(frame, format="rgb24")
                video_frame.pts = count
                video_frame.time_base = Fraction(1, self.fps)
                for packet in stream.encode(video_frame):
                    container.mux(packet)
                count += 1
            if stream is not None:
                for packet in stream.encode():
                    container.mux(packet)  # type: ignore[union-attr]
        finally:
            if container is not None:
                container.close()


class EpisodeVideoEncoder:
    """Duck-typed stand-in for lerobot's StreamingVideoEncoder (start_episode, feed_frame, finish_episode,
    cancel_episode, close)."""

    def __init__(self, fps: int, settings: VideoSettings) -> None:
        codec_options(settings)  # refuse an unknown codec before the first episode
        self.fps = fps
        self.settings = settings
        self._threads: dict[str, _CameraThread] = {}
        self._fed: dict[str, list[np.ndarray[Any, np.dtype[np.uint8]]]] = {}

    def start_episode(self, video_keys: list[str], temp_dir: Path) -> None:
        self.cancel_episode()
        for key in video_keys:
            folder = Path(tempfile.mkdtemp(dir=temp_dir))
            thread = _CameraThread(folder / f"{key}.mp4", self.fps, self.settings)
            thread.start()
            self._threads[key] = thread
            self._fed[key] = []

    def feed_frame(self, video_key: str, image: np.ndarray[Any, Any]) -> None:
        if video_key not in self._threads:
            raise ExportError(f"no video stream {video_key!r} was started for this episode")
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise ExportError(f"{video_key}: frames must be uint8 (H, W, 3), got {image.dtype}{image.shape}")
        self._threads[video_key].frames.put(image)
        self._fed[video_key].append(image)

    def finish_episode(self) -> dict[str, tuple[Path, dict[str, np.ndarray[Any, Any]] | None]]:
        from lerobot.datasets.compute_stats import get_feature_stats, sample_indices

        for thread in self._threads.values():
            thread.frames.put(None)
        results: dict[str, tuple[Path, dict[str, np.ndarray[Any, Any]] | None]] = {}
        for key, thread in self._threads.items():
            frames = self._fed[key]
            # while the encoder threads run: statistics as lerobot's compute_episode_stats takes them
            step = max(1, max(frames[0].shape[:2]) // STATS_SIZE)
            sampled = np.stack([frames[i][::step, ::step].transpose(2, 0, 1) for i in sample_indices(len(frames))])
            stats = get_feature_stats(sampled, axis=(0, 2, 3), keepdims=True)
            thread.join()
            if thread.error is not None:
                raise ExportError(f"encoding {key} failed: {thread.error}") from thread.error
            results[key] = (thread.path, {k: v if k == "count" else v.reshape(-1) for k, v in stats.items()})
        self._threads.clear()
        self._fed.clear()
        return results

    def cancel_episode(self) -> None:
        for thread in self._threads.values():
            thread.frames.put(None)
        for thread in self._threads.values():
            thread.join()
        self._threads.clear()
        self._fed.clear()

    def close(self) -> None:
        self.cancel_episode()
