"""An export: the members of a dataset replayed once each and written in every requested format, then published.

Each member trajectory is replayed and rendered once (``pipeline.replay_episode``) and handed to every format's
exporter in turn, so asking for four formats costs one render. Exporters write into a staging folder of their own;
``publish`` uploads it under ``<export_prefix>/<format>/`` with the manifest last. A format whose manifest is
already in the store is skipped: a redelivered task after a lost worker finishes what is missing and never
produces a second export. A retry starts its staging from nothing (exporters are deterministic, so what it
uploads over the files a dead worker left is the same bytes).

Used by the command line (``vrobotix export``, embedded default, a local store folder) and by the Celery task
(``vrx_replay.tasks``), with the same code.
"""

from __future__ import annotations

import re
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from obstore.store import ObjectStore

from vrx_replay.cameras import CameraSpec, camera_specs, default_cameras
from vrx_replay.episode import EpisodeData
from vrx_replay.exporters import DatasetSpec, Exporter, ExportError, exporter_formats, make_exporter
from vrx_replay.exporters.base import SPLITS
from vrx_replay.pipeline import ReplayConfig, replay_episode
from vrx_replay.publish import Manifest, publish, published


@dataclass(frozen=True)
class Member:
    """One trajectory of the dataset, as a local file, with its split."""

    trajectory_id: str
    path: Path
    split: str

    def __post_init__(self) -> None:
        if self.split not in SPLITS:
            raise ExportError(f"member {self.trajectory_id}: split {self.split!r} is not one of {', '.join(SPLITS)}")


@dataclass(frozen=True)
class ExportRequest:
    name: str  # the dataset's name (LeRobot repo id, TFDS name, file names)
    formats: tuple[str, ...]
    replay: ReplayConfig
    export_prefix: str  # exports/<export_id> in the store (vrx_schemas.tasks.export_prefix)
    description: str = ""
    meta: dict[str, Any] = field(default_factory=dict)  # copied into each manifest

    def __post_init__(self) -> None:
        if not self.formats:
            raise ExportError("no export format asked for")
        unknown = [f for f in self.formats if f not in exporter_formats()]
        if unknown:
            raise ExportError(f"unknown export format(s) {', '.join(unknown)}; known: {', '.join(exporter_formats())}")
        if len(set(self.formats)) != len(self.formats):
            raise ExportError(f"export formats repeat: {', '.join(self.formats)}")


@dataclass(frozen=True)
class ExportProgress:
    """Reported after each member and each publication; ``fraction`` in [0, 1] of the whole export."""

    members_done: int
    members_total: int
    stage: str  # "replay", "publish", "done"
    fraction: float
    detail: str = ""


ProgressFn = Callable[[ExportProgress], None]


def export_cameras(names: Sequence[str], width: int, height: int) -> tuple[CameraSpec, ...]:
    """The cameras of an export by name at one size; none named: the defaults (front + wrist)."""
    return camera_specs(names, width, height) if names else default_cameras(width, height)


def _safe_name(prefix: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", prefix.strip("/")) or "export"


def _spec(request: ExportRequest, episode: EpisodeData) -> DatasetSpec:
    modalities = tuple(m for m in request.replay.modalities)
    return DatasetSpec(
        name=request.name,
        robot=episode.robot,
        fps=request.replay.fps,
        cameras=tuple(c.name for c in request.replay.cameras),
        modalities=modalities,
        description=request.description,
    )


def run_export(
    request: ExportRequest,
    members: Sequence[Member],
    store: ObjectStore,
    work_dir: Path,
    *,
    progress: ProgressFn | None = None,
) -> dict[str, Manifest]:
    """Replays every member once, writes every format not yet published, publishes each; returns the manifests
    of all requested formats (those found already published included)."""
    if not members:
        raise ExportError(f"dataset {request.name!r} has no members: nothing to export")
    manifests: dict[str, Manifest] = {}
    for fmt in request.formats:
        found = published(store, request.export_prefix, fmt)
        if found is not None:
            manifests[fmt] = found
    todo = [fmt for fmt in request.formats if fmt not in manifests]
    total = len(members)
    report = progress or (lambda _p: None)
    if not todo:
        report(ExportProgress(total, total, "done", 1.0, "already published"))
        return manifests

    # Train members first, each split in the given order: formats that index episodes by range (LeRobot's
    # "splits": {"train": "0:N"}) get one range per split.
    ordered = sorted(members, key=lambda m: SPLITS.index(m.split))
    return _write(request, ordered, store, work_dir, todo, manifests, report, replay_episode)


def _write(
    request: ExportRequest,
    members: Sequence[Member],
    store: ObjectStore,
    work_dir: Path,
    todo: list[str],
    manifests: dict[str, Manifest],
    report: ProgressFn,
    replay_fn: Callable[[Path, ReplayConfig], EpisodeData],
) -> dict[str, Manifest]:
    total = len(members)
    staging_root = Path(work_dir) / "staging" / _safe_name(request.export_prefix)
    if staging_root.exists():  # a previous attempt died here: start again from nothing
        shutil.rmtree(staging_root)
    staging_root.mkdir(parents=True)
    exporters: dict[str, Exporter] = {}
    try:
        spec: DatasetSpec | None = None
        for index, member in enumerate(members):
            episode = replay_fn(member.path, request.replay)
            if spec is None:
                spec = _spec(request, episode)
                for fmt in todo:
                    (staging_root / fmt).mkdir()
                    exporters[fmt] = make_exporter(fmt, staging_root / fmt, spec)
            elif episode.robot != spec.robot:
                raise ExportError(
                    f"member {member.trajectory_id} is robot {episode.robot!r}, the dataset's first is {spec.robot!r}:"
                    " one export holds one robot"
                )
            for exporter in exporters.values():
                exporter.add_episode(episode, member.split)
            del episode
            done = index + 1
            report(ExportProgress(done, total, "replay", 0.9 * done / total, member.trajectory_id))
        for k, fmt in enumerate(todo):
            files = exporters[fmt].finish()
            meta = {**request.meta, "dataset": request.name, "episodes": total, "fps": request.replay.fps}
            manifests[fmt] = publish(store, staging_root / fmt, request.export_prefix, fmt, files=files, meta=meta)
            report(ExportProgress(total, total, "publish", 0.9 + 0.1 * (k + 1) / len(todo), fmt))
    finally:
        shutil.rmtree(staging_root, ignore_errors=True)
    report(ExportProgress(total, total, "done", 1.0))
    return {fmt: manifests[fmt] for fmt in request.formats}
