"""The tick budget: the measured cost of a session's tick, and the capacity it leaves."""

from __future__ import annotations

import pytest

from vrx_sim.worker.budget import SessionTickCost, budget_capacity, refusal

PERIOD_NS = 10_000_000  # 100 Hz


def test_the_cost_is_the_median_per_session_over_the_window_and_idle_ticks_do_not_count() -> None:
    cost = SessionTickCost(window=5)
    assert cost.median_ns() is None
    cost.add(9_000_000, 0)  # idle: nothing simulated
    assert cost.median_ns() is None
    for tick_ns in (2_000_000, 2_200_000, 40_000_000, 2_400_000):  # 10 sessions; one tick held up 40 ms
        cost.add(tick_ns, 10)
    assert cost.median_ns() == pytest.approx((220_000 + 240_000) / 2)  # the stall moves the median by one place
    for _ in range(5):  # the window forgets the older ticks
        cost.add(3_000_000, 10)
    assert cost.median_ns() == pytest.approx(300_000)


def test_a_cost_window_needs_a_tick() -> None:
    with pytest.raises(ValueError, match="at least one tick"):
        SessionTickCost(window=0)


def test_the_budget_holds_the_sessions_whose_ticks_fit_in_its_share_of_the_period() -> None:
    # 90 % of 10 ms at 300 us a session's tick: 30 sessions
    assert budget_capacity(40, 0, 300_000, PERIOD_NS, 90.0) == 30
    # a faster host: the configured capacity binds
    assert budget_capacity(20, 5, 150_000, PERIOD_NS, 90.0) == 20
    # slower than it hosts: never below the sessions it has (they stay), so it is full
    assert budget_capacity(40, 25, 450_000, PERIOD_NS, 90.0) == 25
    # a session costlier than the whole budget: one all the same, not none (the worker stays of use)
    assert budget_capacity(8, 0, 20_000_000, PERIOD_NS, 90.0) == 1
    # nothing measured yet: the configured capacity
    assert budget_capacity(12, 3, None, PERIOD_NS, 90.0) == 12


def test_a_refusal_names_the_cost_the_share_and_the_setting() -> None:
    text = refusal(20, 450_000, PERIOD_NS, 90.0)
    assert text.startswith("worker full")
    assert "450 us" in text and "90 % of each 10 ms tick" in text and "VRX_WORKER_TICK_BUDGET_PCT=90" in text
