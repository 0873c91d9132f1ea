"""Validation of episodes against a DatasetSpec and against the first episode of the export, shared by the
robomimic HDF5 and ROS 2 bag exporters.

Every problem is collected and raised once in one ExportError, so a user fixes the replay configuration in one
go instead of one mismatch per run. An export is one dataset: all its episodes must carry the spec's robot,
rate, cameras and modalities, and the same layout (state, joints, bodies, image sizes) as the first episode, since
robomimic stacks demos with one observation shape and ROS tools expect one set of topics per dataset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from vrx_replay.episode import MODALITIES, EpisodeData
from vrx_replay.exporters.base import SPLITS, DatasetSpec, ExportError

FPS_TOLERANCE = 1e-6


@dataclass(frozen=True)
class EpisodeLayout:
    """The shape of an episode that every later episode of the same export must share."""

    state_names: tuple[str, ...]
    action_width: int
    joint_names: tuple[str, ...]
    body_names: tuple[str, ...]
    nq: int
    nv: int
    image_sizes: tuple[tuple[str, int, int], ...]  # (camera, width, height)

    @classmethod
    def of(cls, episode: EpisodeData) -> EpisodeLayout:
        return cls(
            state_names=episode.state_names,
            action_width=int(episode.action.shape[1]) if episode.action.ndim == 2 else -1,
            joint_names=episode.joint_names,
            body_names=episode.body_names,
            nq=int(episode.qpos.shape[1]) if episode.qpos.ndim == 2 else -1,
            nv=int(episode.qvel.shape[1]) if episode.qvel.ndim == 2 else -1,
            image_sizes=tuple(
                (name, cam.intrinsics.width, cam.intrinsics.height) for name, cam in sorted(episode.cameras.items())
            ),
        )


def episode_problems(spec: DatasetSpec, episode: EpisodeData, split: str) -> list[str]:
    """Everything about one episode that disagrees with the spec or with itself (array lengths, dtypes)."""
    problems: list[str] = []
    if split not in SPLITS:
        problems.append(f"split {split!r} is not one of {', '.join(SPLITS)}")
    if episode.robot != spec.robot:
        problems.append(f"robot is {episode.robot!r}, the dataset is for {spec.robot!r}")
    if not math.isclose(episode.fps, spec.fps, rel_tol=FPS_TOLERANCE):
        problems.append(f"fps is {episode.fps:g}, the dataset is at {spec.fps:g}; replay it at the dataset's rate")
    unknown = sorted(set(spec.modalities) - set(MODALITIES))
    if unknown:
        problems.append(f"the spec asks for unknown modalities {unknown}; known: {', '.join(MODALITIES)}")
    missing = [c for c in spec.cameras if c not in episode.cameras]
    extra = sorted(set(episode.cameras) - set(spec.cameras))
    if missing:
        problems.append(f"cameras {missing} are in the spec but not in the episode (it has {sorted(episode.cameras)})")
    if extra:
        problems.append(f"cameras {extra} are in the episode but not in the spec {list(spec.cameras)}")
    n = len(episode)
    if n == 0:
        problems.append("it has no frames")
    rows: dict[str, np.ndarray[Any, Any]] = {
        "source_ticks": episode.source_ticks,
        "state": episode.state,
        "action": episode.action,
        "qpos": episode.qpos,
        "qvel": episode.qvel,
        "phase": episode.phase,
        "reward": episode.reward,
        "ee_pose": episode.ee_pose,
        "body_pose": episode.body_pose,
        "joint_position": episode.joint_position,
        "joint_velocity": episode.joint_velocity,
    }
    problems += [f"{key} has {a.shape[0]} rows, timestamps {n}" for key, a in rows.items() if a.shape[0] != n]
    if episode.state.shape[1:] != (len(episode.state_names),):
        problems.append(f"state has shape {episode.state.shape}, state_names {len(episode.state_names)}")
    if episode.action.shape[1:] != episode.state.shape[1:]:
        problems.append(f"action has shape {episode.action.shape}, state {episode.state.shape}")
    if episode.ee_pose.shape[1:] != (7,):
        problems.append(f"ee_pose has shape {episode.ee_pose.shape}, expected (T, 7)")
    if episode.body_pose.shape[1:] != (len(episode.body_names), 7):
        problems.append(f"body_pose has shape {episode.body_pose.shape}, expected (T, {len(episode.body_names)}, 7)")
    for key in ("joint_position", "joint_velocity"):
        if rows[key].shape[1:] != (len(episode.joint_names),):
            problems.append(f"{key} has shape {rows[key].shape}, joint_names {len(episode.joint_names)}")
    for name in spec.cameras:
        cam = episode.cameras.get(name)
        if cam is None:
            continue
        size = (cam.intrinsics.height, cam.intrinsics.width)
        for modality, array, tail, dtype in (
            ("rgb", cam.rgb, (3,), "uint8"),
            ("depth", cam.depth, (), "float32"),
            ("segmentation", cam.segmentation, (), "int32"),
        ):
            if modality not in spec.modalities:
                continue
            if array is None:
                problems.append(f"camera {name!r} has no {modality} (the spec asks for it)")
            elif array.shape != (n, *size, *tail) or array.dtype != dtype:
                problems.append(
                    f"camera {name!r} {modality} is {array.dtype}{array.shape}, expected {dtype}{(n, *size, *tail)}"
                )
        if cam.position.shape != (n, 3) or cam.quaternion.shape != (n, 4):
            problems.append(f"camera {name!r} pose is {cam.position.shape} + {cam.quaternion.shape}, expected (T, 3+4)")
    return problems


def layout_problems(reference: EpisodeLayout, layout: EpisodeLayout) -> list[str]:
    """How an episode's layout differs from the first episode of the export."""
    problems = []
    for key in ("state_names", "action_width", "joint_names", "body_names", "nq", "nv", "image_sizes"):
        want, got = getattr(reference, key), getattr(layout, key)
        if want != got:
            problems.append(f"{key} is {got}, the export's first episode has {want}")
    return problems


def check_episode(
    spec: DatasetSpec, episode: EpisodeData, split: str, reference: EpisodeLayout | None
) -> EpisodeLayout:
    """Raise one ExportError listing every problem of the episode; return its layout (the reference for the
    next episodes when this is the first)."""
    problems = episode_problems(spec, episode, split)
    layout = EpisodeLayout.of(episode)
    if reference is not None and not problems:
        problems = layout_problems(reference, layout)
    if problems:
        raise ExportError(
            f"episode {episode.episode_id!r} cannot be exported to dataset {spec.name!r}: " + "; ".join(problems)
        )
    return layout


def path_component(value: str, what: str) -> str:
    """``value`` as one file or folder name, refused if it could escape the staging folder or is empty."""
    if not value or value in {".", ".."} or "/" in value or "\\" in value or "\0" in value:
        raise ExportError(f"{what} {value!r} cannot be used as a file name; use letters, digits, '-', '_' or '.'")
    return value


def dataset_stem(spec: DatasetSpec) -> str:
    """The file name a dataset's files take: its name, or the last part of a repository id ("org/stack")."""
    return path_component(spec.name.strip("/").rsplit("/", 1)[-1], "dataset name")
