"""Smoothing of tracked poses: the One Euro filter (Casiez et al., CHI 2012).

Tracked hands shake (physiological tremor at 8-12 Hz) and trackers add noise; passed on raw, both become
joint accelerations of the robot. A fixed low-pass would trade that for lag on every reach. The One Euro filter
raises its cut-off with speed: at rest it removes jitter, in a fast reach it adds almost no lag.
"""

from __future__ import annotations

import numpy as np

from vrx_sim.control import kernels


class OneEuroFilter:
    """One Euro filter of a small vector (a position, a quaternion): `kernels.one_euro` on the filter's state."""

    def __init__(
        self,
        min_cutoff_hz: float = kernels.POSITION_FILTER[0],
        beta: float = kernels.POSITION_FILTER[1],
        d_cutoff_hz: float = kernels.POSITION_FILTER[2],
    ) -> None:  # the defaults are the mappings' filter of tracked positions
        if min_cutoff_hz <= 0 or beta < 0 or d_cutoff_hz <= 0:
            raise ValueError("One Euro filter needs min_cutoff_hz > 0, beta >= 0 and d_cutoff_hz > 0")
        self.min_cutoff_hz = min_cutoff_hz
        self.beta = beta  # Hz of extra cut-off per m/s of speed
        self.d_cutoff_hz = d_cutoff_hz
        self.reset()

    def reset(self) -> None:
        self._state = np.zeros(0)  # sized at the first sample

    def __call__(self, x: np.ndarray, t: float) -> np.ndarray:
        """The filtered value of sample x taken at time t (seconds)."""
        x = np.ascontiguousarray(x, dtype=float)
        if self._state.shape[0] != 2 + 2 * x.shape[0]:
            self._state = np.zeros(2 + 2 * x.shape[0])
        out = np.empty_like(x)
        kernels.one_euro(self._state, x, t, self.min_cutoff_hz, self.beta, self.d_cutoff_hz, out)
        return out


class QuaternionFilter:
    """One Euro filter on unit quaternions (w, x, y, z): filtered componentwise on the hemisphere of the last
    output (q and -q are one rotation), then renormalised (`kernels.quaternion_filter`). Speed is the
    quaternion's rate, about half the angular speed in rad/s."""

    def __init__(
        self, min_cutoff_hz: float = kernels.ORIENTATION_FILTER[0], beta: float = kernels.ORIENTATION_FILTER[1]
    ) -> None:  # the defaults are the mappings' filter of tracked orientations
        if min_cutoff_hz <= 0 or beta < 0:
            raise ValueError("quaternion filter needs min_cutoff_hz > 0 and beta >= 0")
        self.min_cutoff_hz, self.beta = min_cutoff_hz, beta
        self.reset()

    def reset(self) -> None:
        self._state = np.zeros(kernels.QUAT_STATE)

    def __call__(self, q: np.ndarray, t: float) -> np.ndarray:
        out, q = np.empty(4), np.ascontiguousarray(q, dtype=float)
        kernels.quaternion_filter(self._state, q, t, self.min_cutoff_hz, self.beta, out)
        return out
