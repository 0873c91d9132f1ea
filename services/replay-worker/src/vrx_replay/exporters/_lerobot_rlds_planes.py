"""Depth and segmentation as lossless 16-bit planes, the one encoding the LeRobot and RLDS exports share (so a
pixel reads the same millimetre, or the same geom, in either format)."""

from __future__ import annotations

from typing import Any

import numpy as np

from vrx_replay.exporters.base import ExportError

MM_PER_M = 1000.0
UINT16_MAX = 65535

UInt16 = np.ndarray[Any, np.dtype[np.uint16]]


def depth_to_mm(depth_m: np.ndarray[Any, Any]) -> UInt16:
    """Metric depth (float metres, 0 = nothing hit) as uint16 millimetres, rounded, clipped at 65.535 m."""
    mm = np.multiply(depth_m, MM_PER_M, dtype=np.float32)  # float32 holds every mm below 65.535 m exactly
    np.rint(mm, out=mm)
    np.clip(mm, 0, UINT16_MAX, out=mm)
    return mm.astype(np.uint16)


def segmentation_to_uint16(seg: np.ndarray[Any, Any]) -> UInt16:
    """MuJoCo geom ids (-1 background) as uint16 id + 1 (0 background)."""
    if seg.size and (int(seg.min()) < -1 or int(seg.max()) >= UINT16_MAX):
        raise ExportError(f"segmentation ids span {int(seg.min())}..{int(seg.max())}; uint16 holds -1..65533")
    return (seg.astype(np.int64) + 1).astype(np.uint16)
