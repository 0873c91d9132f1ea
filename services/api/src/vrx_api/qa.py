"""Automatic QA of a trajectory from its registered record alone (the file's checks come later, by PATCH).

Each problem is a dict ``{"code", "message", "source"}``; a trajectory passes when it has none.
"""

from __future__ import annotations

import math
from typing import Any, Final

NOMINAL_TICK_S: Final = 0.01  # the sim-worker's 100 Hz tick
TICK_TOLERANCE_S: Final = 0.05  # plus 2 % of the duration: rounding and the final partial tick


def record_problems(record: dict[str, Any]) -> list[dict[str, Any]]:
    """Problems visible in a TrajectoryRecord: non-finite values, a success label that contradicts the status,
    a truncated recording (a gap: chunks lost at the end), ticks that do not match the duration, physics errors."""
    problems: list[dict[str, Any]] = []

    def add(code: str, message: str) -> None:
        problems.append({"code": code, "message": message, "source": "record"})

    duration = float(record["duration_s"])
    if not math.isfinite(duration):
        add("non_finite", f"duration_s is {duration}: stored as 0")
    elif duration < 0:
        add("negative_duration", f"duration_s is {duration}")
    status, success = record["status"], bool(record["success"])
    if (status == "succeeded") != success:
        add("success_label", f"status {status!r} contradicts success={success}")
    if record["truncated"]:
        add("recording_gap", "the file ended without its footer: the last chunk (<= 0.5 s) is missing")
    if math.isfinite(duration):
        expected = int(record["ticks"]) * NOMINAL_TICK_S
        if abs(expected - duration) > TICK_TOLERANCE_S + 0.02 * duration:
            add("ticks_duration", f"{record['ticks']} ticks are {expected:.2f} s at 100 Hz, duration_s is {duration}")
    if str(record.get("reason", "")).startswith("physics"):
        add("physics_error", str(record["reason"]))
    return problems


def verdict(problems: list[dict[str, Any]]) -> str:
    return "failed" if problems else "passed"
