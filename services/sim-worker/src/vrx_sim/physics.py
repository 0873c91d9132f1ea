"""Stepping with MuJoCo's warnings turned into exceptions, so a silent auto-reset never reaches a recording."""

from __future__ import annotations

import mujoco
import numpy as np

from vrx_sim.errors import PhysicsError

# Warnings that mean the state can no longer be trusted (MuJoCo resets the data itself on BADQACC).
FATAL_WARNINGS: dict[int, str] = {
    int(mujoco.mjtWarning.mjWARN_BADQACC): "bad qacc (NaN/Inf or unstable), MuJoCo would auto-reset",
    int(mujoco.mjtWarning.mjWARN_BADQVEL): "bad qvel (NaN/Inf or huge)",
    int(mujoco.mjtWarning.mjWARN_BADQPOS): "bad qpos (NaN/Inf or huge)",
    int(mujoco.mjtWarning.mjWARN_BADCTRL): "bad ctrl (NaN/Inf)",
    int(mujoco.mjtWarning.mjWARN_CONTACTFULL): "contact buffer full",
    int(mujoco.mjtWarning.mjWARN_CNSTRFULL): "constraint buffer full",
    int(mujoco.mjtWarning.mjWARN_INERTIA): "non-physical inertia",
}
_FATAL = np.array(sorted(FATAL_WARNINGS))


def warning_counts(data: mujoco.MjData) -> np.ndarray:
    return np.asarray(data.warning.number)[_FATAL]


def clear_warnings(data: mujoco.MjData) -> None:
    for i in _FATAL:
        data.warning[int(i)].number = 0


def step_checked(model: mujoco.MjModel, data: mujoco.MjData, substeps: int, tick: int) -> None:
    """Advance one control tick; raise PhysicsError if any fatal warning fired during it."""
    mujoco.mj_step(model, data, substeps)
    counts = warning_counts(data)
    if counts.any():  # rare path: name every warning that fired
        fired = [FATAL_WARNINGS[int(w)] for w, c in zip(_FATAL, counts, strict=True) if c]
        clear_warnings(data)
        raise PhysicsError("; ".join(fired), tick=tick, time=float(data.time))
    if not np.isfinite(data.qpos).all():
        raise PhysicsError("non-finite qpos", tick=tick, time=float(data.time))
