"""Helpers for tests of the API and of its clients: a throw-away PostgreSQL database, fixed test secrets,
bearer headers, and trajectory records as sim-workers send them. Never used by the running service."""

from __future__ import annotations

import hashlib
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import sqlalchemy as sa

from vrx_api.settings import ApiSettings

PG_ADMIN = "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"
ADMIN_SECRET = "test-admin-secret-" + "a" * 24
SERVICE_SECRET = "test-service-secret-" + "s" * 24


@contextmanager
def postgres_database(prefix: str = "vrx_test_api") -> Iterator[str]:
    """A new, empty PostgreSQL database for the block; dropped afterwards (connections closed by force)."""
    name = f"{prefix}_{uuid.uuid4().hex[:12]}"
    admin = sa.create_engine(PG_ADMIN, isolation_level="AUTOCOMMIT", poolclass=sa.pool.NullPool)
    with admin.connect() as conn:
        conn.execute(sa.text(f'CREATE DATABASE "{name}"'))
    try:
        yield f"postgresql+psycopg://postgres@127.0.0.1:5432/{name}"
    finally:
        with admin.connect() as conn:
            conn.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


def settings_for(database_url: str, data_dir: Path, **overrides: Any) -> ApiSettings:
    values: dict[str, Any] = {
        "database_url": database_url,
        "data_dir": data_dir,
        "store_url": (data_dir / "objects").as_uri(),
        "admin_token": ADMIN_SECRET,
        "service_token": SERVICE_SECRET,
        "dispatch_interval_s": 0.1,
    }
    return ApiSettings(**(values | overrides))


def bearer(secret: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {secret}"}


ADMIN = bearer(ADMIN_SECRET)
SERVICE = bearer(SERVICE_SECRET)


@dataclass
class Actor:
    operator_id: str
    secret: str

    @property
    def headers(self) -> dict[str, str]:
        return bearer(self.secret)


def record(episode_id: str, **overrides: Any) -> dict[str, Any]:
    """A TrajectoryRecord.to_dict() as a sim-worker sends it (sha256 derived from the id unless given)."""
    base: dict[str, Any] = {
        "episode_id": episode_id,
        "campaign_id": "cmp-a",
        "operator_id": "op-x",
        "robot": "panda",
        "task": "place",
        "seed": 1,
        "control_mode": "controller",
        "status": "succeeded",
        "reason": "success condition held",
        "ticks": 1000,
        "duration_s": 10.0,
        "success": True,
        "grasped": True,
        "sha256": hashlib.sha256(episode_id.encode()).hexdigest(),
        "size_bytes": 1234,
        "object_key": f"trajectories/cmp-a/place/{episode_id}.mcap",
        "truncated": False,
    }
    base.update(overrides)
    return base
