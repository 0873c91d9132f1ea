"""The API's request and response bodies (pydantic). Inputs forbid unknown fields and bound every string and
number, so a malformed request is a 422 naming the field, never a database error."""

from __future__ import annotations

import json
import math
from datetime import UTC, datetime
from typing import Annotated, Any, Generic, Literal, TypeVar

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, StringConstraints

from vrx_schemas.db.models import CAMPAIGN_STATES, JOB_STATES, QA_LABELS, REPLAY_STATES, ROLES, SESSION_STATES
from vrx_schemas.tasks import ExportFormat

MAX_BIGINT = 2**63 - 1
MAX_INT = 2**31 - 1
MAX_DOC_BYTES = 64 * 1024
MAX_DOC_DEPTH = 8


def _no_nul(value: str) -> str:
    if "\x00" in value:
        raise ValueError("must not contain NUL characters")
    return value


def _check_doc(value: Any, depth: int = 0) -> None:
    if depth > MAX_DOC_DEPTH:
        raise ValueError(f"is nested deeper than {MAX_DOC_DEPTH} levels")
    if isinstance(value, str):
        _no_nul(value)
    elif isinstance(value, float) and not math.isfinite(value):
        raise ValueError("holds a non-finite number (use null)")
    elif isinstance(value, dict):
        for key, item in value.items():
            _no_nul(key)
            _check_doc(item, depth + 1)
    elif isinstance(value, list):
        for item in value:
            _check_doc(item, depth + 1)


def _doc(value: dict[str, Any]) -> dict[str, Any]:
    _check_doc(value)
    if len(json.dumps(value)) > MAX_DOC_BYTES:
        raise ValueError(f"is larger than {MAX_DOC_BYTES} bytes of JSON")
    return value


def _aware(value: datetime) -> datetime:
    """Naive timestamps are UTC; every timestamp is normalised to UTC (out of range: a 422)."""
    try:
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)
    except OverflowError as exc:
        raise ValueError("is out of range once converted to UTC") from exc


Name = Annotated[str, StringConstraints(min_length=1, max_length=200), AfterValidator(_no_nul)]
Ident = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9_][A-Za-z0-9_.\-]{0,127}$")]
OptIdent = Annotated[str, StringConstraints(pattern=r"^([A-Za-z0-9_][A-Za-z0-9_.\-]{0,127})?$")]
Short = Annotated[str, StringConstraints(min_length=1, max_length=128), AfterValidator(_no_nul)]
Text = Annotated[str, StringConstraints(max_length=4000), AfterValidator(_no_nul)]
Email = Annotated[str, StringConstraints(pattern=r"^[^@\s\x00]{1,200}@[^@\s\x00]{1,118}$", max_length=320)]
Doc = Annotated[dict[str, Any], AfterValidator(_doc)]
UTCTime = Annotated[datetime, AfterValidator(_aware)]
Role = Literal["admin", "operator", "consumer", "service"]
CampaignState = Literal["draft", "active", "paused", "done"]
SessionState = Literal["assigned", "active", "ended", "lost", "reassigned"]
JobState = Literal["queued", "running", "done", "failed"]
ReplayState = Literal["pending", "verified", "failed"]
TrajectoryStatus = Literal["succeeded", "failed", "ended", "interrupted"]
QaLabelValue = Literal["accept", "reject"]
QaAuto = Literal["passed", "failed"]
Sha256 = Annotated[str, StringConstraints(pattern=r"^[0-9a-f]{64}$")]
# Object keys and export file paths: "/"-separated segments, none empty or starting with a dot (so no "." or
# ".." segment can step outside a prefix), at most 512 characters.
_KEY_PATTERN = r"^[A-Za-z0-9_][A-Za-z0-9_.\-]*(/[A-Za-z0-9_][A-Za-z0-9_.\-]*)*$"
ObjectKey = Annotated[str, StringConstraints(pattern=_KEY_PATTERN, max_length=512)]

assert set(ROLES) == set(Role.__args__)  # type: ignore[attr-defined]
assert set(CAMPAIGN_STATES) == set(CampaignState.__args__)  # type: ignore[attr-defined]
assert set(SESSION_STATES) == set(SessionState.__args__)  # type: ignore[attr-defined]
assert set(JOB_STATES) == set(JobState.__args__)  # type: ignore[attr-defined]
assert set(REPLAY_STATES) == set(ReplayState.__args__)  # type: ignore[attr-defined]
assert set(QA_LABELS) == set(QaLabelValue.__args__)  # type: ignore[attr-defined]

T = TypeVar("T")


