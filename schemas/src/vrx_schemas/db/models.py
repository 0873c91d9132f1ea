"""The API's tables (SQLAlchemy 2, typed). The API is their only writer; migrations live in ``migrations/``.

Ids are strings the API generates (``<prefix>-<hex>``), except trajectories, whose id is the episode id the
recording carries. A trajectory keeps the campaign and operator ids of its recording as plain columns (no foreign
key): a worker's registration never fails because an id is unknown here, and the dashboard joins where they match.

Listing order is keyset pagination on ``(registered_at, id)`` (newest first); every filter of the trajectory
listing has an index that ends in those two columns, so a page costs an index range scan at any table size.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column, relationship

from vrx_schemas.db.base import Base, JSONDoc, UTCDateTime, utcnow

ROLES = ("admin", "operator", "consumer", "service")
CAMPAIGN_STATES = ("draft", "active", "paused", "done")
SESSION_STATES = ("assigned", "active", "ended", "lost", "reassigned")
TRAJECTORY_STATUSES = ("succeeded", "failed", "ended", "interrupted")
QA_AUTO = ("passed", "failed")
QA_LABELS = ("accept", "reject")
REPLAY_STATES = ("pending", "verified", "failed")
SPLITS = ("train", "validation")
JOB_STATES = ("queued", "running", "done", "failed")


def _one_of(column: str, values: tuple[str, ...], name: str) -> sa.CheckConstraint:
    allowed = ", ".join(f"'{v}'" for v in values)
    return sa.CheckConstraint(f"{column} IN ({allowed})", name=name)


class Operator(Base):
    __tablename__ = "operators"
    __table_args__ = (_one_of("role", ROLES, "role"),)

    id: Mapped[str] = mapped_column(sa.String(64), primary_key=True)
    name: Mapped[str] = mapped_column(sa.String(200))
    email: Mapped[str | None] = mapped_column(sa.String(320))
    role: Mapped[str] = mapped_column(sa.String(16))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    disabled: Mapped[bool] = mapped_column(sa.Boolean, default=False)

    tokens: Mapped[list[Token]] = relationship(back_populates="operator", cascade="all, delete-orphan")


class Token(Base):
    """A bearer token, stored as the sha256 of the secret only (tokens are 256-bit random: no salt needed)."""

    __tablename__ = "tokens"

    id: Mapped[str] = mapped_column(sa.String(64), primary_key=True)
    operator_id: Mapped[str] = mapped_column(sa.ForeignKey("operators.id", ondelete="CASCADE"), index=True)
    token_hash: Mapped[str] = mapped_column(sa.String(64), unique=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    expires_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    revoked_at: Mapped[datetime | None] = mapped_column(UTCDateTime())

    operator: Mapped[Operator] = relationship(back_populates="tokens")


class Campaign(Base):
    __tablename__ = "campaigns"
    __table_args__ = (
        _one_of("state", CAMPAIGN_STATES, "state"),
        sa.CheckConstraint("target_successes >= 0", name="target_successes"),
    )

    id: Mapped[str] = mapped_column(sa.String(64), primary_key=True)
    name: Mapped[str] = mapped_column(sa.String(200), unique=True)
    robot: Mapped[str] = mapped_column(sa.String(128))
    task: Mapped[str] = mapped_column(sa.String(128))
    control_mode: Mapped[str] = mapped_column(sa.String(32))
    randomization_cm: Mapped[float] = mapped_column(sa.Float, default=3.0)
    target_successes: Mapped[int] = mapped_column(sa.Integer)
    export_formats: Mapped[list[str]] = mapped_column(JSONDoc, default=list)
    cameras: Mapped[list[str]] = mapped_column(JSONDoc, default=list)
    state: Mapped[str] = mapped_column(sa.String(16), default="draft")
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, index=True)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, onupdate=utcnow)


class Session(Base):
    """A teleoperation session as the session service reports it (assignment of an operator to a worker)."""

    __tablename__ = "sessions"
    __table_args__ = (
        _one_of("state", SESSION_STATES, "state"),
        sa.Index("ix_sessions_state_started_at", "state", "started_at"),
    )

    id: Mapped[str] = mapped_column(sa.String(128), primary_key=True)
    operator_id: Mapped[str] = mapped_column(sa.String(128), index=True)
    campaign_id: Mapped[str | None] = mapped_column(sa.String(128), index=True)
    worker_id: Mapped[str] = mapped_column(sa.String(128))
    state: Mapped[str] = mapped_column(sa.String(16))
    started_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, onupdate=utcnow)
    ended_at: Mapped[datetime | None] = mapped_column(UTCDateTime())


class Trajectory(Base):
    """A registered trajectory: every field of vrx_sim.storage.layout.TrajectoryRecord, its metrics and its QA."""

    __tablename__ = "trajectories"
    __table_args__ = (
        _one_of("status", TRAJECTORY_STATUSES, "status"),
        _one_of("qa_auto", QA_AUTO, "qa_auto"),
        sa.CheckConstraint("qa_label IS NULL OR qa_label IN ('accept', 'reject')", name="qa_label"),
        _one_of("replay_state", REPLAY_STATES, "replay_state"),
        sa.Index("ix_trajectories_registered_at_id", "registered_at", "id"),
        sa.Index("ix_trajectories_campaign_id_registered_at_id", "campaign_id", "registered_at", "id"),
        sa.Index("ix_trajectories_operator_id_registered_at_id", "operator_id", "registered_at", "id"),
        sa.Index("ix_trajectories_task_registered_at_id", "task", "registered_at", "id"),
        sa.Index("ix_trajectories_campaign_id_success", "campaign_id", "success"),
        sa.Index("ix_trajectories_task_control_mode", "task", "control_mode"),
        sa.Index(
            "ix_trajectories_qa_file_pending",
            "registered_at",
            postgresql_where=sa.text("qa_file_checked_at IS NULL"),
            sqlite_where=sa.text("qa_file_checked_at IS NULL"),
        ),
    )

    # The record (vrx_sim.storage.layout.TrajectoryRecord); id is its episode_id.
    id: Mapped[str] = mapped_column(sa.String(128), primary_key=True)
    campaign_id: Mapped[str] = mapped_column(sa.String(128))
    operator_id: Mapped[str] = mapped_column(sa.String(128))
    robot: Mapped[str] = mapped_column(sa.String(128))
    task: Mapped[str] = mapped_column(sa.String(128))
    seed: Mapped[int] = mapped_column(sa.BigInteger)
    control_mode: Mapped[str] = mapped_column(sa.String(32))
    status: Mapped[str] = mapped_column(sa.String(16))
    reason: Mapped[str] = mapped_column(sa.Text)
    ticks: Mapped[int] = mapped_column(sa.BigInteger)
    duration_s: Mapped[float] = mapped_column(sa.Float)
    success: Mapped[bool] = mapped_column(sa.Boolean)
    grasped: Mapped[bool] = mapped_column(sa.Boolean)
    sha256: Mapped[str] = mapped_column(sa.String(64), unique=True)
    size_bytes: Mapped[int] = mapped_column(sa.BigInteger)
    object_key: Mapped[str] = mapped_column(sa.String(512))
    truncated: Mapped[bool] = mapped_column(sa.Boolean)
    registered_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)

    # The paper's metrics (vrx_sim.metrics.EpisodeMetrics), once the file was read; null before.
    metrics: Mapped[dict[str, Any] | None] = mapped_column(JSONDoc)
    # Automatic QA: from the record at registration, completed from the file (qa_file_checked_at set then).
    qa_auto: Mapped[str] = mapped_column(sa.String(16))
    qa_problems: Mapped[list[dict[str, Any]]] = mapped_column(JSONDoc, default=list)
    qa_file_checked_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    # The latest human label (history in qa_labels).
    qa_label: Mapped[str | None] = mapped_column(sa.String(16))
    qa_reason: Mapped[str | None] = mapped_column(sa.Text)
    # What the replay worker found (vrx.replay.verify_trajectory).
    replay_state: Mapped[str] = mapped_column(sa.String(16), default="pending")
    replay_detail: Mapped[dict[str, Any] | None] = mapped_column(JSONDoc)


class QaLabel(Base):
    __tablename__ = "qa_labels"
    __table_args__ = (_one_of("label", QA_LABELS, "label"),)

    id: Mapped[int] = mapped_column(sa.BigInteger().with_variant(sa.Integer, "sqlite"), primary_key=True)
    trajectory_id: Mapped[str] = mapped_column(sa.ForeignKey("trajectories.id", ondelete="CASCADE"), index=True)
    label: Mapped[str] = mapped_column(sa.String(16))
    reason: Mapped[str] = mapped_column(sa.Text, default="")
    labeled_by: Mapped[str] = mapped_column(sa.String(64))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class Dataset(Base):
    __tablename__ = "datasets"

    id: Mapped[str] = mapped_column(sa.String(64), primary_key=True)
    name: Mapped[str] = mapped_column(sa.String(200), unique=True)
    selection: Mapped[dict[str, Any]] = mapped_column(JSONDoc)
    validation_fraction: Mapped[float] = mapped_column(sa.Float)
    seed: Mapped[int] = mapped_column(sa.BigInteger)
    created_by: Mapped[str] = mapped_column(sa.String(64))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, index=True)

    members: Mapped[list[DatasetMember]] = relationship(
        back_populates="dataset", cascade="all, delete-orphan", order_by="DatasetMember.trajectory_id"
    )


class DatasetMember(Base):
    __tablename__ = "dataset_members"
    __table_args__ = (_one_of("split", SPLITS, "split"),)

    dataset_id: Mapped[str] = mapped_column(sa.ForeignKey("datasets.id", ondelete="CASCADE"), primary_key=True)
    trajectory_id: Mapped[str] = mapped_column(
        sa.ForeignKey("trajectories.id", ondelete="RESTRICT"), primary_key=True, index=True
    )
    split: Mapped[str] = mapped_column(sa.String(16))

    dataset: Mapped[Dataset] = relationship(back_populates="members")


class Export(Base):
    __tablename__ = "exports"
    __table_args__ = (
        _one_of("state", JOB_STATES, "state"),
        sa.CheckConstraint("progress >= 0 AND progress <= 1", name="progress"),
    )

    id: Mapped[str] = mapped_column(sa.String(64), primary_key=True)
    dataset_id: Mapped[str] = mapped_column(sa.ForeignKey("datasets.id", ondelete="CASCADE"), index=True)
    formats: Mapped[list[str]] = mapped_column(JSONDoc)
    cameras: Mapped[list[str]] = mapped_column(JSONDoc, default=list)
    fps: Mapped[float] = mapped_column(sa.Float)
    width: Mapped[int] = mapped_column(sa.Integer)
    height: Mapped[int] = mapped_column(sa.Integer)
    state: Mapped[str] = mapped_column(sa.String(16), default="queued")
    progress: Mapped[float] = mapped_column(sa.Float, default=0.0)
    error: Mapped[str | None] = mapped_column(sa.Text)
    files: Mapped[list[dict[str, Any]]] = mapped_column(JSONDoc, default=list)
    output_prefix: Mapped[str] = mapped_column(sa.String(512))
    created_by: Mapped[str] = mapped_column(sa.String(64))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, index=True)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, onupdate=utcnow)


class TrainingRun(Base):
    __tablename__ = "training_runs"
    __table_args__ = (_one_of("state", JOB_STATES, "state"),)

    id: Mapped[str] = mapped_column(sa.String(64), primary_key=True)
    name: Mapped[str] = mapped_column(sa.String(200))
    export_id: Mapped[str | None] = mapped_column(sa.ForeignKey("exports.id", ondelete="SET NULL"), index=True)
    config: Mapped[dict[str, Any]] = mapped_column(JSONDoc, default=dict)
    state: Mapped[str] = mapped_column(sa.String(16), default="queued")
    metrics: Mapped[dict[str, Any]] = mapped_column(JSONDoc, default=dict)
    error: Mapped[str | None] = mapped_column(sa.Text)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, index=True)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, onupdate=utcnow)


class Evaluation(Base):
    __tablename__ = "evaluations"
    __table_args__ = (_one_of("state", JOB_STATES, "state"),)

    id: Mapped[str] = mapped_column(sa.String(64), primary_key=True)
    training_run_id: Mapped[str | None] = mapped_column(
        sa.ForeignKey("training_runs.id", ondelete="SET NULL"), index=True
    )
    config: Mapped[dict[str, Any]] = mapped_column(JSONDoc, default=dict)
    state: Mapped[str] = mapped_column(sa.String(16), default="queued")
    metrics: Mapped[dict[str, Any]] = mapped_column(JSONDoc, default=dict)
    error: Mapped[str | None] = mapped_column(sa.Text)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, index=True)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, onupdate=utcnow)


class Worker(Base):
    """The last heartbeat of a sim-worker (live when seen recently)."""

    __tablename__ = "workers"

    id: Mapped[str] = mapped_column(sa.String(128), primary_key=True)
    robots: Mapped[list[str]] = mapped_column(JSONDoc, default=list)
    scenes: Mapped[list[str]] = mapped_column(JSONDoc, default=list)
    sessions: Mapped[int] = mapped_column(sa.Integer, default=0)
    capacity: Mapped[int] = mapped_column(sa.Integer, default=0)
    tick_stats: Mapped[dict[str, Any]] = mapped_column(JSONDoc, default=dict)
    last_seen_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, index=True)


class OutboxTask(Base):
    """A Celery task to send (transactional outbox): written in the same transaction as the change that calls
    for it, sent by the API's dispatcher, retried with back-off while the broker is down."""

    __tablename__ = "outbox"
    __table_args__ = (
        sa.Index(
            "ix_outbox_pending",
            "next_attempt_at",
            postgresql_where=sa.text("sent_at IS NULL"),
            sqlite_where=sa.text("sent_at IS NULL"),
        ),
    )

    id: Mapped[int] = mapped_column(sa.BigInteger().with_variant(sa.Integer, "sqlite"), primary_key=True)
    task_name: Mapped[str] = mapped_column(sa.String(128))
    payload: Mapped[dict[str, Any]] = mapped_column(JSONDoc)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    attempts: Mapped[int] = mapped_column(sa.Integer, default=0)
    next_attempt_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    sent_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    last_error: Mapped[str | None] = mapped_column(sa.Text)
