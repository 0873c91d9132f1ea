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
    """One Euro filter of a small vector (a position, a quaternion).

    Computed on Python floats: on 3 or 4 values each numpy operation costs about a microsecond, ten times the
    arithmetic, and the filter runs for every input frame of every session.
    """

    def __init__(self, min_cutoff_hz: float = 2.0, beta: float = 10.0, d_cutoff_hz: float = 1.0) -> None:
        if min_cutoff_hz <= 0 or beta < 0 or d_cutoff_hz <= 0:
            raise ValueError("One Euro filter needs min_cutoff_hz > 0, beta >= 0 and d_cutoff_hz > 0")
        self.min_cutoff_hz = min_cutoff_hz
        self.beta = beta  # Hz of extra cut-off per m/s of speed
        self.d_cutoff_hz = d_cutoff_hz
        self.reset()

    def reset(self) -> None:
        self._x: list[float] | None = None
        self._dx: list[float] = []
        self._t = 0.0

    def __call__(self, x: np.ndarray, t: float) -> np.ndarray:
        """The filtered value of sample x taken at time t (seconds)."""
        return np.array(self.filter_values(x.tolist(), t))

    def filter_values(self, x: list[float], t: float) -> list[float]:
        """__call__ on a list of floats."""
        prev = self._x
        if prev is None:
            self._x, self._dx, self._t = list(x), [0.0] * len(x), t
            return list(x)
        dt = min(max(t - self._t, 1e-3), 0.1)  # out-of-order or stalled clocks must not break the filter
        self._t = t
        a_d = _alpha(dt, self.d_cutoff_hz)
        b_d = 1.0 - a_d
        dx = [a_d * (xi - pi) / dt + b_d * di for xi, pi, di in zip(x, prev, self._dx, strict=True)]
        speed_sq = 0.0
        for d in dx:
            speed_sq += d * d
        a = _alpha(dt, self.min_cutoff_hz + self.beta * math.sqrt(speed_sq))
        b = 1.0 - a
        out = [a * xi + b * pi for xi, pi in zip(x, prev, strict=True)]
        self._x, self._dx = out, dx
        return out[:]


class QuaternionFilter:
    """One Euro filter on unit quaternions (w, x, y, z): filtered componentwise on the hemisphere of the last
    output (q and -q are one rotation), then renormalised. Speed is the quaternion's rate, about half the
    angular speed in rad/s."""

    def __init__(self, min_cutoff_hz: float = 2.0, beta: float = 2.0) -> None:
        self._filter = OneEuroFilter(min_cutoff_hz, beta)
        self._last: list[float] | None = None

    def reset(self) -> None:
        self._filter.reset()
        self._last = None

    def __call__(self, q: np.ndarray, t: float) -> np.ndarray:
        return np.array(self.filter_values(q.tolist(), t))

    def filter_values(self, q: list[float], t: float) -> list[float]:
        """__call__ on a list of floats (w, x, y, z)."""
        w, x, y, z = q
        last = self._last
        if last is not None and w * last[0] + x * last[1] + y * last[2] + z * last[3] < 0.0:
            w, x, y, z = -w, -x, -y, -z
        w, x, y, z = self._filter.filter_values([w, x, y, z], t)
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        self._last = [w / norm, x / norm, y / norm, z / norm]
        return self._last[:]
