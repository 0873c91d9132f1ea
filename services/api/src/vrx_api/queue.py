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
        with self.sessions() as session, session.begin():
            rows = session.execute(
                sa.select(OutboxTask.id, OutboxTask.task_name, OutboxTask.payload, OutboxTask.attempts)
                .where(OutboxTask.sent_at.is_(None), OutboxTask.next_attempt_at <= utcnow())
                .order_by(OutboxTask.id)
                .limit(self.batch)
                .with_for_update(skip_locked=True)
            ).all()
            sent: list[int] = []
            for row_id, name, payload, attempts in rows:
                try:
                    self.send(name, payload)
                except Exception as exc:  # any broker or transport error: retry later
                    error = f"{type(exc).__name__}: {exc}"[:2000]
                    retry_at = utcnow() + timedelta(seconds=backoff_s(attempts + 1))
                    session.execute(
                        sa.update(OutboxTask)
                        .where(OutboxTask.id == row_id)
                        .values(attempts=OutboxTask.attempts + 1, last_error=error, next_attempt_at=retry_at)
                    )
                    # The rest wait as long: one failure says the broker is down for all of them.
                    rest = [r[0] for r in rows if r[0] > row_id]
                    if rest:
                        session.execute(
                            sa.update(OutboxTask).where(OutboxTask.id.in_(rest)).values(next_attempt_at=retry_at)
                        )
                    self.on_failure()
                    log.warning(
                        "outbox send failed",
                        extra={"outbox_id": row_id, "task": name, "attempts": attempts + 1, "error": error},
                    )
                    break
                sent.append(row_id)
                self.on_sent()
            if sent:
                session.execute(
                    sa.update(OutboxTask)
                    .where(OutboxTask.id.in_(sent))
                    .values(sent_at=utcnow(), attempts=OutboxTask.attempts + 1)
                )
        return len(sent)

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
