"""Write then publish, on the real local object store: a format is visible only with its manifest, which lists
every file with the checksum of what was uploaded."""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import obstore as obs
import pytest

from vrx_replay.publish import MANIFEST, Manifest, PublishError, manifest_key, publish, published
from vrx_sim.storage.store import open_store


def _stage(root: Path) -> Path:
    staging = root / "staging"
    (staging / "data").mkdir(parents=True)
    (staging / "meta.json").write_text('{"a": 1}')
    (staging / "data" / "part-0.bin").write_bytes(bytes(range(256)) * 100)
    return staging


def test_publish_uploads_files_then_the_manifest(tmp_path: Path) -> None:
    store = open_store((tmp_path / "objects").as_uri())
    staging = _stage(tmp_path)
    assert published(store, "exports/e1", "hdf5") is None
    manifest = publish(store, staging, "exports/e1", "hdf5", meta={"dataset": "d"})
    assert [f.path for f in manifest.files] == ["data/part-0.bin", "meta.json"]
    for f in manifest.files:
        data = bytes(obs.get(store, f"exports/e1/hdf5/{f.path}").bytes())
        assert hashlib.sha256(data).hexdigest() == f.sha256
        assert len(data) == f.size_bytes
    found = published(store, "exports/e1", "hdf5")
    assert found == manifest
    body = json.loads(bytes(obs.get(store, manifest_key("exports/e1", "hdf5")).bytes()))
    assert body["meta"] == {"dataset": "d"} and body["format"] == "hdf5"


def test_files_without_a_manifest_are_not_published(tmp_path: Path) -> None:
    """What a worker killed between the files and the manifest leaves behind is not an export."""
    store = open_store((tmp_path / "objects").as_uri())
    obs.put(store, "exports/e2/lerobot/meta/info.json", b"{}")
    assert published(store, "exports/e2", "lerobot") is None


def test_a_damaged_manifest_is_an_error_naming_its_key(tmp_path: Path) -> None:
    store = open_store((tmp_path / "objects").as_uri())
    obs.put(store, manifest_key("exports/e3", "rlds"), b"not json")
    with pytest.raises(PublishError, match=re.escape("exports/e3/rlds/MANIFEST.json")):
        published(store, "exports/e3", "rlds")


def test_publish_refuses_a_file_the_exporter_named_but_did_not_write(tmp_path: Path) -> None:
    store = open_store((tmp_path / "objects").as_uri())
    staging = _stage(tmp_path)
    with pytest.raises(PublishError, match=re.escape("missing.bin")):
        publish(store, staging, "exports/e4", "hdf5", files=["meta.json", "missing.bin"])
    with pytest.raises(PublishError, match=re.escape(MANIFEST)):
        (staging / MANIFEST).write_text("{}")
        publish(store, staging, "exports/e4", "hdf5")
    assert published(store, "exports/e4", "hdf5") is None


def test_an_empty_prefix_publishes_at_the_store_root(tmp_path: Path) -> None:
    store = open_store((tmp_path / "out").as_uri())
    manifest = publish(store, _stage(tmp_path), "", "rosbag")
    assert manifest.prefix == "rosbag"
    assert (tmp_path / "out" / "rosbag" / "meta.json").is_file()
    assert Manifest.from_json((tmp_path / "out" / "rosbag" / MANIFEST).read_text(), "k") == manifest
