"""The tick budget: how many sessions a worker takes, from what a session's tick costs on this machine now.

A fixed capacity holds only on the machine it was measured on. On a host half as fast, or one whose cores other
work shares, the sessions that fit are fewer: past them every tick runs long, the loop falls behind and stays
behind (the ticks are caught up, never skipped), and every operator of the worker gets late states, not only the
newest. Measured on a 2-core host about 1.6x slower than the one the capacity was set on: 40 operators over two
workers gave 82 % late ticks at a 76 Hz tick rate, 30 operators 1.4 %.

So a worker refuses a new session once one more, at the measured wall time of a session's tick, would make its
ticks take more than VRX_WORKER_TICK_BUDGET_PCT of each period. The sessions it hosts carry on. The cost is the
median over the last second of each tick's wall time divided by the sessions it simulated: wall time, not CPU
time, so that the time its thread waited for a core another worker's ticks held counts too (two workers sharing
cores each see the other's load in their own cost). Until a session has ticked there is no measurement, and
only the configured capacity holds.
"""

from __future__ import annotations

import statistics
from collections import deque

COST_WINDOW_TICKS = 100  # one second of ticks at 100 Hz


class SessionTickCost:
    """The wall time of one session's tick, the median over the last `window` working ticks. The tick thread adds;
    any thread reads (a deque's append and its copy each hold the GIL throughout)."""

    def __init__(self, window: int = COST_WINDOW_TICKS) -> None:
        if window < 1:
            raise ValueError(f"a cost window needs at least one tick, not {window}")
        self._per_session_ns: deque[float] = deque(maxlen=window)

    def add(self, tick_ns: int, sessions: int) -> None:
        """One tick that took tick_ns of wall time and simulated `sessions` sessions (0: an idle tick, not counted)."""
        if sessions > 0:
            self._per_session_ns.append(tick_ns / sessions)

    def median_ns(self) -> float | None:
        """The median over the window; None before any working tick."""
        costs = tuple(self._per_session_ns)
        return statistics.median(costs) if costs else None


def budget_capacity(configured: int, hosted: int, session_ns: float | None, period_ns: int, budget_pct: float) -> int:
    """The sessions a worker accepts at most now: its configured capacity, or fewer where `budget_pct` of a period
    holds fewer session ticks of `session_ns` each; never fewer than it hosts (those stay), and never none (a
    worker whose one session overruns the budget still serves one operator, late, rather than none). With no
    measurement (session_ns None), the configured capacity."""
    if session_ns is None or session_ns <= 0:
        return configured
    fits = max(1, int(budget_pct / 100.0 * period_ns // session_ns))
    return max(min(configured, fits), min(hosted, configured))


def refusal(hosted: int, session_ns: float, period_ns: int, budget_pct: float) -> str:
    """Why a worker at its tick budget refuses a session, with the figures and the setting that decide it."""
    return (
        f"worker full: its tick budget holds {hosted} sessions here ({session_ns / 1e3:.0f} us a session's tick, "
        f"{hosted * session_ns / period_ns * 100:.0f} % of each {period_ns / 1e6:g} ms tick; one more would pass "
        f"VRX_WORKER_TICK_BUDGET_PCT={budget_pct:g})"
    )
