"""Trajectory file layout: one MCAP file per episode, self-contained for exact replay years later.

Channels carry protobuf messages of vrx.v1 (one message per 100 Hz tick on the state channels). Metadata records
and attachments carry what a replay needs besides the states: the compiled model, its source, the sim options,
the robot, task, seed, control mode and operator. The outcome record is written last; a file without it was
interrupted, and its readers say so.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Any

PROFILE = "vrobotix"
LAYOUT_VERSION = "1"

# Channels (topic -> protobuf message full name).
TOPIC_SIM_STATE = "/sim/state"
TOPIC_TASK_STATUS = "/task/status"
TOPIC_OPERATOR_INPUT = "/operator/input"
TOPIC_EVENTS = "/episode/events"
CHANNELS: dict[str, str] = {
    TOPIC_SIM_STATE: "vrx.v1.SimState",
    TOPIC_TASK_STATUS: "vrx.v1.TaskStatus",
    TOPIC_OPERATOR_INPUT: "vrx.v1.OperatorInput",
    TOPIC_EVENTS: "vrx.v1.EpisodeEvent",
}

# Metadata records.
METADATA_EPISODE = "vrx.episode"  # EpisodeHeader, written first
METADATA_OUTCOME = "vrx.outcome"  # EpisodeOutcome, written last

# Attachments.
# mj_saveModel of the compiled scene, zstd-compressed: exact (a recompiled XML is not bit-identical), specific
# to the MuJoCo version in the header. Mesh BVHs dominate it: about 2.6 MB for the Panda scenes
# (their visual meshes decimated to 3000 triangles a link when compiled; 11.6 MB with the meshes as shipped).
ATTACHMENT_MODEL_MJB = "model.mjb.zst"
# MjSpec.to_xml of the scene, zstd-compressed: readable, portable; it references the mesh files as shipped, but
# for the decimated visual meshes, which it holds (0.8 MB for the Panda, 0.29 MB compressed). Every episode file
# carries both attachments, so they are most of the bytes an episode writes (3.4 of 3.6 MB with this one plain).
ATTACHMENT_MODEL_XML = "model.xml.zst"
# Files recorded before the XML was compressed carry it plain under this name; readers take either.
ATTACHMENT_MODEL_XML_PLAIN = "model.xml"
MEDIA_MJB = "application/vnd.mujoco.mjb+zstd"
MEDIA_XML = "application/xml+zstd"
MEDIA_XML_PLAIN = "application/xml"
MODEL_ZSTD_LEVEL = 10


def compress_model(mjb: bytes) -> bytes:
    """The attachment bytes of a compiled model (done once per compiled scene, not per episode)."""
    import zstandard

    return zstandard.ZstdCompressor(level=MODEL_ZSTD_LEVEL).compress(mjb)


def decompress_model(blob: bytes) -> bytes:
    import zstandard

    return zstandard.ZstdDecompressor().decompress(blob)


def compress_xml(xml: str) -> bytes:
    """The attachment bytes of a scene's XML (done once per compiled scene, as compress_model)."""
    return compress_model(xml.encode())


@dataclass(frozen=True)
class EpisodeHeader:
    """Everything a replay needs besides the per-tick states. Stored as string fields of a metadata record."""

    episode_id: str
    robot: str
    task: str
    seed: int
    control_mode: str
    operator_id: str
    tick_hz: int
    substeps: int
    timestep: float
    mujoco_version: str
    model_sha256: str
    sim_options: dict[str, Any] = field(default_factory=dict)
    task_params: dict[str, Any] = field(default_factory=dict)
    campaign_id: str = ""
    layout_version: str = LAYOUT_VERSION
    # The robot description the episode ran with, as its TOML text: the joint, actuator, site and body names that
    # metrics and exports read go with the file, whatever descriptions a later machine has ('' in older files).
    robot_description: str = ""

    def to_metadata(self) -> dict[str, str]:
        out: dict[str, str] = {}
        for key, value in asdict(self).items():
            out[key] = json.dumps(value) if isinstance(value, dict) else str(value)
        return out

    @classmethod
    def from_metadata(cls, data: dict[str, str]) -> EpisodeHeader:
        return cls(
            episode_id=data["episode_id"],
            robot=data["robot"],
            task=data["task"],
            seed=int(data["seed"]),
            control_mode=data["control_mode"],
            operator_id=data["operator_id"],
            tick_hz=int(data["tick_hz"]),
            substeps=int(data["substeps"]),
            timestep=float(data["timestep"]),
            mujoco_version=data["mujoco_version"],
            model_sha256=data["model_sha256"],
            sim_options=json.loads(data.get("sim_options", "{}")),
            task_params=json.loads(data.get("task_params", "{}")),
            campaign_id=data.get("campaign_id", ""),
            layout_version=data.get("layout_version", LAYOUT_VERSION),
            robot_description=data.get("robot_description", ""),
        )


STATUS_INTERRUPTED = "interrupted"
INTERRUPTED_REASON = "no outcome record: the recording stopped before the episode ended"


@dataclass(frozen=True)
class EpisodeOutcome:
    """How an episode ended. status: 'succeeded', 'failed', 'ended' (stopped by the operator) or 'interrupted'
    (the recording stopped first: no outcome record in the file)."""

    status: str
    reason: str
    ticks: int
    duration_s: float
    success: bool
    grasped: bool

    @classmethod
    def interrupted(cls, ticks: int, duration_s: float, reason: str = INTERRUPTED_REASON) -> EpisodeOutcome:
        """The outcome of an episode whose recording stopped before it ended: a failed trial."""
        return cls(STATUS_INTERRUPTED, reason, ticks, duration_s, success=False, grasped=False)

    def to_metadata(self) -> dict[str, str]:
        return {k: str(v) for k, v in asdict(self).items()}

    @classmethod
    def from_metadata(cls, data: dict[str, str]) -> EpisodeOutcome:
        return cls(
            status=data["status"],
            reason=data["reason"],
            ticks=int(data["ticks"]),
            duration_s=float(data["duration_s"]),
            success=data["success"] == "True",
            grasped=data["grasped"] == "True",
        )
