"""Object-store layout of trajectories, in one place: object keys, where the checksum lives, the registered record.

Keys::

    trajectories/<campaign id, or 'default'>/<task>/<episode id>.mcap

Every key segment is checked (letters, digits, '_', '-', '.'; no leading '.'), so a key never escapes its prefix
and reads the same on every store. The key depends only on the episode header, so a retried or resumed upload
of an episode always targets the same object.

The content checksum (sha256 of the whole file, lowercase hex) is stored with the object:

* as the user-defined attribute ``sha256`` where the store keeps attributes (S3: ``x-amz-meta-sha256``; the
  in-memory store);
* in a sidecar object ``<key>.sha256`` where it does not (the local folder store): one line in the format of
  ``sha256sum``, so ``sha256sum -c`` checks a local copy.
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, fields
from typing import TYPE_CHECKING, Any

from vrx_schemas.trajectory import STATUS_INTERRUPTED, EpisodeHeader, EpisodeOutcome

if TYPE_CHECKING:
    from vrx_sim.recording.reader import Trajectory

TRAJECTORY_PREFIX = "trajectories"
DEFAULT_CAMPAIGN = "default"
TRAJECTORY_SUFFIX = ".mcap"
CHECKSUM_ATTRIBUTE = "sha256"  # user-defined object metadata
CHECKSUM_SIDECAR_SUFFIX = ".sha256"
CONTENT_TYPE = "application/x-mcap"

STATUSES = ("succeeded", "failed", "ended", STATUS_INTERRUPTED)

_SEGMENT = re.compile(r"^[A-Za-z0-9_\-][A-Za-z0-9_.\-]{0,127}$")
_SHA256 = re.compile(r"^[0-9a-f]{64}$")


def _segment(kind: str, value: str) -> str:
    if not _SEGMENT.match(value):
        raise ValueError(
            f"{kind} {value!r} cannot be part of an object key: use 1-128 letters, digits, '_', '-' or '.' "
            "(not starting with '.')"
        )
    return value


def trajectory_key(campaign_id: str, task: str, episode_id: str) -> str:
    """The object key of an episode's trajectory file."""
    campaign = _segment("campaign id", campaign_id) if campaign_id else DEFAULT_CAMPAIGN
    return (
        f"{TRAJECTORY_PREFIX}/{campaign}/{_segment('task', task)}/{_segment('episode id', episode_id)}"
        f"{TRAJECTORY_SUFFIX}"
    )


def checksum_sidecar_key(key: str) -> str:
    """Where the checksum of `key` lives on stores without object attributes."""
    return key + CHECKSUM_SIDECAR_SUFFIX


def sidecar_text(sha256: str, key: str) -> str:
    """The sidecar's content: one ``sha256sum`` line naming the object's file name."""
    return f"{check_sha256(sha256)}  {key.rsplit('/', 1)[-1]}\n"


def parse_sidecar(text: str) -> str:
    """The checksum in a sidecar; ValueError if it holds none."""
    head = text.split(maxsplit=1)
    if not head:
        raise ValueError("empty checksum sidecar")
    return check_sha256(head[0])


def check_sha256(value: str) -> str:
    if not _SHA256.match(value):
        raise ValueError(f"{value!r} is not a lowercase hex sha256 digest")
    return value


@dataclass(frozen=True)
class TrajectoryRecord:
    """What registration tells the API about one uploaded trajectory (the row the API keeps).

    ``status`` comes from the outcome record ('succeeded', 'failed', 'ended'), or is 'interrupted' for a file
    without one (a killed or aborted worker); ``truncated`` says the file ended without its footer. For an
    interrupted episode ``ticks`` is the last recorded tick and ``duration_s`` the simulated time it reached;
    ``success`` and ``grasped`` are False (as the metrics count them).
    """

    episode_id: str
    campaign_id: str
    operator_id: str
    robot: str
    task: str
    seed: int
    control_mode: str
    status: str
    reason: str
    ticks: int
    duration_s: float
    success: bool
    grasped: bool
    sha256: str
    size_bytes: int
    object_key: str
    truncated: bool

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"status {self.status!r} is not one of {', '.join(STATUSES)}")
        check_sha256(self.sha256)
        if self.size_bytes <= 0:
            raise ValueError(f"size_bytes must be positive, not {self.size_bytes}")

    @property
    def interrupted(self) -> bool:
        return self.status == STATUS_INTERRUPTED

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrajectoryRecord:
        names = {f.name for f in fields(cls)}
        missing = names - data.keys()
        if missing:
            raise ValueError(f"trajectory record misses {', '.join(sorted(missing))}")
        return cls(**{k: data[k] for k in names})

    @classmethod
    def from_trajectory(cls, traj: Trajectory, *, sha256: str, size_bytes: int) -> TrajectoryRecord:
        """The record of a file that was read with read_trajectory; the object key follows from its header."""
        return cls.from_parts(
            traj.header, traj.effective_outcome, truncated=traj.truncated, sha256=sha256, size_bytes=size_bytes
        )

    @classmethod
    def from_parts(
        cls, h: EpisodeHeader, out: EpisodeOutcome, *, truncated: bool, sha256: str, size_bytes: int
    ) -> TrajectoryRecord:
        """The record of a file with header `h` and (effective) outcome `out`."""
        return cls(
            episode_id=h.episode_id,
            campaign_id=h.campaign_id,
            operator_id=h.operator_id,
            robot=h.robot,
            task=h.task,
            seed=h.seed,
            control_mode=h.control_mode,
            status=out.status,
            reason=out.reason,
            ticks=out.ticks,
            duration_s=out.duration_s,
            success=out.success,
            grasped=out.grasped,
            sha256=sha256,
            size_bytes=size_bytes,
            object_key=trajectory_key(h.campaign_id, h.task, h.episode_id),
            truncated=truncated,
        )
