"""The whole stack on the embedded default, as a user runs it (`vrobotix up`): a campaign created through the API
collects demonstrations from fake headsets through the gateway; the API registers and verifies them (replay
worker); an admin rejects one; a dataset of the rest is exported and a consumer downloads it."""

from __future__ import annotations

import asyncio
import io
import json
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import h5py
import httpx
import pytest

from vrx_session.client import GatewayClient
from vrx_session.stack import free_port

WAIT_S = 120.0


class Stack:
    def __init__(self, info: dict[str, Any]) -> None:
        self.info = info
        self.api = httpx.Client(base_url=info["api"], timeout=30.0)
        self.admin = {"Authorization": f"Bearer {info['admin_token']}"}

    def call(self, method: str, path: str, headers: dict[str, str] | None = None, **kw: Any) -> Any:
        reply = self.api.request(method, path, headers=headers or self.admin, **kw)
        assert reply.status_code < 300, f"{method} {path}: {reply.status_code} {reply.text}"
        return reply.json() if reply.headers.get("content-type", "").startswith("application/json") else reply

    def until(self, what: str, fetch: Any, timeout_s: float = WAIT_S) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            value = fetch()
            if value:
                return value
            time.sleep(0.5)
        raise AssertionError(f"timed out waiting for {what} (logs: {self.info['data_dir']}/logs)")


@pytest.fixture
def stack(tmp_path: Path) -> Iterator[Stack]:
    argv = [
        sys.executable, "-m", "vrobotix", "up", "--workers", "1", "--data-dir", str(tmp_path / "data"),
        "--port", str(free_port()), "--zenoh-port", str(free_port()), "--api-port", str(free_port()),
        "--capacity", "2",
    ]  # fmt: skip
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line, proc.stderr.read() if proc.stderr else "vrobotix up printed nothing"
        yield Stack(json.loads(line))
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=180)
        assert proc.returncode == 0, err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


async def _collect(gateway: str, token: str, campaign_id: str, seeds: list[int]) -> list[Any]:
    reports = []
    async with GatewayClient(gateway, token, timeout_s=WAIT_S) as client:
        for _ in range(int(WAIT_S)):  # the worker joins the router and compiles its scene
            try:
                await client.open_session("push", campaign_id=campaign_id)
                break
            except Exception:
                await asyncio.sleep(1.0)
        for seed in seeds:
            reports.append(await client.run_episode("push", seed=seed, campaign_id=campaign_id, max_wall_s=60.0))
    return reports


def test_a_campaign_collects_is_curated_exported_and_downloaded(stack: Stack) -> None:
    campaign = stack.call(
        "POST",
        "/api/v1/campaigns",
        json={"name": "push-demo", "robot": "panda", "task": "push", "control_mode": "controller",
              "target_successes": 3, "state": "active"},
    )  # fmt: skip
    reports = asyncio.run(_collect(stack.info["gateway"], stack.info["token"], campaign["id"], [1, 2, 3]))
    assert all(r.status == "succeeded" for r in reports), [r.summary() for r in reports]

    def verified() -> list[dict[str, Any]]:
        page = stack.call("GET", "/api/v1/trajectories", params={"campaign_id": campaign["id"]})
        items = page["items"]
        return items if len(items) == 3 and all(t["replay_state"] == "verified" for t in items) else []

    trajectories = stack.until("three registered, verified trajectories", verified)
    assert {t["id"] for t in trajectories} == {r.episode_id for r in reports}
    assert all(t["operator_id"] == stack.info["operator_id"] or t["operator_id"] for t in trajectories)
    progress = stack.call("GET", f"/api/v1/campaigns/{campaign['id']}")["progress"]
    assert progress["successes"] == 3

    workers = stack.until("the worker's heartbeat", lambda: stack.call("GET", "/api/v1/workers"))
    assert [w["id"] for w in workers] == stack.info["workers"] and workers[0]["live"]
    sessions = stack.call("GET", "/api/v1/sessions")["items"]
    assert len(sessions) >= 1 and sessions[0]["worker_id"] == stack.info["workers"][0]

    page = stack.api.get("/dashboard/")
    assert page.status_code == 200 and "<html" in page.text.lower()  # the dashboard is served by the stack's API
    scene = stack.call("GET", f"/api/v1/trajectories/{trajectories[0]['id']}/scene", params={"hz": 10})
    assert scene  # the 3D replay's data, from the recorded file

    rejected = trajectories[0]["id"]
    stack.call("POST", f"/api/v1/trajectories/{rejected}/qa", json={"label": "reject", "reason": "cube clipped"})
    assert stack.call("GET", f"/api/v1/trajectories/{rejected}")["qa_label"] == "reject"

    dataset = stack.call(
        "POST",
        "/api/v1/datasets",
        json={"name": "push-v1", "selection": {"campaign_ids": [campaign["id"]]}, "validation_fraction": 0.0},
    )
    export = stack.call(
        "POST",
        f"/api/v1/datasets/{dataset['id']}/exports",
        json={"formats": ["hdf5"], "cameras": ["front"], "fps": 10, "width": 32, "height": 32},
    )

    def done() -> dict[str, Any] | None:
        row: dict[str, Any] = stack.call("GET", f"/api/v1/exports/{export['id']}")
        assert row["state"] != "failed", row
        return row if row["state"] == "done" else None

    finished = stack.until("the export to be done", done, timeout_s=240)
    [hdf5] = [f for f in finished["files"] if f["path"].endswith(".hdf5")]

    consumer = stack.call("POST", "/api/v1/operators", json={"name": "reader", "role": "consumer"})
    as_consumer = {"Authorization": f"Bearer {consumer['token']['secret']}"}
    reply = stack.api.get(f"/api/v1/exports/{export['id']}/files/{hdf5['path']}", headers=as_consumer)
    assert reply.status_code == 200 and len(reply.content) == hdf5["size_bytes"]
    with h5py.File(io.BytesIO(reply.content), "r") as f:
        assert len(f["data"].keys()) == 2  # the rejected demonstration is not in the dataset
    assert stack.api.post("/api/v1/campaigns", headers=as_consumer, json={"name": "x"}).status_code == 403