class In(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class Out(BaseModel):
    model_config = ConfigDict(from_attributes=True)


class Page(Out, Generic[T]):
    items: list[T]
    next_cursor: str | None = Field(description="Pass as `cursor` for the next page; null on the last page.")


# ---- auth and operators ---------------------------------------------------------------------------------
class TokenVerifyIn(In):
    token: Annotated[str, StringConstraints(min_length=1, max_length=512)]
    model_config = ConfigDict(json_schema_extra={"examples": [{"token": "vrx_3q2-Jv0..."}]})


class PrincipalOut(Out):
    operator_id: str
    role: Role
    name: str
    expires_at: datetime | None
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [{"operator_id": "op-1a2b", "role": "operator", "name": "Ada", "expires_at": None}]
        }
    )


class OperatorIn(In):
    name: Name
    email: Email | None = None
    role: Role = "operator"
    model_config = ConfigDict(
        json_schema_extra={"examples": [{"name": "Ada Lovelace", "email": "ada@lab.example", "role": "operator"}]}
    )


class OperatorOut(Out):
    id: str
    name: str
    email: str | None
    role: Role
    created_at: datetime
    disabled: bool


class OperatorStats(Out):
    trajectories: int
    successes: int
    success_rate: float | None = Field(description="successes / trajectories; null without trajectories.")
    mean_completion_s: float | None = Field(description="Mean duration of the successful trajectories.")


class OperatorDetail(OperatorOut):
    stats: OperatorStats


class TokenIn(In):
    expires_in_s: Annotated[int, Field(ge=60, le=10 * 365 * 86400)] | None = None
    model_config = ConfigDict(json_schema_extra={"examples": [{"expires_in_s": 86400}]})


class TokenSecretOut(Out):
    id: str
    operator_id: str
    secret: str = Field(description="The bearer secret: shown this once, never again.")
    expires_at: datetime | None


class OperatorCreated(Out):
    operator: OperatorOut
    token: TokenSecretOut


# ---- campaigns ----------------------------------------------------------------------------------------------
class CampaignIn(In):
    name: Name
    robot: Short = "panda"
    task: Short
    control_mode: Annotated[str, StringConstraints(min_length=1, max_length=32), AfterValidator(_no_nul)]
    randomization_cm: Annotated[float, Field(ge=0, le=100)] = 3.0
    target_successes: Annotated[int, Field(ge=0, le=MAX_INT)] = 50
    export_formats: Annotated[list[ExportFormat], Field(max_length=4)] = Field(default_factory=list)
    cameras: Annotated[list[Short], Field(max_length=16)] = Field(default_factory=list)
    state: CampaignState = "draft"
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "name": "place-controller-dec",
                    "robot": "panda",
                    "task": "place",
                    "control_mode": "controller",
                    "randomization_cm": 3.0,
                    "target_successes": 50,
                    "export_formats": ["lerobot", "hdf5"],
                    "cameras": ["front"],
                    "state": "active",
                }
            ]
        }
    )


class CampaignPatch(In):
    name: Name | None = None
    state: CampaignState | None = None
    target_successes: Annotated[int, Field(ge=0, le=MAX_INT)] | None = None
    randomization_cm: Annotated[float, Field(ge=0, le=100)] | None = None
    export_formats: Annotated[list[ExportFormat], Field(max_length=4)] | None = None
    cameras: Annotated[list[Short], Field(max_length=16)] | None = None
    model_config = ConfigDict(json_schema_extra={"examples": [{"state": "paused"}]})


class Progress(Out):
    successes: int
    trajectories: int
    target: int
    fraction: float = Field(description="successes / target, capped at 1 (1 for a target of 0).")


class CampaignOut(Out):
    id: str
    name: str
    robot: str
    task: str
    control_mode: str
    randomization_cm: float
    target_successes: int
    export_formats: list[str]
    cameras: list[str]
    state: CampaignState
    created_at: datetime
    updated_at: datetime


class CampaignDetail(CampaignOut):
    progress: Progress


# ---- sessions -------------------------------------------------------------------------------------------
class SessionIn(In):
    id: Ident
    operator_id: Ident
    campaign_id: Ident | None = None
    worker_id: Ident
    state: SessionState = "assigned"
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [{"id": "s-42", "operator_id": "op-1a2b", "campaign_id": "cmp-9f", "worker_id": "w-1"}]
        }
    )


class SessionPatch(In):
    state: SessionState
    worker_id: Ident | None = None
    model_config = ConfigDict(json_schema_extra={"examples": [{"state": "ended"}]})


class SessionOut(Out):
    id: str
    operator_id: str
    campaign_id: str | None
    worker_id: str
    state: SessionState
    started_at: datetime
    updated_at: datetime
    ended_at: datetime | None


