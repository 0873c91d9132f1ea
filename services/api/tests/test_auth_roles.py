"""Tokens and roles: 401 for missing/unknown/expired/revoked tokens, 403 naming the role needed, each role sees
only what it may, and the session service verifies operator tokens."""

from __future__ import annotations

from collections.abc import Callable
from datetime import UTC, datetime, timedelta

import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient

from vrx_api.settings import ApiSettings, SettingsError
from vrx_api.testing import ADMIN, SERVICE, Actor, bearer, record
from vrx_schemas.db.models import Token


def test_missing_and_unknown_tokens_get_401(client: TestClient) -> None:
    reply = client.get("/api/v1/me")
    assert reply.status_code == 401 and "missing bearer token" in reply.json()["detail"]
    assert reply.headers["www-authenticate"] == "Bearer"
    reply = client.get("/api/v1/me", headers=bearer("vrx_not-a-token"))
    assert reply.status_code == 401 and "unknown, expired or revoked" in reply.json()["detail"]


def test_each_role_reaches_only_its_routes(client: TestClient, invite: Callable[..., Actor]) -> None:
    operator, consumer = invite("operator"), invite("consumer", "Cy")
    tokens = {"admin": ADMIN, "operator": operator.headers, "consumer": consumer.headers, "service": SERVICE}
    routes = [
        ("GET", "/api/v1/operators", {"admin"}),
        ("GET", "/api/v1/sessions", {"admin"}),
        ("GET", "/api/v1/workers", {"admin"}),
        ("GET", "/api/v1/stats", {"admin"}),
        ("GET", "/api/v1/datasets", {"admin", "consumer"}),
        ("GET", "/api/v1/trajectories", {"admin", "operator", "consumer", "service"}),
        ("GET", "/api/v1/campaigns", {"admin", "operator", "service"}),
        ("GET", "/api/v1/me", {"admin", "operator", "consumer", "service"}),
        ("GET", "/api/v1/training-runs", {"admin", "service"}),
    ]
    for method, path, allowed in routes:
        for role, headers in tokens.items():
            reply = client.request(method, path, headers=headers)
            if role in allowed:
                assert reply.status_code == 200, (method, path, role, reply.text)
            else:
                assert reply.status_code == 403, (method, path, role, reply.text)
                assert "needs the role" in reply.json()["detail"] and role in reply.json()["detail"]
    # Writes: registration is for services only, creation for admins only.
    for role, headers in tokens.items():
        reply = client.post("/api/v1/trajectories", json=record(f"ep-{role}"), headers=headers)
        assert reply.status_code == (201 if role == "service" else 403), (role, reply.text)
        reply = client.post(
            "/api/v1/campaigns", json={"name": f"c-{role}", "task": "push", "control_mode": "controller"},
            headers=headers,
        )  # fmt: skip
        assert reply.status_code == (201 if role == "admin" else 403), (role, reply.text)


def test_operators_see_their_own_trajectories_and_active_campaigns(
    client: TestClient, invite: Callable[..., Actor]
) -> None:
    ada, bob = invite("operator", "Ada"), invite("operator", "Bob")
    for i, who in enumerate([ada, ada, bob]):
        reply = client.post(
            "/api/v1/trajectories", json=record(f"ep-{i}", operator_id=who.operator_id), headers=SERVICE
        )
        assert reply.status_code == 201
    mine = client.get("/api/v1/trajectories", headers=ada.headers).json()["items"]
    assert sorted(t["id"] for t in mine) == ["ep-0", "ep-1"]
    assert client.get("/api/v1/trajectories/ep-2", headers=ada.headers).status_code == 404
    assert client.get("/api/v1/trajectories/ep-2", headers=bob.headers).status_code == 200
    assert client.get(f"/api/v1/trajectories?operator_id={bob.operator_id}", headers=ada.headers).status_code == 403
    everyone = client.get("/api/v1/trajectories", headers=ADMIN).json()["items"]
    assert len(everyone) == 3

    for name, state in (("draft-c", "draft"), ("active-c", "active")):
        client.post(
            "/api/v1/campaigns", json={"name": name, "task": "push", "control_mode": "controller", "state": state},
            headers=ADMIN,
        )  # fmt: skip
    seen = [c["name"] for c in client.get("/api/v1/campaigns", headers=ada.headers).json()["items"]]
    assert seen == ["active-c"]
    assert len(client.get("/api/v1/campaigns", headers=ADMIN).json()["items"]) == 2

    # Own profile with stats; not someone else's.
    own = client.get(f"/api/v1/operators/{ada.operator_id}", headers=ada.headers)
    assert own.status_code == 200
    assert own.json()["stats"] == {"trajectories": 2, "successes": 2, "success_rate": 1.0, "mean_completion_s": 10.0}
    assert client.get(f"/api/v1/operators/{bob.operator_id}", headers=ada.headers).status_code == 403


def test_verify_admits_live_tokens_and_refuses_revoked_expired_and_disabled(
    client: TestClient, invite: Callable[..., Actor], settings: ApiSettings
) -> None:
    ada = invite("operator", "Ada")
    reply = client.post("/api/v1/auth/verify", json={"token": ada.secret}, headers=SERVICE)
    assert reply.status_code == 200
    assert reply.json() == {"operator_id": ada.operator_id, "role": "operator", "name": "Ada", "expires_at": None}
    assert client.post("/api/v1/auth/verify", json={"token": ada.secret}, headers=ada.headers).status_code == 403

    second = client.post(f"/api/v1/operators/{ada.operator_id}/tokens", json={"expires_in_s": 3600}, headers=ADMIN)
    assert second.status_code == 201
    body = second.json()
    expires = datetime.fromisoformat(body["expires_at"])
    assert timedelta(minutes=59) < expires - datetime.now(UTC) <= timedelta(hours=1)
    assert client.delete(f"/api/v1/tokens/{body['id']}", headers=ADMIN).status_code == 204
    reply = client.post("/api/v1/auth/verify", json={"token": body["secret"]}, headers=SERVICE)
    assert reply.status_code == 401 and "revoked" in reply.json()["detail"]
    assert client.get("/api/v1/me", headers=bearer(body["secret"])).status_code == 401

    third = client.post(f"/api/v1/operators/{ada.operator_id}/tokens", json={"expires_in_s": 60}, headers=ADMIN).json()
    engine = sa.create_engine(settings.database_url, poolclass=sa.pool.NullPool)
    with engine.begin() as conn:  # let it expire without waiting a minute
        conn.execute(
            sa.update(Token).where(Token.id == third["id"]).values(expires_at=datetime.now(UTC) - timedelta(seconds=1))
        )
        conn.execute(sa.text("UPDATE operators SET disabled = true WHERE id = :id"), {"id": ada.operator_id})
    engine.dispose()
    assert client.post("/api/v1/auth/verify", json={"token": third["secret"]}, headers=SERVICE).status_code == 401
    assert client.post("/api/v1/auth/verify", json={"token": ada.secret}, headers=SERVICE).status_code == 401


def test_secrets_have_no_working_default_outside_dev_mode(tmp_path: object) -> None:
    with pytest.raises(SettingsError, match="VRX_API_ADMIN_TOKEN is not set"):
        ApiSettings(data_dir=tmp_path).bootstrap_secrets()  # type: ignore[arg-type]
    with pytest.raises(SettingsError, match="at least 24 characters"):
        ApiSettings(admin_token="short", service_token="x" * 30).bootstrap_secrets()  # type: ignore[arg-type]
    admin, service = ApiSettings(dev_mode=True).bootstrap_secrets()
    assert admin != service and len(admin) >= 24
