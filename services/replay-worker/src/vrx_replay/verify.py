"""Replay QA of one registered trajectory: what the API stores as the trajectory's replay state.

Checks, in order (the first that fails decides, later ones are not run):
1. the file reads as a trajectory (a truncated file is readable: it is an interrupted recording, noted);
2. the carried model hashes to the header's ``model_sha256`` (the model a replay uses is the one recorded);
3. every recorded value is finite;
4. re-simulation from the first state with the recorded controls reproduces every state bit for bit
   (MuJoCo is deterministic on one build; a mismatch names the tick and the field).
The paper's metrics are computed from the file as well, for the API's listing.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vrx_sim.metrics import episode_metrics
from vrx_sim.recording import Trajectory, read_trajectory
from vrx_sim.recording.reader import TrajectoryError
from vrx_sim.replay import resimulate


@dataclass(frozen=True)
class VerifyReport:
    ok: bool
    problems: list[dict[str, Any]] = field(default_factory=list)  # the API's QaProblem: code, message, source, tick?
    ticks: int = 0
    truncated: bool = False
    metrics: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


_ARRAYS = ("time", "qpos", "qvel", "act", "ctrl", "mocap_pos", "mocap_quat")


def _first_non_finite(traj: Trajectory) -> tuple[str, int] | None:
    for name in _ARRAYS:
        values = getattr(traj, name)
        if values.size == 0:
            continue
        bad = ~np.isfinite(values.reshape(values.shape[0], -1)).all(axis=1)
        if bad.any():
            return name, int(traj.tick[int(np.argmax(bad))])
    return None


def verify_file(path: Path, *, resim: bool = True) -> VerifyReport:
    try:
        traj = read_trajectory(Path(path))
    except (TrajectoryError, OSError) as exc:
        return VerifyReport(False, [{"code": "readable", "source": "replay", "message": str(exc)}])
    return verify_trajectory(traj, resim=resim)


def verify_trajectory(traj: Trajectory, *, resim: bool = True) -> VerifyReport:
    ticks = len(traj)
    problems: list[dict[str, Any]] = []
    if not traj.model_mjb:
        problems.append(
            {
                "code": "model",
                "source": "replay",
                "message": "the file carries no model (truncated before its attachments)",
            }
        )
    elif not traj.model_intact:
        problems.append(
            {
                "code": "model",
                "source": "replay",
                "message": "the carried model does not hash to the header's model_sha256",
            }
        )
    bad = None if problems else _first_non_finite(traj)
    if bad is not None:
        problems.append({"code": "finite", "source": "replay", "message": f"non-finite {bad[0]}", "tick": bad[1]})
    if not problems and resim and ticks > 1:
        divergence = resimulate(traj)
        if divergence is not None:
            problems.append(
                {
                    "code": "resimulation",
                    "source": "replay",
                    "message": f"{divergence.field} differs by {divergence.max_abs_error:.3g}",
                    "tick": divergence.tick,
                }
            )
    metrics = None
    if not problems and ticks > 0:
        metrics = asdict(episode_metrics(traj))
        metrics = {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in metrics.items()}
    return VerifyReport(not problems, problems, ticks, traj.truncated, metrics)
