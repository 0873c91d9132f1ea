"""Celery task names and payloads between the API (the only producer) and the replay workers (the consumers).

The API sends tasks by name (``celery_app.send_task(NAME, kwargs={"payload": model.model_dump(mode="json")})``)
and never imports worker code; a worker registers its task under the same name and validates what it gets with
the payload model here (``VerifyTrajectory.model_validate(payload)``). Payloads are plain JSON (the Celery
serializer is JSON), one keyword argument ``payload``, so a new optional field never breaks an older worker.

Tasks:

* ``vrx.replay.verify_trajectory``: enqueued at registration of a trajectory (from the API's outbox, so a
  broker that is down delays it and loses nothing). The worker replays the file and reports what it found with
  ``PATCH /api/v1/trajectories/{id}`` (replay QA).
* ``vrx.replay.export_dataset``: enqueued by ``POST /api/v1/datasets/{id}/exports``. The worker renders the
  members, writes every format under ``output_prefix`` (staging, then published complete) and reports progress,
  state and files with ``PATCH /api/v1/exports/{export_id}``.

Both are idempotent for the same payload (a redelivered task finds the published output or starts again).
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Final, Literal

from pydantic import BaseModel, ConfigDict, Field

VERIFY_TRAJECTORY: Final = "vrx.replay.verify_trajectory"
EXPORT_DATASET: Final = "vrx.replay.export_dataset"

# The queue each task goes to (workers consume it with `celery worker -Q vrx.replay`).
REPLAY_QUEUE: Final = "vrx.replay"

EXPORT_FORMATS: Final = ("lerobot", "rlds", "hdf5", "rosbag")
ExportFormat = Literal["lerobot", "rlds", "hdf5", "rosbag"]
Split = Literal["train", "validation"]

# The keyword argument that carries the payload.
PAYLOAD_KWARG: Final = "payload"


class _Payload(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True)


class VerifyTrajectory(_Payload):
    """Replay one registered trajectory and check it (model hash, kinematic replay, re-simulation)."""

    trajectory_id: str = Field(description="The API's trajectory id (the episode id).")
    object_key: str = Field(description="Object-store key of the MCAP file (vrx_sim.storage.layout).")
    sha256: str = Field(default="", description="Content hash registered for the object (empty if unknown).")
    campaign_id: str = Field(default="", description="The campaign the trajectory belongs to ('' for none).")


class ExportMember(_Payload):
    trajectory_id: str
    object_key: str
    split: Split


class ExportDataset(_Payload):
    """Render a dataset's members and write them in the requested formats."""

    export_id: str
    dataset_id: str
    formats: list[ExportFormat] = Field(min_length=1)
    cameras: list[str] = Field(default_factory=list, description="Camera names; empty: the robot's defaults.")
    fps: float = Field(default=30.0, gt=0)
    width: int = Field(default=256, gt=0)
    height: int = Field(default=256, gt=0)
    members: list[ExportMember] = Field(default_factory=list)
    output_prefix: str = Field(description="Object-store prefix of the export: exports/<export_id>.")


TASK_PAYLOADS: Final[dict[str, type[_Payload]]] = {
    VERIFY_TRAJECTORY: VerifyTrajectory,
    EXPORT_DATASET: ExportDataset,
}


def default_broker_url(data_dir: Path) -> str:
    """The embedded queue: Celery's SQLAlchemy transport on a SQLite file in the data dir (the API and the replay
    workers of one machine share it). Production uses Redis (``redis://host:6379/0``)."""
    return f"sqla+sqlite:///{(Path(data_dir).resolve() / 'queue.sqlite').as_posix()}"


def assign_split(trajectory_id: str, seed: int, validation_fraction: float) -> Split:
    """The split of a dataset member: deterministic for (seed, trajectory id), independent of the order and of
    the other members, so a dataset grown by new trajectories keeps every earlier assignment."""
    if not 0.0 <= validation_fraction <= 1.0:
        raise ValueError(f"validation_fraction must be within [0, 1], not {validation_fraction}")
    digest = hashlib.sha256(f"{seed}:{trajectory_id}".encode()).digest()
    unit = int.from_bytes(digest[:8], "big") / 2**64
    return "validation" if unit < validation_fraction else "train"


def export_prefix(export_id: str) -> str:
    """Where an export's files are published: ``exports/<export_id>/<format>/...``."""
    return f"exports/{export_id}"
