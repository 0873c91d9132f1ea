"""The outbox on a real Redis broker: a task written with its trajectory reaches the replay queue; while the
broker is down the row stays pending with a growing back-off and its error, and is sent once it is back."""

from __future__ import annotations

import base64
import json
import sqlite3
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import redis
import sqlalchemy as sa
from fastapi.testclient import TestClient

from vrx_api.app import create_app
from vrx_api.db import make_engine, make_sessionmaker
from vrx_api.queue import OutboxDispatcher, backoff_s, celery_app, celery_sender
from vrx_api.settings import ApiSettings
from vrx_api.testing import ADMIN_SECRET, SERVICE, SERVICE_SECRET, record
from vrx_schemas.db.models import OutboxTask
from vrx_schemas.tasks import REPLAY_QUEUE, VERIFY_TRAJECTORY, VerifyTrajectory

REDIS_DB = 14


def _queued(conn: redis.Redis, trajectory_id: str) -> list[dict[str, Any]]:
    """The Celery messages for `trajectory_id` waiting in the replay queue (kombu's Redis list, JSON bodies)."""
    found = []
    for raw in conn.lrange(REPLAY_QUEUE, 0, -1):
        message = json.loads(raw)
        _args, kwargs, _embed = json.loads(base64.b64decode(message["body"]))
        if kwargs.get("payload", {}).get("trajectory_id") == trajectory_id:
            found.append({"task": message["headers"]["task"], "kwargs": kwargs})
    return found


@pytest.fixture
def redis_conn() -> Iterator[redis.Redis]:
    conn = redis.Redis(host="127.0.0.1", port=6379, db=REDIS_DB)
    yield conn
    conn.close()


def test_outbox_survives_a_broker_outage_and_delivers(settings: ApiSettings, redis_conn: redis.Redis) -> None:
    episode = f"ep-{uuid.uuid4().hex[:8]}"
    with TestClient(create_app(settings, dispatch=False)) as client:
        assert client.post("/api/v1/trajectories", json=record(episode), headers=SERVICE).status_code == 201
    engine = make_engine(settings.database_url)
    sessions = make_sessionmaker(engine)
    try:
        down = OutboxDispatcher(sessions, celery_sender(celery_app("redis://127.0.0.1:1/0")))
        started = time.monotonic()
        assert down.run_once() == 0
        assert time.monotonic() - started < 10, "a down broker must fail fast"
        with sessions() as s:
            row = s.scalars(sa.select(OutboxTask)).one()
            assert row.sent_at is None and row.attempts == 1 and row.last_error
            retry_in = (row.next_attempt_at - row.created_at).total_seconds()
        assert 0.4 <= retry_in <= 2.0
        assert down.run_once() == 0  # not due yet: no second attempt
        assert down.pending() == 1

        up = OutboxDispatcher(sessions, celery_sender(celery_app(f"redis://127.0.0.1:6379/{REDIS_DB}")))
        deadline = time.monotonic() + 5
        while up.run_once() == 0 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert up.pending() == 0
        with sessions() as s:
            row = s.scalars(sa.select(OutboxTask)).one()
            assert row.sent_at is not None and row.attempts == 2
        messages = _queued(redis_conn, episode)
        assert [m["task"] for m in messages] == [VERIFY_TRAJECTORY]
        payload = VerifyTrajectory.model_validate(messages[0]["kwargs"]["payload"])
        assert payload.trajectory_id == episode and payload.object_key.endswith(f"{episode}.mcap")
    finally:
        for raw in redis_conn.lrange(REPLAY_QUEUE, 0, -1):
            if episode.encode() in base64.b64decode(json.loads(raw)["body"]):
                redis_conn.lrem(REPLAY_QUEUE, 0, raw)
        engine.dispose()


def test_backoff_doubles_up_to_a_minute() -> None:
    assert 0.5 <= backoff_s(1) <= 0.625
    assert 4.0 <= backoff_s(4) <= 5.0
    assert 60.0 <= backoff_s(30) <= 75.0


def test_embedded_broker_receives_the_task(tmp_path: Path) -> None:
    """The single-machine default: kombu's SQLAlchemy transport on a SQLite file in the data dir."""
    settings = ApiSettings(data_dir=tmp_path, admin_token=ADMIN_SECRET, service_token=SERVICE_SECRET)
    assert settings.resolved_broker_url() == f"sqla+sqlite:///{(tmp_path / 'queue.sqlite').resolve()}"
    send = celery_sender(celery_app(settings.resolved_broker_url()))
    send(VERIFY_TRAJECTORY, {"trajectory_id": "ep-1", "object_key": "k"})
    with sqlite3.connect(tmp_path / "queue.sqlite") as db:
        (payload,) = db.execute("SELECT payload FROM kombu_message").fetchone()
    message = json.loads(payload)
    assert message["headers"]["task"] == VERIFY_TRAJECTORY
    assert json.loads(base64.b64decode(message["body"]))[1]["payload"]["trajectory_id"] == "ep-1"
