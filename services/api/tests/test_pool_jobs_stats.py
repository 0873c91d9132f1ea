"""Sessions and the worker pool as services report them, training runs and evaluations, the dashboard's
stats (aggregated in SQL, checked against the same numbers computed here), health, readiness, metrics, logs."""

from __future__ import annotations

import json
import logging
from collections import defaultdict

import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient

from vrx_api.settings import ApiSettings
from vrx_api.testing import ADMIN, SERVICE, record


def test_sessions_and_workers(client: TestClient) -> None:
    for sid in ("s-1", "s-2"):
        body = {"id": sid, "operator_id": "op-x", "campaign_id": "cmp-a", "worker_id": "w-1"}
        assert client.post("/api/v1/sessions", json=body, headers=SERVICE).status_code == 201
    assert client.post("/api/v1/sessions", json=body | {"state": "active"}, headers=SERVICE).status_code == 200
    ended = client.patch("/api/v1/sessions/s-1", json={"state": "ended"}, headers=SERVICE).json()
    assert ended["state"] == "ended" and ended["ended_at"] is not None
    live = client.get("/api/v1/sessions?state=live", headers=ADMIN).json()["items"]
    assert [(s["id"], s["state"]) for s in live] == [("s-2", "active")]
    assert client.patch("/api/v1/sessions/s-9", json={"state": "ended"}, headers=SERVICE).status_code == 404

    beat = {"robots": ["panda"], "scenes": ["panda/push"], "sessions": 3, "capacity": 20, "tick_stats": {"late": 0}}
    assert client.put("/api/v1/workers/w-1", json=beat, headers=SERVICE).json()["live"] is True
    workers = client.get("/api/v1/workers", headers=ADMIN).json()
    assert [(w["id"], w["sessions"], w["live"]) for w in workers] == [("w-1", 3, True)]
    bad = client.put("/api/v1/workers/w-1", json=beat | {"capacity": -1}, headers=SERVICE)
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["body", "capacity"]


def test_training_runs_and_evaluations(client: TestClient) -> None:
    run = client.post("/api/v1/training-runs", json={"name": "moe", "config": {"epochs": 2}}, headers=ADMIN).json()
    assert run["state"] == "queued"
    patched = client.patch(
        f"/api/v1/training-runs/{run['id']}", json={"state": "done", "metrics": {"val_loss": 0.5}}, headers=SERVICE
    ).json()
    assert (patched["state"], patched["metrics"]) == ("done", {"val_loss": 0.5})
    ev = client.post("/api/v1/evaluations", json={"training_run_id": run["id"]}, headers=ADMIN)
    assert ev.status_code == 201
    assert client.get(f"/api/v1/evaluations/{ev.json()['id']}", headers=ADMIN).json()["training_run_id"] == run["id"]
    missing = client.post("/api/v1/evaluations", json={"training_run_id": "run-none"}, headers=ADMIN)
    assert missing.status_code == 404 and "run-none" in missing.json()["detail"]
    nested = client.post("/api/v1/training-runs", json={"name": "x", "config": {"a": "\u0000"}}, headers=ADMIN)
    assert nested.status_code == 422 and nested.json()["detail"][0]["loc"] == ["body", "config"]


def test_stats_match_the_trajectories(client: TestClient) -> None:
    campaign = client.post(
        "/api/v1/campaigns", json={"name": "c", "task": "place", "control_mode": "controller",
                                   "target_successes": 4, "state": "active"}, headers=ADMIN,
    ).json()  # fmt: skip
    rows = []
    for i in range(12):
        ok = i % 3 != 0
        changes = {
            "campaign_id": campaign["id"], "operator_id": f"op-{i % 2}",
            "control_mode": ("controller", "posture")[i % 4 // 2],
            "duration_s": 5.0 + i, "ticks": int((5.0 + i) * 100), "success": ok,
            "status": "succeeded" if ok else "failed", "object_key": f"trajectories/x/place/ep-{i}.mcap",
        }  # fmt: skip
        rows.append(changes)
        assert (
            client.post("/api/v1/trajectories", json=record(f"ep-{i}", **changes), headers=SERVICE).status_code == 201
        )
    stats = client.get("/api/v1/stats", headers=ADMIN).json()
    expected: dict[tuple[str, str], list[dict[str, object]]] = defaultdict(list)
    for r in rows:
        expected[(str(r["control_mode"]), str(r["operator_id"]))].append(r)
    assert len(stats["groups"]) == len(expected)
    for group in stats["groups"]:
        members = expected[(group["control_mode"], group["operator_id"])]
        oks = [m for m in members if m["success"]]
        assert group["trajectories"] == len(members) and group["successes"] == len(oks)
        assert group["mean_completion_s"] == pytest.approx(sum(float(m["duration_s"]) for m in oks) / len(oks))  # type: ignore[arg-type]
    (progress,) = stats["campaigns"]
    assert progress["successes"] == 8 and progress["fraction"] == 1.0 and progress["trajectories"] == 12
    detail = client.get(f"/api/v1/campaigns/{campaign['id']}", headers=ADMIN).json()["progress"]
    assert detail == {"successes": 8, "trajectories": 12, "target": 4, "fraction": 1.0}


def test_health_readiness_metrics_and_request_logs(
    client: TestClient, settings: ApiSettings, caplog: pytest.LogCaptureFixture
) -> None:
    assert client.get("/healthz").json() == {"status": "ok"}
    ready = client.get("/readyz")
    assert ready.status_code == 200 and ready.json()["status"] == "ready"
    with caplog.at_level(logging.INFO, logger="vrx_api"):
        client.get("/api/v1/trajectories", headers=ADMIN)
    # Servers of earlier tests may still be logging from their threads: take the line of this request's route.
    (line,) = [
        r for r in caplog.records if r.getMessage() == "request" and getattr(r, "route", "") == "/api/v1/trajectories"
    ]
    assert (line.route, line.status, line.method) == ("/api/v1/trajectories", 200, "GET")  # type: ignore[attr-defined]
    assert line.ms > 0  # type: ignore[attr-defined]
    from vrx_api.logs import JsonFormatter

    assert json.loads(JsonFormatter().format(line))["route"] == "/api/v1/trajectories"
    text = client.get("/metrics").text
    assert 'vrx_api_requests_total{method="GET",route="/api/v1/trajectories",status="200"} 1.0' in text
    assert "vrx_api_request_seconds_bucket" in text and "vrx_api_outbox_backlog" in text

    engine = sa.create_engine(settings.database_url, poolclass=sa.pool.NullPool)
    with engine.begin() as conn:  # the schema falls behind head: not ready
        conn.execute(sa.text("UPDATE alembic_version SET version_num = 'older'"))
    engine.dispose()
    stale = client.get("/readyz")
    assert stale.status_code == 503 and "older" in stale.json()["detail"]