# ---- trajectories -------------------------------------------------------------------------------------------
class TrajectoryRecordIn(BaseModel):
    """vrx_sim.storage.layout.TrajectoryRecord.to_dict(); unknown fields are ignored (newer workers)."""

    model_config = ConfigDict(
        extra="ignore",
        json_schema_extra={
            "examples": [
                {
                    "episode_id": "ep-0001",
                    "campaign_id": "cmp-9f",
                    "operator_id": "op-1a2b",
                    "robot": "panda",
                    "task": "place",
                    "seed": 7,
                    "control_mode": "controller",
                    "status": "succeeded",
                    "reason": "success condition held",
                    "ticks": 1220,
                    "duration_s": 12.2,
                    "success": True,
                    "grasped": True,
                    "sha256": "0" * 64,
                    "size_bytes": 12_500_000,
                    "object_key": "trajectories/cmp-9f/place/ep-0001.mcap",
                    "truncated": False,
                }
            ]
        },
    )

    episode_id: Ident
    campaign_id: OptIdent
    operator_id: OptIdent
    robot: Short
    task: Ident
    seed: Annotated[int, Field(ge=-MAX_BIGINT, le=MAX_BIGINT)]
    control_mode: Annotated[str, StringConstraints(min_length=1, max_length=32), AfterValidator(_no_nul)]
    status: TrajectoryStatus
    reason: Text
    ticks: Annotated[int, Field(ge=0, le=MAX_BIGINT)]
    duration_s: float = Field(description="Non-finite values are accepted and fail the automatic QA.")
    success: bool
    grasped: bool
    sha256: Sha256
    size_bytes: Annotated[int, Field(gt=0, le=MAX_BIGINT)]
    object_key: ObjectKey
    truncated: bool


class QaProblem(BaseModel):
    model_config = ConfigDict(extra="allow")
    code: Annotated[str, StringConstraints(min_length=1, max_length=64), AfterValidator(_no_nul)]
    message: Text
    source: Literal["record", "file", "replay"] = "record"


class TrajectoryOut(Out):
    id: str
    campaign_id: str
    operator_id: str
    robot: str
    task: str
    seed: int
    control_mode: str
    status: TrajectoryStatus
    reason: str
    ticks: int
    duration_s: float
    success: bool
    grasped: bool
    sha256: str
    size_bytes: int
    object_key: str
    truncated: bool
    registered_at: datetime
    metrics: dict[str, Any] | None
    qa_auto: QaAuto
    qa_problems: list[dict[str, Any]]
    qa_file_checked_at: datetime | None
    qa_label: QaLabelValue | None
    qa_reason: str | None
    replay_state: ReplayState
    replay_detail: dict[str, Any] | None


class TrajectoryPatch(In):
    replay_state: ReplayState | None = None
    replay_detail: Doc | None = None
    metrics: Doc | None = None
    qa_problems: Annotated[list[QaProblem], Field(max_length=100)] | None = Field(
        default=None, description="Problems found in the file; replaces earlier file/replay problems."
    )
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "replay_state": "verified",
                    "replay_detail": {"model_sha256_ok": True, "max_pose_error_m": 0.0},
                    "metrics": {"success": True, "completion_time_s": 12.2, "cube_error_cm": 0.4},
                    "qa_problems": [],
                }
            ]
        }
    )


class QaLabelIn(In):
    label: QaLabelValue
    reason: Text = ""
    model_config = ConfigDict(json_schema_extra={"examples": [{"label": "reject", "reason": "cube knocked over"}]})


class QaLabelOut(Out):
    id: int
    trajectory_id: str
    label: QaLabelValue
    reason: str
    labeled_by: str
    created_at: datetime


# ---- datasets and exports ---------------------------------------------------------------------------------
class Selection(In):
    campaign_ids: Annotated[list[Ident], Field(max_length=100)] | None = None
    operator_ids: Annotated[list[Ident], Field(max_length=1000)] | None = None
    tasks: Annotated[list[Ident], Field(max_length=100)] | None = None
    only_success: bool = True
    only_accepted: bool = False
    exclude_rejected: bool = True


class DatasetIn(In):
    name: Name
    selection: Selection = Field(default_factory=Selection)
    validation_fraction: Annotated[float, Field(ge=0, le=1)] = 0.1
    seed: Annotated[int, Field(ge=0, le=MAX_BIGINT)] = 0
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "name": "place-v1",
                    "selection": {"campaign_ids": ["cmp-9f"], "only_success": True},
                    "validation_fraction": 0.1,
                    "seed": 0,
                }
            ]
        }
    )


