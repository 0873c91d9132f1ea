"""The root of the replay worker's errors: each message says what is wrong and, where it can, what to do."""

from __future__ import annotations


class ReplayError(RuntimeError):
    """A replay, export or publication cannot be done as asked."""
