"""A replay written as plain files, for people and ad-hoc tools (``vrobotix replay``), per camera:

    <out>/<camera>/rgb.mp4              H.264 video at the output rate (viewable anywhere)
    <out>/<camera>/depth/000000.png     depth in millimetres, 16-bit PNG, lossless (0: nothing hit; 65.535 m max)
    <out>/<camera>/segmentation.npz     "ids": int32 (T, H, W) geom ids, -1 background (compressed)
    <out>/cameras.json                  intrinsics and per-frame camera-to-world poses (MuJoCo camera convention)

Datasets go through the exporters instead; this is the quick look at what a camera sees.
"""

from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import numpy as np
from PIL import Image

from vrx_replay.episode import CameraFrames, EpisodeData, UInt8

DEPTH_SCALE_MM = 1000.0
CODEC = "libx264"


def depth_to_mm(depth_m: np.ndarray[Any, Any]) -> np.ndarray[Any, np.dtype[np.uint16]]:
    """Metres to whole millimetres, saturating at 65535 (the range of 16-bit PNG)."""
    return np.clip(np.rint(np.asarray(depth_m, np.float64) * DEPTH_SCALE_MM), 0, 65535).astype(np.uint16)


def write_mp4(path: Path, rgb: UInt8, fps: float) -> None:
    """H.264 in yuv420p (what players expect); an odd width or height is padded by one edge pixel."""
    frames = np.asarray(rgb)
    _, h, w, _ = frames.shape
    pad_h, pad_w = h % 2, w % 2
    if pad_h or pad_w:
        frames = np.pad(frames, ((0, 0), (0, pad_h), (0, pad_w), (0, 0)), mode="edge")
    with av.open(str(path), "w") as container:
        stream = container.add_stream(CODEC, rate=Fraction(fps).limit_denominator(1001))
        assert isinstance(stream, av.VideoStream)
        stream.width, stream.height = w + pad_w, h + pad_h
        stream.pix_fmt = "yuv420p"
        stream.options = {"crf": "18", "preset": "veryfast"}
        for frame in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def _camera_json(cam: CameraFrames, episode: EpisodeData) -> dict[str, Any]:
    k = cam.intrinsics
    return {
        "width": k.width,
        "height": k.height,
        "fx": k.fx,
        "fy": k.fy,
        "cx": k.cx,
        "cy": k.cy,
        "near": k.near,
        "far": k.far,
        "K": k.matrix().tolist(),
        "frames": [
            {
                "index": i,
                "timestamp": float(episode.timestamps[i]),
                "tick": int(episode.source_ticks[i]),
                "position": cam.position[i].tolist(),
                "quaternion": cam.quaternion[i].tolist(),
            }
            for i in range(len(episode))
        ],
    }


def write_replay_dir(episode: EpisodeData, out: Path) -> list[Path]:
    """Write every camera's modalities and cameras.json into out; returns the files written."""
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for name, cam in episode.cameras.items():
        folder = out / name
        folder.mkdir(exist_ok=True)
        if cam.rgb is not None:
            write_mp4(folder / "rgb.mp4", cam.rgb, episode.fps)
            written.append(folder / "rgb.mp4")
        if cam.depth is not None:
            depth_dir = folder / "depth"
            depth_dir.mkdir(exist_ok=True)
            for i, plane in enumerate(depth_to_mm(cam.depth)):
                path = depth_dir / f"{i:06d}.png"
                Image.fromarray(plane).save(path)
                written.append(path)
        if cam.segmentation is not None:
            np.savez_compressed(folder / "segmentation.npz", ids=cam.segmentation)
            written.append(folder / "segmentation.npz")
    meta = {
        "episode_id": episode.episode_id,
        "task": episode.task,
        "instruction": episode.instruction,
        "fps": episode.fps,
        "frames": len(episode),
        "depth_unit": "mm, uint16 PNG, 0 = nothing hit",
        "convention": "camera-to-world, position m, quaternion w x y z, MuJoCo camera frame (looks down -z, y up)",
        "cameras": {name: _camera_json(cam, episode) for name, cam in episode.cameras.items()},
    }
    (out / "cameras.json").write_text(json.dumps(meta, indent=1))
    written.append(out / "cameras.json")
    return written
