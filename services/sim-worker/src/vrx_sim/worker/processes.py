"""Ending child processes: SIGTERM to each first (they shut down together), then a wait for each, SIGKILL for one
that outlives its timeout."""

from __future__ import annotations

import subprocess
from collections.abc import Iterable
from typing import Any


def terminate_all(procs: Iterable[subprocess.Popen[Any]], timeout_s: float) -> None:
    """SIGTERM every process still running, then wait up to timeout_s for each; kill one that is still there."""
    procs = list(procs)
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
    for proc in procs:
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
