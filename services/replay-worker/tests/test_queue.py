"""The export queue on real Redis with real Celery worker processes: an export task renders trajectories from the
object store and publishes every format; a worker SIGKILLed mid-export leads to exactly one complete export,
produced by another worker, and nothing partial is ever visible as complete."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import h5py
import obstore as obs
import pytest
import redis

from vrx_replay.publish import manifest_key, published
from vrx_replay.queue import make_app
from vrx_replay.settings import ReplaySettings
from vrx_schemas.tasks import EXPORT_DATASET, ExportDataset, ExportMember, assign_split, export_prefix
from vrx_sim.collect import collect
from vrx_sim.storage.store import open_store

REDIS_DB = 13
BROKER = f"redis://127.0.0.1:6379/{REDIS_DB}"


@pytest.fixture
def broker() -> Iterator[str]:
    client = redis.Redis(host="127.0.0.1", port=6379, db=REDIS_DB)
    client.flushdb()
    yield BROKER
    client.flushdb()


@pytest.fixture(scope="module")
def trajectories(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    out = tmp_path_factory.mktemp("trajectories")
    runs = list(collect("push", "controller", 2, 0, out))
    paths = [r.path for r in runs if r.path is not None]
    assert len(paths) == 2
    return paths


def _upload(store_dir: Path, paths: list[Path]) -> list[ExportMember]:
    store = open_store(store_dir.as_uri())
    members = []
    for i, path in enumerate(paths):
        key = f"trajectories/test/push/{path.stem}.mcap"
        obs.put(store, key, path)
        members.append(ExportMember(trajectory_id=f"ep-{i}", object_key=key, split=assign_split(f"ep-{i}", 0, 0.5)))
    return members


def _worker(name: str, data_dir: Path, store_dir: Path, broker: str, log: Path) -> subprocess.Popen[bytes]:
    env = {
        **os.environ,
        "VRX_REPLAY_BROKER_URL": broker,
        "VRX_REPLAY_STORE_URL": store_dir.as_uri(),
        "VRX_REPLAY_DATA_DIR": str(data_dir),
        "VRX_REPLAY_WORK_DIR": str(data_dir / f"work-{name}"),
        "VRX_REPLAY_VISIBILITY_TIMEOUT_S": "4",
        "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
    }
    return subprocess.Popen(
        [sys.executable, "-m", "vrx_replay", "--hostname", f"{name}@test", "--pool", "solo"],
        env=env,
        stdout=log.open("wb"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


def _stop(proc: subprocess.Popen[bytes], sig: int = signal.SIGTERM) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, sig)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _wait(condition: object, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if callable(condition) and condition():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")


def _payload(members: list[ExportMember], export_id: str) -> dict[str, object]:
    job = ExportDataset(
        export_id=export_id,
        dataset_id="push-test",
        formats=["hdf5"],
        cameras=["front"],
        fps=10.0,
        width=32,
        height=32,
        members=members,
        output_prefix=export_prefix(export_id),
    )
    return {"payload": job.model_dump(mode="json")}


def _check_export(store_dir: Path, export_id: str, n_members: int) -> None:
    store = open_store(store_dir.as_uri())
    manifest = published(store, export_prefix(export_id), "hdf5")
    assert manifest is not None
    [hdf5_file] = [f for f in manifest.files if f.path.endswith(".hdf5")]
    local = store_dir / manifest.prefix / hdf5_file.path
    with h5py.File(local, "r") as f:
        demos = sorted(f["data"].keys(), key=lambda k: int(k.split("_")[-1]))
        assert len(demos) == n_members
        for demo in demos:
            assert f["data"][demo]["actions"].shape[0] == f["data"][demo].attrs["num_samples"] > 0
    listed = [m["path"] for m in obs.list(store, prefix=export_prefix(export_id)).collect()]
    assert listed.count(manifest_key(export_prefix(export_id), "hdf5")) == 1


def test_an_export_task_publishes_the_dataset(tmp_path: Path, broker: str, trajectories: list[Path]) -> None:
    store_dir = tmp_path / "objects"
    members = _upload(store_dir, trajectories)
    worker = _worker("w1", tmp_path, store_dir, broker, tmp_path / "w1.log")
    try:
        app = make_app(ReplaySettings(broker_url=broker, data_dir=tmp_path))
        app.send_task(EXPORT_DATASET, kwargs=_payload(members, "exp-1"))
        _wait(
            lambda: (store_dir / manifest_key(export_prefix("exp-1"), "hdf5")).exists(),
            240,
            f"the export to be published (worker log: {tmp_path / 'w1.log'})",
        )
        _check_export(store_dir, "exp-1", len(members))
    finally:
        _stop(worker)


def test_a_worker_killed_mid_export_leaves_exactly_one_complete_export(
    tmp_path: Path, broker: str, trajectories: list[Path]
) -> None:
    store_dir = tmp_path / "objects"
    members = _upload(store_dir, trajectories * 2)  # four members: the kill lands mid-export
    first = _worker("w1", tmp_path, store_dir, broker, tmp_path / "w1.log")
    second = None
    try:
        app = make_app(ReplaySettings(broker_url=broker, data_dir=tmp_path))
        app.send_task(EXPORT_DATASET, kwargs=_payload(members, "exp-2"))
        staging = tmp_path / "work-w1" / "staging"
        _wait(lambda: staging.exists() and any(staging.iterdir()), 180, "the first worker to start the export")
        _stop(first, signal.SIGKILL)
        assert not (store_dir / manifest_key(export_prefix("exp-2"), "hdf5")).exists()
        second = _worker("w2", tmp_path, store_dir, broker, tmp_path / "w2.log")
        _wait(
            lambda: (store_dir / manifest_key(export_prefix("exp-2"), "hdf5")).exists(),
            240,
            f"the second worker to publish the export (log: {tmp_path / 'w2.log'})",
        )
        _check_export(store_dir, "exp-2", len(members))
        log = (tmp_path / "w2.log").read_text()
        assert "exp-2" in log
        manifest = json.loads((store_dir / manifest_key(export_prefix("exp-2"), "hdf5")).read_text())
        assert manifest["meta"]["export_id"] == "exp-2"
    finally:
        _stop(first, signal.SIGKILL)
        if second is not None:
            _stop(second)
