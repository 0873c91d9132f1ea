"""The exporter contract: one small module per dataset format, all behind ``Exporter``.

An export is written into a private staging folder and published by one atomic rename when ``finish`` returns
(``vrx_replay.publish``): a reader never sees a partial export as complete, and a retried task (same
deterministic output key) either finds the published export or starts again from nothing.

Lifecycle, driven by the pipeline (``vrx_replay.export``):
    exporter = make_exporter("lerobot", staging_dir, spec)
    for episode, split in ...: exporter.add_episode(episode, split)
    files = exporter.finish()      # relative paths written, for the manifest
Exporters must be deterministic for the same episodes in the same order (no wall-clock times or random names in
the data), so that a re-run after a lost worker produces the same export.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from vrx_replay.episode import EpisodeData

SPLITS = ("train", "validation")


class ExportError(RuntimeError):
    """An export cannot be written as asked (missing modality, inconsistent episodes...); the message says why."""


@dataclass(frozen=True)
class DatasetSpec:
    """What the export is: its name, the robot and task(s), the output rate, and which cameras and modalities
    every episode carries (exporters validate episodes against it and fail naming the difference)."""

    name: str
    robot: str
    fps: float
    cameras: tuple[str, ...]
    modalities: tuple[str, ...] = ("rgb", "depth")
    description: str = ""
    extra: dict[str, str] = field(default_factory=dict)


class Exporter(Protocol):
    format: str

    def add_episode(self, episode: EpisodeData, split: str) -> None: ...

    def finish(self) -> list[str]:
        """Flush and close; returns the written files relative to the staging folder."""
        ...


ExporterFactory = Callable[[Path, DatasetSpec], Exporter]

# Each packaged format lives in its own module, imported only when that format is asked for (each pulls a heavy
# library: lerobot/torch, tensorflow, h5py). A module registers its factory at import with register_exporter.
BUILTIN_FORMATS = {
    "lerobot": "vrx_replay.exporters.lerobot",
    "rlds": "vrx_replay.exporters.rlds",
    "hdf5": "vrx_replay.exporters.hdf5",
    "rosbag": "vrx_replay.exporters.rosbag",
}

_FACTORIES: dict[str, ExporterFactory] = {}


def register_exporter(fmt: str, factory: ExporterFactory) -> None:
    _FACTORIES[fmt] = factory


def exporter_formats() -> tuple[str, ...]:
    return tuple(sorted(set(BUILTIN_FORMATS) | set(_FACTORIES)))


def make_exporter(fmt: str, out_dir: Path, spec: DatasetSpec) -> Exporter:
    if fmt not in _FACTORIES and fmt in BUILTIN_FORMATS:
        importlib.import_module(BUILTIN_FORMATS[fmt])
    try:
        factory = _FACTORIES[fmt]
    except KeyError:
        raise ExportError(f"unknown export format {fmt!r}; known formats: {', '.join(exporter_formats())}") from None
    return factory(out_dir, spec)
