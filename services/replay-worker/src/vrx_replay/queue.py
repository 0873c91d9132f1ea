"""The replay workers' Celery application: how tasks are delivered, acknowledged and redelivered.

Start a worker with ``celery -A vrx_replay.queue worker -Q vrx.replay`` (or ``python -m vrx_replay``), after
setting VRX_REPLAY_BROKER_URL (Redis in production; the default is the embedded SQLite queue of the data dir).

Delivery guarantees:
- ``acks_late``: a task is acknowledged after it returns, not when it is received. ``reject_on_worker_lost``: a
  task whose pool process died (SIGKILL, out of memory) is put back on the queue instead of being acknowledged
  as failed.
- A worker process killed outright never acknowledges: Redis delivers its unacknowledged task again after the
  visibility timeout (VRX_REPLAY_VISIBILITY_TIMEOUT_S, which must exceed the longest export).
- One task at a time per process (``prefetch_multiplier`` 1): an export is long and memory-heavy, and a
  prefetched task would wait behind it (or die with it) instead of going to an idle worker.
Tasks are idempotent (deterministic output keys, manifest published last), so a redelivery is harmless.
The embedded SQLite transport keeps unacknowledged tasks in the worker's memory: a SIGKILL there loses the
delivery (the API's export stays 'running' and can be asked again); use Redis where that matters.
"""

from __future__ import annotations

from celery import Celery

from vrx_replay.settings import ReplaySettings
from vrx_schemas.tasks import EXPORT_DATASET, REPLAY_QUEUE, VERIFY_TRAJECTORY


def make_app(settings: ReplaySettings | None = None) -> Celery:
    settings = settings or ReplaySettings()
    broker = settings.resolved_broker_url()
    if broker.startswith("sqla+sqlite:///"):
        settings.data_dir.mkdir(parents=True, exist_ok=True)
    app = Celery("vrx_replay", broker=broker, include=["vrx_replay.tasks"])
    app.conf.update(
        task_serializer="json",
        accept_content=["json"],
        result_backend=None,
        task_ignore_result=True,
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        worker_prefetch_multiplier=1,
        task_default_queue=REPLAY_QUEUE,
        task_routes={VERIFY_TRAJECTORY: {"queue": REPLAY_QUEUE}, EXPORT_DATASET: {"queue": REPLAY_QUEUE}},
        # Only Redis knows a visibility timeout; the SQLAlchemy transport hands its options to create_engine.
        broker_transport_options=(
            {"visibility_timeout": settings.visibility_timeout_s} if broker.startswith(("redis", "rediss")) else {}
        ),
        broker_connection_retry_on_startup=True,
        worker_hijack_root_logger=False,
        worker_redirect_stdouts=False,  # logs are JSON lines on stderr (vrx_sim.worker.logs), not print redirects
        worker_send_task_events=False,
    )
    return app


app = make_app()
