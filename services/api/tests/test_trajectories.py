"""Registration (idempotent, conflicts named, automatic QA, replay enqueued atomically), the filtered keyset
listing, replay results, QA labels and downloads."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import sqlalchemy as sa
from fastapi.testclient import TestClient

from vrx_api.settings import ApiSettings
from vrx_api.testing import ADMIN, SERVICE, Actor, record
from vrx_schemas.db.models import OutboxTask
from vrx_schemas.tasks import VERIFY_TRAJECTORY, VerifyTrajectory
from vrx_sim.storage.store import TrajectoryStore


def _outbox(settings: ApiSettings) -> list[tuple[str, dict[str, object]]]:
    engine = sa.create_engine(settings.database_url, poolclass=sa.pool.NullPool)
    with engine.connect() as conn:
        rows = conn.execute(sa.select(OutboxTask.task_name, OutboxTask.payload).order_by(OutboxTask.id)).all()
    engine.dispose()
    return [(name, payload) for name, payload in rows]


def test_registration_is_idempotent_and_names_conflicts(client: TestClient, settings: ApiSettings) -> None:
    first = client.post("/api/v1/trajectories", json=record("ep-1"), headers=SERVICE)
    assert first.status_code == 201
    body = first.json()
    assert (body["id"], body["qa_auto"], body["replay_state"]) == ("ep-1", "passed", "pending")
    again = client.post("/api/v1/trajectories", json=record("ep-1"), headers=SERVICE)
    assert again.status_code == 200 and again.json()["registered_at"] == body["registered_at"]

    other_content = client.post("/api/v1/trajectories", json=record("ep-1", sha256="f" * 64), headers=SERVICE)
    assert other_content.status_code == 409
    assert "episode ep-1 is registered with sha256" in other_content.json()["detail"]
    same_content = client.post(
        "/api/v1/trajectories", json=record("ep-2", sha256=record("ep-1")["sha256"]), headers=SERVICE
    )
    assert same_content.status_code == 409 and "is registered as episode ep-1" in same_content.json()["detail"]

    # One verification task per new trajectory, written with it, in the payload the replay workers validate.
    tasks = _outbox(settings)
    assert [name for name, _ in tasks] == [VERIFY_TRAJECTORY]
    payload = VerifyTrajectory.model_validate(tasks[0][1])
    assert (payload.trajectory_id, payload.sha256, payload.campaign_id) == ("ep-1", record("ep-1")["sha256"], "cmp-a")
    metrics = client.get("/metrics").text
    assert 'vrx_api_registrations_total{result="new"} 1.0' in metrics
    assert 'vrx_api_registrations_total{result="duplicate"} 1.0' in metrics
    assert 'vrx_api_registrations_total{result="conflict"} 2.0' in metrics


def test_automatic_qa_from_the_record(client: TestClient) -> None:
    cases = {
        "ep-ok": ({}, set()),
        "ep-label": ({"status": "failed", "success": True}, {"success_label"}),
        "ep-gap": ({"status": "interrupted", "success": False, "truncated": True}, {"recording_gap"}),
        "ep-ticks": ({"ticks": 100, "duration_s": 10.0}, {"ticks_duration"}),
        "ep-physics": (
            {"status": "failed", "success": False, "reason": "physics: mjWARN_BADQACC"},
            {"physics_error"},
        ),
    }
    for episode, (changes, codes) in cases.items():
        reply = client.post("/api/v1/trajectories", json=record(episode, **changes), headers=SERVICE)
        assert reply.status_code == 201, reply.text
        found = {p["code"] for p in reply.json()["qa_problems"]}
        assert found == codes, episode
        assert reply.json()["qa_auto"] == ("failed" if codes else "passed")
    # JSON has no NaN, but Python's encoder writes it: a non-finite duration fails QA instead of the request.
    raw = client.post(
        "/api/v1/trajectories",
        content=json.dumps(record("ep-nan", duration_s=float("nan"))),
        headers=SERVICE | {"Content-Type": "application/json"},
    )
    assert raw.status_code == 201, raw.text
    assert "non_finite" in {p["code"] for p in raw.json()["qa_problems"]} and raw.json()["duration_s"] == 0.0
    failed = client.get("/api/v1/trajectories?qa_auto=failed", headers=ADMIN).json()["items"]
    assert {t["id"] for t in failed} == {"ep-label", "ep-gap", "ep-ticks", "ep-physics", "ep-nan"}


def test_listing_filters_and_keyset_pages(client: TestClient) -> None:
    for i in range(23):
        changes = {"task": "push" if i % 2 else "place", "campaign_id": "cmp-b" if i % 3 == 0 else "cmp-a"}
        if i % 5 == 0:
            changes |= {"status": "failed", "success": False, "reason": "time limit"}
        assert (
            client.post("/api/v1/trajectories", json=record(f"ep-{i:02d}", **changes), headers=SERVICE).status_code
            == 201
        )
    seen: list[str] = []
    cursor = None
    while True:
        params: dict[str, str | int] = {"limit": 5, "task": "place"}
        if cursor:
            params["cursor"] = cursor
        page = client.get("/api/v1/trajectories", params=params, headers=ADMIN).json()
        seen += [t["id"] for t in page["items"]]
        assert all(t["task"] == "place" for t in page["items"])
        cursor = page["next_cursor"]
        if cursor is None:
            break
    assert seen == sorted((f"ep-{i:02d}" for i in range(0, 23, 2)), reverse=True)  # newest first, no repeats

    failed_b = client.get("/api/v1/trajectories?campaign_id=cmp-b&success=false", headers=ADMIN).json()["items"]
    assert {t["id"] for t in failed_b} == {f"ep-{i:02d}" for i in range(23) if i % 3 == 0 and i % 5 == 0}
    first = client.get("/api/v1/trajectories?limit=1", headers=ADMIN).json()["items"][0]
    after = client.get(
        "/api/v1/trajectories", params={"registered_after": first["registered_at"]}, headers=ADMIN
    ).json()["items"]
    assert [t["id"] for t in after] == [first["id"]]

    for bad, field in (("cursor=%%%", "cursor"), ("limit=501", "limit"), ("status=lost", "status"),
                       ("task=a%2Fb", "task"), ("registered_after=yesterday", "registered_after")):  # fmt: skip
        reply = client.get(f"/api/v1/trajectories?{bad}", headers=ADMIN)
        assert reply.status_code == 422, bad
        assert reply.json()["detail"][0]["loc"] == ["query", field]


def test_replay_results_and_qa_labels(client: TestClient) -> None:
    client.post("/api/v1/trajectories", json=record("ep-1"), headers=SERVICE)
    patch = {
        "replay_state": "verified",
        "replay_detail": {"max_pose_error_m": 0.0},
        "metrics": {"completion_time_s": 9.9},
        "qa_problems": [{"code": "nan_in_state", "message": "qvel non-finite at tick 512"}],
    }
    reply = client.patch("/api/v1/trajectories/ep-1", json=patch, headers=SERVICE)
    assert reply.status_code == 200, reply.text
    body = client.get("/api/v1/trajectories/ep-1", headers=ADMIN).json()
    assert body["replay_state"] == "verified" and body["metrics"] == {"completion_time_s": 9.9}
    assert body["qa_auto"] == "failed" and body["qa_problems"][0]["source"] == "file"
    assert body["qa_file_checked_at"] is not None

    for label, reason in (("accept", "fine"), ("reject", "cube knocked over")):
        assert (
            client.post(
                "/api/v1/trajectories/ep-1/qa", json={"label": label, "reason": reason}, headers=ADMIN
            ).status_code
            == 201
        )
    body = client.get("/api/v1/trajectories/ep-1", headers=ADMIN).json()
    assert (body["qa_label"], body["qa_reason"]) == ("reject", "cube knocked over")
    history = client.get("/api/v1/trajectories/ep-1/qa", headers=ADMIN).json()
    assert [(h["label"], h["labeled_by"]) for h in history] == [("accept", "op-admin"), ("reject", "op-admin")]
    assert [t["id"] for t in client.get("/api/v1/trajectories?qa_label=reject", headers=ADMIN).json()["items"]] == [
        "ep-1"
    ]
    assert client.post("/api/v1/trajectories/ep-9/qa", json={"label": "accept"}, headers=ADMIN).status_code == 404
    reply = client.post("/api/v1/trajectories/ep-1/qa", json={"label": "maybe"}, headers=ADMIN)
    assert reply.status_code == 422 and reply.json()["detail"][0]["loc"] == ["body", "label"]


def test_download_streams_the_stored_file(
    client: TestClient, settings: ApiSettings, tmp_path: Path, invite: Callable[..., Actor]
) -> None:
    data = bytes(range(256)) * 5000
    sha = hashlib.sha256(data).hexdigest()
    source = tmp_path / "ep.mcap"
    source.write_bytes(data)
    key = "trajectories/cmp-a/place/ep-dl.mcap"
    TrajectoryStore.from_url(settings.resolved_store_url()).upload(key, source)
    ada = invite("operator")
    reply = client.post(
        "/api/v1/trajectories",
        json=record("ep-dl", sha256=sha, size_bytes=len(data), object_key=key, operator_id=ada.operator_id),
        headers=SERVICE,
    )
    assert reply.status_code == 201
    consumer = invite("consumer", "Cy")
    for headers in (consumer.headers, ada.headers):
        got = client.get("/api/v1/trajectories/ep-dl/download", headers=headers)
        assert got.status_code == 200 and hashlib.sha256(got.content).hexdigest() == sha
        assert got.headers["content-disposition"] == 'attachment; filename="ep-dl.mcap"'
    client.post("/api/v1/trajectories", json=record("ep-lost"), headers=SERVICE)
    missing = client.get("/api/v1/trajectories/ep-lost/download", headers=ADMIN)
    assert missing.status_code == 404 and "missing from the object store" in missing.json()["detail"]
