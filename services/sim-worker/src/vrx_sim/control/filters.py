"""Smoothing of tracked poses: the One Euro filter (Casiez et al., CHI 2012).

Tracked hands shake (physiological tremor at 8-12 Hz) and trackers add noise; passed on raw, both become
joint accelerations of the robot. A fixed low-pass would trade that for lag on every reach. The One Euro filter
raises its cut-off with speed: at rest it removes jitter, in a fast reach it adds almost no lag.
"""

from __future__ import annotations

import math

import numpy as np


def _alpha(dt: float, cutoff_hz: float) -> float:
    return 1.0 / (1.0 + 1.0 / (2.0 * math.pi * cutoff_hz * dt))


class OneEuroFilter:
    def __init__(self, min_cutoff_hz: float = 2.0, beta: float = 10.0, d_cutoff_hz: float = 1.0) -> None:
        if min_cutoff_hz <= 0 or beta < 0 or d_cutoff_hz <= 0:
            raise ValueError("One Euro filter needs min_cutoff_hz > 0, beta >= 0 and d_cutoff_hz > 0")
        self.min_cutoff_hz = min_cutoff_hz
        self.beta = beta  # Hz of extra cut-off per m/s of speed
        self.d_cutoff_hz = d_cutoff_hz
        self.reset()

    def reset(self) -> None:
        self._x: np.ndarray | None = None
        self._dx: np.ndarray | None = None
        self._t = 0.0

    def __call__(self, x: np.ndarray, t: float) -> np.ndarray:
        """The filtered value of sample x taken at time t (seconds)."""
        if self._x is None or self._dx is None:
            self._x, self._dx, self._t = x.copy(), np.zeros_like(x), t
            return self._x
        dt = min(max(t - self._t, 1e-3), 0.1)  # out-of-order or stalled clocks must not break the filter
        self._t = t
        a_d = _alpha(dt, self.d_cutoff_hz)
        self._dx = a_d * (x - self._x) / dt + (1.0 - a_d) * self._dx
        cutoff = self.min_cutoff_hz + self.beta * math.sqrt(float(self._dx @ self._dx))
        a = _alpha(dt, cutoff)
        self._x = a * x + (1.0 - a) * self._x
        return self._x


class QuaternionFilter:
    """One Euro filter on unit quaternions (w, x, y, z): filtered componentwise on the hemisphere of the last
    output (q and -q are one rotation), then renormalised. Speed is the quaternion's rate, about half the
    angular speed in rad/s."""

    def __init__(self, min_cutoff_hz: float = 2.0, beta: float = 2.0) -> None:
        self._filter = OneEuroFilter(min_cutoff_hz, beta)
        self._last: np.ndarray | None = None

    def reset(self) -> None:
        self._filter.reset()
        self._last = None

    def __call__(self, q: np.ndarray, t: float) -> np.ndarray:
        if self._last is not None and float(q @ self._last) < 0.0:
            q = -q
        out = self._filter(q, t)
        self._last = out / math.sqrt(float(out @ out))
        return self._last
