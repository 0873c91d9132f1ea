"""Database access: one engine per process, sessions per request, ids the API generates."""

from __future__ import annotations

import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import sqlalchemy as sa
from sqlalchemy import event
from sqlalchemy.orm import Session, sessionmaker


def make_engine(url: str) -> sa.Engine:
    """An engine for `url`: pooled for PostgreSQL, one shared connection per thread for SQLite."""
    parsed = sa.make_url(url)
    if parsed.get_backend_name() == "sqlite":
        engine = sa.create_engine(url, connect_args={"check_same_thread": False, "timeout": 30})

        @event.listens_for(engine, "connect")
        def _pragmas(dbapi_conn: Any, _record: Any) -> None:
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA journal_mode=WAL")
            cur.close()

        return engine
    # No pre-ping: it costs a round trip per request. A connection the server dropped fails its request once with
    # 503 (the callers retry), and that disconnect invalidates the whole pool; recycling bounds their age.
    return sa.create_engine(url, pool_size=10, max_overflow=10, pool_recycle=1800)


def make_sessionmaker(engine: sa.Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


@contextmanager
def transaction(factory: sessionmaker[Session]) -> Iterator[Session]:
    with factory() as session, session.begin():
        yield session


def new_id(prefix: str) -> str:
    """``<prefix>-<24 hex>``: unguessable and safe in URLs and object keys."""
    return f"{prefix}-{secrets.token_hex(12)}"
