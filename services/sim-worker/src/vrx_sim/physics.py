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


_FATAL_MASK = np.zeros(int(mujoco.mjtWarning.mjNWARNING), dtype=np.int32)
_FATAL_MASK[_FATAL] = 1
_count_nonzero = np.count_nonzero


def warning_counts(data: mujoco.MjData) -> np.ndarray:
    return np.asarray(data.warning.number)[_FATAL]


def clear_warnings(data: mujoco.MjData) -> None:
    for i in _FATAL:
        data.warning[int(i)].number = 0


class CheckedStepper:
    """Steps one MjData and turns its fatal warnings into PhysicsError; the check, a view kept of the data's
    warning counters, costs about a microsecond a tick (a session steps every 10 ms)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.model, self.data = model, data
        self._warnings = np.asarray(data.warning.number)  # views: MuJoCo updates them in place
        self._no_warning = bytes(self._warnings.nbytes)

    def step(self, substeps: int, tick: int) -> None:
        """Advance one control tick; raise PhysicsError if any fatal warning fired during it."""
        model, data = self.model, self.data
        mujoco.mj_step(model, data, substeps)
        # MuJoCo checks qpos and qvel at the start of a step: what the last substep's integration left (a NaN,
        # an infinity, a value beyond mjMAXVAL) is checked here, by the same checks, into the same warnings.
        # Their C costs far less than a numpy reduction right after a step (its code is out of the cache then).
        mujoco.mj_checkPos(model, data)
        mujoco.mj_checkVel(model, data)
        if self._warnings.tobytes() != self._no_warning and _count_nonzero(self._warnings * _FATAL_MASK):
            counts = warning_counts(data)  # the rare path: name every warning that fired
            fired = [FATAL_WARNINGS[int(w)] for w, c in zip(_FATAL, counts, strict=True) if c]
            clear_warnings(data)
            raise PhysicsError("; ".join(fired), tick=tick, time=float(data.time))


def step_checked(model: mujoco.MjModel, data: mujoco.MjData, substeps: int, tick: int) -> None:
    """Advance one control tick; raise PhysicsError if any fatal warning fired during it (`CheckedStepper`, for
    a data stepped once or now and then)."""
    CheckedStepper(model, data).step(substeps, tick)
