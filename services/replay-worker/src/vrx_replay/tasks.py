"""The replay workers' Celery tasks, registered under the names of vrx_schemas.tasks.

Each task validates its payload with the contract's model, fetches what it needs from the object store into a
private work folder, does the work (``verify.verify_file``, ``export.run_export``) and reports to the API. A
failure of the input (a trajectory that cannot be replayed, a format that cannot hold it) is reported as the
job's failure and not retried; a failure of the infrastructure (store or API unreachable) raises, so the task
is retried with back-off, and a lost worker's task is delivered again (see ``vrx_replay.queue``).
"""

from __future__ import annotations

import logging
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import obstore as obs
from celery import Task
from obstore.exceptions import BaseError, NotFoundError
from obstore.store import ObjectStore

from vrx_replay.errors import ReplayError
from vrx_replay.export import ExportProgress, ExportRequest, Member, export_cameras, run_export
from vrx_replay.exporters import ExportError
from vrx_replay.pipeline import ReplayConfig
from vrx_replay.queue import app
from vrx_replay.report import Reporter
from vrx_replay.settings import ReplaySettings
from vrx_replay.verify import verify_file
from vrx_schemas.tasks import EXPORT_DATASET, VERIFY_TRAJECTORY, ExportDataset, VerifyTrajectory
from vrx_sim.storage.store import open_store

log = logging.getLogger("vrx_replay.tasks")


class MissingObjectError(ReplayError):
    """A member's object is not in the store."""


def fetch(store: ObjectStore, key: str, dest: Path) -> Path:
    """Streams one object to a local file (written aside, then renamed: never a half file under its name)."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    part = dest.with_name(dest.name + ".part")
    try:
        result = obs.get(store, key)
        with part.open("wb") as f:
            for chunk in result.stream():
                f.write(chunk)
    except (NotFoundError, FileNotFoundError) as exc:
        raise MissingObjectError(f"object {key!r} is not in the store") from exc
    except BaseError as exc:
        raise OSError(f"fetching {key!r}: {exc}") from exc
    part.replace(dest)
    return dest


def _throttled(reporter: Reporter, export_id: str, every_s: float = 2.0) -> Callable[[ExportProgress], None]:
    last = [0.0]

    def report(p: ExportProgress) -> None:
        now = time.monotonic()
        if p.stage == "done" or now - last[0] >= every_s:
            last[0] = now
            reporter.export(export_id, state="running", progress=round(min(p.fraction, 0.99), 4))

    return report


def export_job(job: ExportDataset, settings: ReplaySettings, reporter: Reporter) -> dict[str, Any]:
    """The body of the export task (also callable in-process): returns the files reported to the API."""
    store = open_store(settings.resolved_store_url())
    work = settings.resolved_work_dir() / "downloads" / job.export_id
    shutil.rmtree(work, ignore_errors=True)
    reporter.export(job.export_id, state="running", progress=0.0)
    try:
        members = [
            Member(m.trajectory_id, fetch(store, m.object_key, work / f"{i:06d}.mcap"), m.split)
            for i, m in enumerate(job.members)
        ]
        request = ExportRequest(
            name=job.dataset_id,
            formats=tuple(job.formats),
            replay=ReplayConfig(
                cameras=export_cameras(job.cameras, job.width, job.height),
                fps=job.fps,
                quality=settings.render_quality,
            ),
            export_prefix=job.output_prefix,
            meta={"export_id": job.export_id, "dataset_id": job.dataset_id},
        )
        manifests = run_export(
            request, members, store, settings.resolved_work_dir(), progress=_throttled(reporter, job.export_id)
        )
    except (ExportError, ReplayError, ValueError) as exc:
        reporter.export(job.export_id, state="failed", error=str(exc))
        log.warning("export failed", extra={"export_id": job.export_id, "error": str(exc)})
        return {"export_id": job.export_id, "state": "failed", "error": str(exc)}
    finally:
        shutil.rmtree(work, ignore_errors=True)
    files = [
        {"format": fmt, "path": f"{fmt}/{f.path}", "size_bytes": f.size_bytes, "sha256": f.sha256}
        for fmt, manifest in manifests.items()
        for f in manifest.files
    ]
    reporter.export(job.export_id, state="done", progress=1.0, files=files)
    return {"export_id": job.export_id, "state": "done", "files": len(files)}


def verify_job(job: VerifyTrajectory, settings: ReplaySettings, reporter: Reporter) -> dict[str, Any]:
    store = open_store(settings.resolved_store_url())
    work = settings.resolved_work_dir() / "verify"
    path = work / f"{job.trajectory_id}.mcap"
    try:
        fetch(store, job.object_key, path)
        report = verify_file(path)
    except MissingObjectError as exc:
        problem = {"code": "missing", "source": "replay", "message": str(exc)}
        reporter.trajectory(job.trajectory_id, replay_state="failed", qa_problems=[problem])
        return {"trajectory_id": job.trajectory_id, "ok": False}
    finally:
        path.unlink(missing_ok=True)
    fields: dict[str, Any] = {
        "replay_state": "verified" if report.ok else "failed",
        "replay_detail": {"ticks": report.ticks, "truncated": report.truncated},
        "qa_problems": report.problems,
    }
    if report.metrics is not None:
        fields["metrics"] = report.metrics
    reporter.trajectory(job.trajectory_id, **fields)
    return {"trajectory_id": job.trajectory_id, "ok": report.ok}


@app.task(name=EXPORT_DATASET, bind=True, max_retries=8)
def export_dataset(self: Task[Any, Any], payload: dict[str, Any]) -> dict[str, Any]:
    settings = ReplaySettings()
    try:
        return export_job(ExportDataset.model_validate(payload), settings, Reporter.from_settings(settings))
    except OSError as exc:  # store or API unreachable: try again later
        raise self.retry(exc=exc, countdown=min(5 * 2**self.request.retries, 300)) from exc


@app.task(name=VERIFY_TRAJECTORY, bind=True, max_retries=8)
def verify_trajectory(self: Task[Any, Any], payload: dict[str, Any]) -> dict[str, Any]:
    settings = ReplaySettings()
    try:
        return verify_job(VerifyTrajectory.model_validate(payload), settings, Reporter.from_settings(settings))
    except OSError as exc:
        raise self.retry(exc=exc, countdown=min(5 * 2**self.request.retries, 300)) from exc
