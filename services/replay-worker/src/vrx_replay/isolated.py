"""Replay in a child process, for processes that must never load the renderer.

Why: TensorFlow (the RLDS exporter) and Mesa's llvmpipe (CPU rendering through EGL or OSMesa) each bring their
own LLVM, and the two in one process crash it (a segmentation fault on the first render or at the import,
whichever comes second). A process that exports RLDS therefore renders in a child started with ``spawn`` (a
fork would inherit whatever the parent loaded), reused for every episode, and receives the episodes by pickle.
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from types import TracebackType

from vrx_replay.episode import EpisodeData
from vrx_replay.pipeline import ReplayConfig, replay_episode


class IsolatedReplayer:
    """replay_episode in one long-lived spawned child; use as a context manager (the child ends on exit)."""

    def __init__(self) -> None:
        self._pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))

    def replay(self, path: Path, config: ReplayConfig) -> EpisodeData:
        """The child's replay_episode; its errors (ReplayError, ReplayDivergenceError...) are raised here."""
        return self._pool.submit(replay_episode, Path(path), config).result()

    def close(self) -> None:
        self._pool.shutdown(wait=True)

    def __enter__(self) -> IsolatedReplayer:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
