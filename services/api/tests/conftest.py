"""Fixtures: a fresh PostgreSQL database per test, the API on it (in-process ASGI client, or a real uvicorn
server), and operators of every role."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from vrx_api.app import create_app
from vrx_api.queue import Sender
from vrx_api.server import running_server
from vrx_api.settings import ApiSettings
from vrx_api.testing import ADMIN, Actor, postgres_database, settings_for


@pytest.fixture
def pg_url() -> Iterator[str]:
    with postgres_database() as url:
        yield url


@pytest.fixture
def settings(pg_url: str, tmp_path: Path) -> ApiSettings:
    return settings_for(pg_url, tmp_path)


class SentTasks(list[tuple[str, dict[str, Any]]]):
    """What the dispatcher sent (the sender of the in-process app; the outbox test uses real Redis)."""

    def __call__(self, name: str, payload: dict[str, Any]) -> None:
        self.append((name, payload))


@pytest.fixture
def sent() -> SentTasks:
    return SentTasks()


@pytest.fixture
def client(settings: ApiSettings, sent: Sender) -> Iterator[TestClient]:
    with TestClient(create_app(settings, sender=sent)) as c:
        yield c


@pytest.fixture
def server(settings: ApiSettings, sent: Sender) -> Iterator[str]:
    with running_server(create_app(settings, sender=sent)) as url:
        yield url


@pytest.fixture
def invite(client: TestClient) -> Callable[..., Actor]:
    def make(role: str = "operator", name: str = "Ada") -> Actor:
        reply = client.post("/api/v1/operators", json={"name": name, "role": role}, headers=ADMIN)
        assert reply.status_code == 201, reply.text
        body = reply.json()
        return Actor(body["operator"]["id"], body["token"]["secret"])

    return make
