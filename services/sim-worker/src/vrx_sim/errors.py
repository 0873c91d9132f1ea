"""Typed errors of the sim-worker, under one root, each with a message that says what to do."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar


class VrxSimError(Exception):
    """Root of every error the simulation core raises on purpose."""


class RobotDescriptionError(VrxSimError):
    """A robot description file is missing, malformed or names something the model does not have."""


class PhysicsError(VrxSimError):
    """MuJoCo raised a warning (NaN, instability, contact or constraint overflow): the episode cannot continue."""

    def __init__(self, reason: str, tick: int, time: float) -> None:
        super().__init__(f"physics failure at tick {tick} (t={time:.3f} s): {reason}")
        self.reason = reason
        self.tick = tick
        self.time = time


class InputRejected(VrxSimError):
    """An operator input was refused (stale sequence number, non-finite or out-of-range value)."""

    def __init__(self, reason: str, seq: int) -> None:
        super().__init__(f"input seq={seq} rejected: {reason}")
        self.reason = reason
        self.seq = seq


class ConfigurationError(VrxSimError):
    """A task, control mapping or session was configured with values it cannot use."""


_T = TypeVar("_T")


def attempt(fn: Callable[..., _T], *args: Any) -> _T | Exception:
    """fn(*args), or the exception it raised, as a value: where one session's failure must not stop the
    others' (a worker ticks many sessions phase by phase)."""
    try:
        return fn(*args)
    except Exception as exc:
        return exc
