import math

import numpy as np
import pytest

from vrx_sim.quantiles import percentile


def test_percentile_interpolates_between_ranks() -> None:
    assert percentile([1.0, 2.0], 50) == pytest.approx(1.5)
    assert percentile([4.0, 1.0, 3.0, 2.0], 99) == pytest.approx(3.97)  # unsorted input, linear between 3 and 4
    values = np.random.default_rng(0).exponential(size=1001)
    assert percentile(values, 99) == pytest.approx(float(np.sort(values)[990]))  # exact rank 990 of 1001


def test_percentile_of_nothing_is_nan() -> None:
    assert math.isnan(percentile([], 50))
    assert math.isnan(percentile(np.array([]), 99))