class DatasetOut(Out):
    id: str
    name: str
    selection: dict[str, Any]
    validation_fraction: float
    seed: int
    created_by: str
    created_at: datetime


class DatasetDetail(DatasetOut):
    members: int
    per_split: dict[str, int]
    per_operator: dict[str, int]


class ExportIn(In):
    formats: Annotated[list[ExportFormat], Field(min_length=1, max_length=4)]
    cameras: Annotated[list[Short], Field(max_length=16)] = Field(default_factory=list)
    fps: Annotated[float, Field(gt=0, le=1000)] = 30.0
    width: Annotated[int, Field(gt=0, le=8192)] = 256
    height: Annotated[int, Field(gt=0, le=8192)] = 256
    model_config = ConfigDict(
        json_schema_extra={"examples": [{"formats": ["lerobot", "rlds"], "cameras": ["front"], "fps": 30}]}
    )


class ExportFile(In):
    format: ExportFormat
    path: ObjectKey
    size_bytes: Annotated[int, Field(ge=0, le=MAX_BIGINT)]
    sha256: Sha256


class ExportPatch(In):
    state: JobState | None = None
    progress: Annotated[float, Field(ge=0, le=1)] | None = None
    error: Text | None = None
    files: Annotated[list[ExportFile], Field(max_length=10000)] | None = None
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "state": "done",
                    "progress": 1.0,
                    "files": [{"format": "hdf5", "path": "hdf5/data.hdf5", "size_bytes": 1024, "sha256": "0" * 64}],
                }
            ]
        }
    )


class ExportOut(Out):
    id: str
    dataset_id: str
    formats: list[str]
    cameras: list[str]
    fps: float
    width: int
    height: int
    state: JobState
    progress: float
    error: str | None
    files: list[dict[str, Any]]
    output_prefix: str
    created_by: str
    created_at: datetime
    updated_at: datetime


# ---- training runs and evaluations ------------------------------------------------------------------------
class TrainingRunIn(In):
    name: Name
    export_id: Ident | None = None
    config: Doc = Field(default_factory=dict)
    model_config = ConfigDict(
        json_schema_extra={"examples": [{"name": "moe-lstm-place", "config": {"policy": "moe_lstm", "epochs": 50}}]}
    )


class JobPatch(In):
    state: JobState | None = None
    metrics: Doc | None = None
    error: Text | None = None
    model_config = ConfigDict(json_schema_extra={"examples": [{"state": "done", "metrics": {"val_loss": 0.012}}]})


class TrainingRunOut(Out):
    id: str
    name: str
    export_id: str | None
    config: dict[str, Any]
    state: JobState
    metrics: dict[str, Any]
    error: str | None
    created_at: datetime
    updated_at: datetime


class EvaluationIn(In):
    training_run_id: Ident | None = None
    config: Doc = Field(default_factory=dict)
    model_config = ConfigDict(
        json_schema_extra={"examples": [{"training_run_id": "run-1", "config": {"task": "place", "episodes": 20}}]}
    )


class EvaluationOut(Out):
    id: str
    training_run_id: str | None
    config: dict[str, Any]
    state: JobState
    metrics: dict[str, Any]
    error: str | None
    created_at: datetime
    updated_at: datetime


# ---- workers and stats --------------------------------------------------------------------------------------
class WorkerHeartbeat(In):
    robots: Annotated[list[Short], Field(max_length=64)] = Field(default_factory=list)
    scenes: Annotated[list[Short], Field(max_length=256)] = Field(default_factory=list)
    sessions: Annotated[int, Field(ge=0, le=MAX_INT)] = 0
    capacity: Annotated[int, Field(ge=0, le=MAX_INT)] = 0
    tick_stats: Doc = Field(default_factory=dict)
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "robots": ["panda"],
                    "scenes": ["panda/place"],
                    "sessions": 12,
                    "capacity": 20,
                    "tick_stats": {"late_ticks_pct": 0.1, "tick_us_p50": 900},
                }
            ]
        }
    )


class WorkerOut(Out):
    id: str
    robots: list[str]
    scenes: list[str]
    sessions: int
    capacity: int
    tick_stats: dict[str, Any]
    last_seen_at: datetime
    live: bool


class GroupStats(Out):
    task: str
    control_mode: str
    operator_id: str
    trajectories: int
    successes: int
    success_rate: float
    mean_completion_s: float | None


class CampaignProgress(Progress):
    campaign_id: str
    name: str
    state: CampaignState


class StatsOut(Out):
    trajectories: int
    successes: int
    groups: list[GroupStats]
    campaigns: list[CampaignProgress]
    live_sessions: int
    live_workers: int
