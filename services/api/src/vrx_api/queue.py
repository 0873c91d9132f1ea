"""The outbox dispatcher: sends the Celery tasks that routes wrote into the ``outbox`` table.

A route writes its task in the same transaction as the change that calls for it, so a task exists exactly when
the change does. This thread sends due rows in id order (``send_task`` by name on ``tasks.REPLAY_QUEUE``) and
marks them sent; a failed send (broker down) leaves the row pending with an exponential back-off (0.5 s doubling
to 60 s, jittered), so nothing is lost and the broker is not hammered. On PostgreSQL rows are claimed with
``FOR UPDATE SKIP LOCKED``, so several API processes never send the same row twice at once. Delivery is at
least once (a crash between the send and the commit resends): the tasks are idempotent.
"""

from __future__ import annotations

import logging
import random
import threading
from collections.abc import Callable
from datetime import timedelta
from typing import Any

import sqlalchemy as sa
from celery import Celery
from sqlalchemy.orm import Session, sessionmaker

from vrx_schemas.db import utcnow
from vrx_schemas.db.models import OutboxTask
from vrx_schemas.tasks import PAYLOAD_KWARG, REPLAY_QUEUE

log = logging.getLogger("vrx_api.queue")

Sender = Callable[[str, dict[str, Any]], None]
BACKOFF_FIRST_S = 0.5
BACKOFF_MAX_S = 60.0


def backoff_s(attempts: int) -> float:
    """Delay before retry number `attempts` (1-based), jittered by up to 25 %."""
    base = min(BACKOFF_MAX_S, BACKOFF_FIRST_S * 2 ** max(0, attempts - 1))
    return base * (1 + 0.25 * random.random())


def celery_app(broker_url: str) -> Celery:
    """A producer-only Celery app for `broker_url` that fails fast when the broker is down (the outbox retries)."""
    app = Celery("vrx-api", broker=broker_url, set_as_current=False)
    app.conf.update(
        task_serializer="json",
        accept_content=["json"],
        broker_connection_retry=False,
        broker_connection_retry_on_startup=False,
        broker_connection_timeout=3,
    )
    if broker_url.startswith(("redis://", "rediss://")):  # other transports take other options (sqla: engine args)
        app.conf.broker_transport_options = {"socket_connect_timeout": 3, "socket_timeout": 5, "max_retries": 0}
    return app


def celery_sender(app: Celery) -> Sender:
    def send(name: str, payload: dict[str, Any]) -> None:
        app.send_task(name, kwargs={PAYLOAD_KWARG: payload}, queue=REPLAY_QUEUE, retry=False)

    return send


class OutboxDispatcher:
    def __init__(
        self,
        sessions: sessionmaker[Session],
        send: Sender,
        *,
        wakeup: threading.Event | None = None,
        interval_s: float = 1.0,
        batch: int = 100,
        coalesce_s: float = 0.05,
        on_sent: Callable[[], None] | None = None,
        on_failure: Callable[[], None] | None = None,
    ) -> None:
        self.sessions = sessions
        self.send = send
        self.wakeup = wakeup or threading.Event()
        self.interval_s = interval_s
        self.batch = batch
        self.coalesce_s = coalesce_s
        self.on_sent = on_sent or (lambda: None)
        self.on_failure = on_failure or (lambda: None)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def run_once(self) -> int:
        """Sends the due rows (one batch); the number sent. Stops at the first failure: the broker is down."""
        sent = 0
        with self.sessions() as session, session.begin():
            rows = session.scalars(
                sa.select(OutboxTask)
                .where(OutboxTask.sent_at.is_(None), OutboxTask.next_attempt_at <= utcnow())
                .order_by(OutboxTask.id)
                .limit(self.batch)
                .with_for_update(skip_locked=True)
            ).all()
            for row in rows:
                try:
                    self.send(row.task_name, row.payload)
                except Exception as exc:  # any broker or transport error: retry later
                    row.attempts += 1
                    row.last_error = f"{type(exc).__name__}: {exc}"[:2000]
                    row.next_attempt_at = utcnow() + timedelta(seconds=backoff_s(row.attempts))
                    self.on_failure()
                    log.warning(
                        "outbox send failed", extra={"outbox_id": row.id, "task": row.task_name,
                                                     "attempts": row.attempts, "error": row.last_error},
                    )  # fmt: skip
                    # Push the rest back too: one failure says the broker is down for all of them.
                    for rest in rows[rows.index(row) + 1 :]:
                        rest.next_attempt_at = row.next_attempt_at
                    break
                row.sent_at = utcnow()
                row.attempts += 1
                sent += 1
                self.on_sent()
        return sent

    def pending(self) -> int:
        with self.sessions() as session:
            return int(session.scalar(sa.select(sa.func.count()).where(OutboxTask.sent_at.is_(None))) or 0)

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                sent = self.run_once()
            except Exception:  # a database hiccup must not kill the dispatcher
                log.exception("outbox dispatch failed")
                sent = 0
            if sent >= self.batch:
                continue  # more are due
            if self.wakeup.wait(self.interval_s):
                self._stop.wait(self.coalesce_s)  # let a burst of writes land: one batch, not one per row
            self.wakeup.clear()

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="vrx-outbox", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self.wakeup.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
