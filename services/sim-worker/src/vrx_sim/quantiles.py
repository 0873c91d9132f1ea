"""The one percentile the benchmarks report: numpy's linear interpolation between the closest ranks, NaN for no
values (JSON then carries null), so that every p50 and p99 of one JSON line is computed the same way."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def percentile(values: Sequence[float] | np.ndarray, q: float) -> float:
    """The q-th percentile (0-100) of values; NaN where there are none."""
    return float(np.percentile(values, q)) if len(values) else math.nan
