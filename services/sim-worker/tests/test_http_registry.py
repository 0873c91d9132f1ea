"""HttpRegistry against the real API on PostgreSQL: new/duplicate/conflict map onto the registry contract, and
every way the API can be unreachable (nothing listening, no answer in time, a 5xx) is UnavailableError."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from pathlib import Path

import pytest
import sqlalchemy as sa

from vrx_api.app import create_app
from vrx_api.server import running_server
from vrx_api.testing import PG_ADMIN, SERVICE_SECRET, postgres_database, record, settings_for
from vrx_sim.storage.http_registry import HttpRegistry
from vrx_sim.storage.layout import TrajectoryRecord
from vrx_sim.storage.registry import RegistrationConflictError, RegistryError, TrajectoryRegistry, UnavailableError


@pytest.fixture
def api(tmp_path: Path) -> Iterator[tuple[str, str]]:
    """A running API and the name of its database."""
    with postgres_database("vrx_test_registry") as url:
        app = create_app(settings_for(url, tmp_path), sender=lambda name, payload: None)
        with running_server(app) as base_url:
            yield base_url, sa.make_url(url).database or ""


def _record(episode_id: str, **changes: object) -> TrajectoryRecord:
    return TrajectoryRecord.from_dict(record(episode_id, **changes))


def test_register_new_duplicate_and_conflicts(api: tuple[str, str]) -> None:
    base_url, _ = api
    with HttpRegistry(base_url, SERVICE_SECRET) as registry:
        assert isinstance(registry, TrajectoryRegistry)
        assert registry.register(_record("ep-1")) is True
        assert registry.register(_record("ep-1")) is False
        with pytest.raises(RegistrationConflictError, match="registered with sha256") as info:
            registry.register(_record("ep-1", sha256="e" * 64))
        assert (info.value.episode_id, info.value.sha256) == ("ep-1", "e" * 64)
        with pytest.raises(RegistrationConflictError, match="registered as episode ep-1"):
            registry.register(_record("ep-2", sha256=_record("ep-1").sha256))
    with HttpRegistry(base_url, "vrx_wrong-token") as wrong, pytest.raises(RegistryError, match="401") as refused:
        wrong.register(_record("ep-3"))
    assert not isinstance(refused.value, UnavailableError)


def test_unreachable_api_is_unavailable(api: tuple[str, str]) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        closed_port = s.getsockname()[1]
    with HttpRegistry(f"http://127.0.0.1:{closed_port}", SERVICE_SECRET) as registry, pytest.raises(UnavailableError):
        registry.register(_record("ep-1"))

    with socket.socket() as silent:  # accepts connections, never answers
        silent.bind(("127.0.0.1", 0))
        silent.listen(8)
        port = silent.getsockname()[1]
        slow = HttpRegistry(f"http://127.0.0.1:{port}", SERVICE_SECRET, timeout_s=0.5)
        with slow, pytest.raises(UnavailableError, match="Timeout"):
            slow.register(_record("ep-1"))

    base_url, database = api  # the API is up, its database is gone: 503
    admin = sa.create_engine(PG_ADMIN, isolation_level="AUTOCOMMIT", poolclass=sa.pool.NullPool)
    with admin.connect() as conn:
        conn.execute(sa.text(f'DROP DATABASE "{database}" WITH (FORCE)'))
    admin.dispose()
    with HttpRegistry(base_url, SERVICE_SECRET) as registry, pytest.raises(UnavailableError, match="503"):
        registry.register(_record("ep-9"))
