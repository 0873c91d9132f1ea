"""Migrations of the API's database on real PostgreSQL and on SQLite: upgrade to head builds exactly the models'
schema (with conventional constraint names), downgrade to base removes it, and the cycle repeats."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
import sqlalchemy as sa
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext

from vrx_schemas.db import current_revision, downgrade, head_revision, metadata, upgrade

PG_ADMIN = "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"
TABLES = {
    "operators",
    "tokens",
    "campaigns",
    "sessions",
    "trajectories",
    "qa_labels",
    "datasets",
    "dataset_members",
    "exports",
    "training_runs",
    "evaluations",
    "workers",
    "outbox",
}


@pytest.fixture
def pg_url() -> Iterator[str]:
    name = f"vrx_test_db_{uuid.uuid4().hex[:12]}"
    admin = sa.create_engine(PG_ADMIN, isolation_level="AUTOCOMMIT", poolclass=sa.pool.NullPool)
    with admin.connect() as conn:
        conn.execute(sa.text(f'CREATE DATABASE "{name}"'))
    try:
        yield f"postgresql+psycopg://postgres@127.0.0.1:5432/{name}"
    finally:
        with admin.connect() as conn:
            conn.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


def _diff(engine: sa.Engine) -> list[object]:
    with engine.connect() as conn:
        ctx = MigrationContext.configure(conn, opts={"compare_type": True})
        return list(compare_metadata(ctx, metadata))


def _cycle(url: str) -> None:
    engine = sa.create_engine(url, poolclass=sa.pool.NullPool)
    try:
        upgrade(url)
        assert current_revision(engine) == head_revision()
        inspector = sa.inspect(engine)
        assert set(inspector.get_table_names()) == TABLES | {"alembic_version"}
        assert _diff(engine) == [], "the migrations do not build the models' schema"
        checks = {c["name"] for c in inspector.get_check_constraints("trajectories")}
        assert {"ck_trajectories_status", "ck_trajectories_qa_label"} <= checks
        fks = {fk["name"] for fk in inspector.get_foreign_keys("dataset_members")}
        assert fks == {"fk_dataset_members_dataset_id_datasets", "fk_dataset_members_trajectory_id_trajectories"}
        indexes = {ix["name"] for ix in inspector.get_indexes("trajectories")}
        assert "ix_trajectories_campaign_id_registered_at_id" in indexes

        downgrade(url)
        assert set(sa.inspect(engine).get_table_names()) <= {"alembic_version"}
        assert current_revision(engine) is None

        upgrade(url)  # and back up: downgrade left nothing behind that blocks it
        assert _diff(engine) == []
    finally:
        engine.dispose()


def test_upgrade_and_downgrade_on_postgresql(pg_url: str) -> None:
    _cycle(pg_url)


def test_upgrade_and_downgrade_on_sqlite(tmp_path: Path) -> None:
    _cycle(f"sqlite:///{tmp_path / 'nested' / 'api.sqlite'}")


def test_constraints_violate_as_named_on_postgresql(pg_url: str) -> None:
    upgrade(pg_url)
    engine = sa.create_engine(pg_url, poolclass=sa.pool.NullPool)
    try:
        with engine.begin() as conn, pytest.raises(sa.exc.IntegrityError, match="ck_operators_role"):
            conn.execute(
                sa.text(
                    "INSERT INTO operators (id, name, role, created_at, disabled) VALUES ('o', 'n', 'x', now(), false)"
                )
            )
    finally:
        engine.dispose()
