"""Alembic environment of the API's database: the URL comes from the caller, the target is vrx_schemas.db."""

from __future__ import annotations

import os
from logging.config import fileConfig

import sqlalchemy as sa
from alembic import context

from vrx_schemas.db import models  # noqa: F401  (registers the tables on the metadata)
from vrx_schemas.db.base import metadata

config = context.config
if config.config_file_name is not None and config.attributes.get("configure_logging", True):
    fileConfig(config.config_file_name, disable_existing_loggers=False)


def _url() -> str:
    url = (
        context.get_x_argument(as_dictionary=True).get("url")
        or config.get_main_option("sqlalchemy.url")
        or os.environ.get("VRX_DATABASE_URL")
        or os.environ.get("VRX_API_DATABASE_URL")
    )
    if not url:
        raise SystemExit(
            "no database URL: set VRX_API_DATABASE_URL (or VRX_DATABASE_URL), pass -x url=..., "
            "or run `vrobotix db upgrade`, which uses the API's settings"
        )
    return url


def run_offline() -> None:
    context.configure(url=_url(), target_metadata=metadata, literal_binds=True, render_as_batch=True)
    with context.begin_transaction():
        context.run_migrations()


def run_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        _run(connection)
        return
    engine = sa.create_engine(_url(), poolclass=sa.pool.NullPool)
    with engine.connect() as conn:
        _run(conn)
    engine.dispose()


def _run(connection: sa.Connection) -> None:
    # render_as_batch: SQLite alters tables by copy-and-move; PostgreSQL gets plain ALTERs.
    context.configure(connection=connection, target_metadata=metadata, compare_type=True, render_as_batch=True)
    with context.begin_transaction():
        context.run_migrations()


if context.is_offline_mode():
    run_offline()
else:
    run_online()
