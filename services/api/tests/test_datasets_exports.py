"""Datasets with deterministic splits across operators, exports enqueued with their members, progress reports,
and downloads of a finished export's files."""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from pathlib import Path

import obstore as obs
from fastapi.testclient import TestClient

from vrx_api.settings import ApiSettings
from vrx_api.testing import ADMIN, SERVICE, Actor, record
from vrx_schemas.tasks import EXPORT_DATASET, ExportDataset, assign_split, export_prefix
from vrx_sim.storage.store import open_store


def _register(client: TestClient, n: int, operators: list[str]) -> None:
    for i in range(n):
        changes: dict[str, object] = {"operator_id": operators[i % len(operators)]}
        if i % 4 == 3:
            changes |= {"status": "failed", "success": False, "reason": "time limit"}
        assert (
            client.post("/api/v1/trajectories", json=record(f"ep-{i:03d}", **changes), headers=SERVICE).status_code
            == 201
        )


def test_dataset_selection_and_deterministic_splits(client: TestClient) -> None:
    _register(client, 40, ["op-a", "op-b"])
    client.post("/api/v1/trajectories/ep-000/qa", json={"label": "reject", "reason": "bad"}, headers=ADMIN)
    body = {"name": "place-v1", "selection": {"campaign_ids": ["cmp-a"]}, "validation_fraction": 0.25, "seed": 3}
    reply = client.post("/api/v1/datasets", json=body, headers=ADMIN)
    assert reply.status_code == 201, reply.text
    ds = reply.json()
    # 30 successes, one of them rejected.
    assert ds["members"] == 29
    assert ds["per_split"]["train"] + ds["per_split"]["validation"] == 29
    kept = [i for i in range(1, 40) if i % 4 != 3]
    assert ds["per_operator"] == {"op-a": sum(i % 2 == 0 for i in kept), "op-b": sum(i % 2 == 1 for i in kept)}
    expected_validation = sum(assign_split(f"ep-{i:03d}", 3, 0.25) == "validation" for i in range(1, 40) if i % 4 != 3)
    assert ds["per_split"]["validation"] == expected_validation
    again = client.post("/api/v1/datasets", json=body | {"name": "place-v1-again"}, headers=ADMIN).json()
    assert again["per_split"] == ds["per_split"]  # same seed, same sides
    dup = client.post("/api/v1/datasets", json=body, headers=ADMIN)
    assert dup.status_code == 409
    assert client.get(f"/api/v1/datasets/{ds['id']}", headers=ADMIN).json()["members"] == 29


def test_export_is_enqueued_reported_and_downloaded(
    client: TestClient, settings: ApiSettings, sent: list[tuple[str, dict[str, object]]],
    invite: Callable[..., Actor], tmp_path: Path,
) -> None:  # fmt: skip
    _register(client, 6, ["op-a"])
    ds = client.post("/api/v1/datasets", json={"name": "d", "validation_fraction": 0.5}, headers=ADMIN).json()
    reply = client.post(
        f"/api/v1/datasets/{ds['id']}/exports", json={"formats": ["hdf5", "lerobot"], "width": 64, "height": 48},
        headers=ADMIN,
    )  # fmt: skip
    assert reply.status_code == 201, reply.text
    export = reply.json()
    assert export["state"] == "queued" and export["output_prefix"] == export_prefix(export["id"])
    consumer = invite("consumer", "Cy")

    # The dispatcher sends the task with every member's object key and split.
    deadline = time.monotonic() + 10
    while not any(name == EXPORT_DATASET for name, _ in sent) and time.monotonic() < deadline:
        time.sleep(0.05)
    payload = ExportDataset.model_validate(next(p for name, p in sent if name == EXPORT_DATASET))
    assert (payload.export_id, payload.width, payload.height) == (export["id"], 64, 48)
    assert sorted(m.trajectory_id for m in payload.members) == [f"ep-{i:03d}" for i in range(6) if i % 4 != 3]
    assert all(m.object_key.endswith(f"{m.trajectory_id}.mcap") for m in payload.members)

    not_done = client.get(f"/api/v1/exports/{export['id']}/files/hdf5/data.hdf5", headers=consumer.headers)
    assert not_done.status_code == 404 and "not done" in not_done.json()["detail"]
    content = b"hdf5 bytes" * 1000
    obs.put(open_store(settings.resolved_store_url()), f"{payload.output_prefix}/hdf5/data.hdf5", content)
    files = [{"format": "hdf5", "path": "hdf5/data.hdf5", "size_bytes": len(content),
              "sha256": hashlib.sha256(content).hexdigest()}]  # fmt: skip
    assert (
        client.patch(
            f"/api/v1/exports/{export['id']}", json={"progress": 0.5, "state": "running"}, headers=SERVICE
        ).json()["progress"]
        == 0.5
    )
    assert client.patch(f"/api/v1/exports/{export['id']}", json={"state": "done"}, headers=ADMIN).status_code == 403
    done = client.patch(f"/api/v1/exports/{export['id']}", json={"state": "done", "files": files}, headers=SERVICE)
    assert done.status_code == 200 and done.json()["progress"] == 1.0
    got = client.get(f"/api/v1/exports/{export['id']}/files/hdf5/data.hdf5", headers=consumer.headers)
    assert got.status_code == 200 and got.content == content
    assert (
        client.get(f"/api/v1/exports/{export['id']}/files/hdf5/other.h5", headers=consumer.headers).status_code == 404
    )
    assert client.get(f"/api/v1/exports/{export['id']}/files/../x", headers=consumer.headers).status_code == 404
    bad = client.post(f"/api/v1/datasets/{ds['id']}/exports", json={"formats": ["csv"]}, headers=ADMIN)
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"][:2] == ["body", "formats"]
