"""Deterministic train/validation splits: a trajectory's split depends only on (seed, trajectory id), so a
dataset rebuilt with the same seed puts every trajectory on the same side, whatever else it holds."""

from __future__ import annotations

import hashlib


def split_of(seed: int, trajectory_id: str, validation_fraction: float) -> str:
    digest = hashlib.sha256(f"{seed}:{trajectory_id}".encode()).digest()
    position = int.from_bytes(digest[:8], "big") / 2**64
    return "validation" if position < validation_fraction else "train"
