"""``python -m vrx_replay``: a replay worker consuming the replay queue (VRX_REPLAY_* settings).

Extra arguments go to ``celery worker`` (e.g. ``--concurrency 2``). Logs are JSON lines on stderr.
"""

from __future__ import annotations

import sys

from vrx_replay.queue import app
from vrx_schemas.tasks import REPLAY_QUEUE
from vrx_sim.worker.logs import configure


def main(argv: list[str] | None = None) -> None:
    configure()
    extra = list(sys.argv[1:] if argv is None else argv)
    defaults = ["--queues", REPLAY_QUEUE, "--concurrency", "1", "--loglevel", "INFO", "--without-gossip"]
    app.worker_main(["worker", *defaults, "--without-mingle", *extra])


if __name__ == "__main__":
    main()
