"""Write then publish: an export becomes visible as complete only when its manifest exists.

An exporter writes into a private local staging folder. Publishing uploads every file under the export's prefix
in the object store (``exports/<export_id>/<format>/<path>``) and then, last, the manifest
``exports/<export_id>/<format>/MANIFEST.json`` listing every file with its size and sha256. Readers (the API's
downloads, consumers listing the store) treat a format without a manifest as not there. A worker killed halfway
leaves files without a manifest; the retried task (same deterministic keys) overwrites them with the same bytes
and writes the manifest: exactly one complete export, never a partial one that looks complete.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import obstore as obs
from obstore.exceptions import BaseError, NotFoundError
from obstore.store import ObjectStore

from vrx_replay.errors import ReplayError
from vrx_sim.files import fsync_path

MANIFEST = "MANIFEST.json"
MANIFEST_VERSION = 1


class PublishError(ReplayError):
    """The store refused a write or holds a manifest that cannot be read; the message names the key."""


@dataclass(frozen=True)
class PublishedFile:
    path: str  # relative to the format's prefix
    size_bytes: int
    sha256: str


@dataclass(frozen=True)
class Manifest:
    format: str
    prefix: str  # the format's prefix in the store: exports/<export_id>/<format>
    files: tuple[PublishedFile, ...]
    meta: dict[str, Any]

    @property
    def size_bytes(self) -> int:
        return sum(f.size_bytes for f in self.files)

    def to_json(self) -> str:
        body = {
            "version": MANIFEST_VERSION,
            "format": self.format,
            "prefix": self.prefix,
            "files": [asdict(f) for f in self.files],
            "meta": self.meta,
        }
        return json.dumps(body, indent=1, sort_keys=True)

    @classmethod
    def from_json(cls, text: str | bytes, key: str) -> Manifest:
        try:
            body = json.loads(text)
            files = tuple(PublishedFile(**f) for f in body["files"])
            return cls(format=body["format"], prefix=body["prefix"], files=files, meta=dict(body.get("meta", {})))
        except (ValueError, KeyError, TypeError) as exc:
            raise PublishError(f"manifest {key!r} is not a valid export manifest: {exc}") from exc


def format_prefix(export_prefix: str, fmt: str) -> str:
    """``<export_prefix>/<fmt>``; an empty export prefix (a store that holds one export) gives ``<fmt>``."""
    prefix = export_prefix.strip("/")
    return f"{prefix}/{fmt}" if prefix else fmt


def manifest_key(export_prefix: str, fmt: str) -> str:
    return f"{format_prefix(export_prefix, fmt)}/{MANIFEST}"


def published(store: ObjectStore, export_prefix: str, fmt: str) -> Manifest | None:
    """The manifest of a published format, or None when that format is not (completely) there."""
    key = manifest_key(export_prefix, fmt)
    try:
        data = obs.get(store, key).bytes()
    except (NotFoundError, FileNotFoundError):
        return None
    except BaseError as exc:
        raise PublishError(f"reading {key!r}: {exc}") from exc
    return Manifest.from_json(bytes(data), key)


def _sha256(path: Path) -> str:
    with path.open("rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def staged_files(staging: Path, files: list[str] | None = None) -> list[str]:
    """The files to publish, relative and sorted: those the exporter named, else everything under staging."""
    if files is None:
        files = [p.relative_to(staging).as_posix() for p in staging.rglob("*") if p.is_file()]
    for rel in files:
        if rel == MANIFEST or not (staging / rel).is_file():
            raise PublishError(f"staged file {rel!r} is missing from {staging} (or uses the reserved name)")
    return sorted(set(files))


def publish(
    store: ObjectStore,
    staging: Path,
    export_prefix: str,
    fmt: str,
    *,
    files: list[str] | None = None,
    meta: dict[str, Any] | None = None,
) -> Manifest:
    """Uploads the staged files under ``<export_prefix>/<fmt>/`` and then the manifest (see the module docstring)."""
    prefix = format_prefix(export_prefix, fmt)
    entries = []
    for rel in staged_files(staging, files):
        path = staging / rel
        key = f"{prefix}/{rel}"
        try:
            obs.put(store, key, path)
        except (BaseError, OSError) as exc:
            raise PublishError(f"uploading {key!r}: {exc}") from exc
        entries.append(PublishedFile(rel, path.stat().st_size, _sha256(path)))
    _fsync_local(store, [f"{prefix}/{f.path}" for f in entries])
    manifest = Manifest(fmt, prefix, tuple(entries), dict(meta or {}))
    key = manifest_key(export_prefix, fmt)
    try:
        obs.put(store, key, manifest.to_json().encode())
    except (BaseError, OSError) as exc:
        raise PublishError(f"writing the manifest {key!r}: {exc}") from exc
    _fsync_local(store, [key])
    return manifest


def _fsync_local(store: ObjectStore, keys: list[str]) -> None:
    """The local folder store does not fsync: do it, so a published manifest never outlives its files."""
    root = getattr(store, "prefix", None)
    if root is None or type(store).__name__ != "LocalStore":
        return
    folders = set()
    for key in keys:
        path = Path(str(root)) / key
        fsync_path(path)
        folders.add(path.parent)
    for folder in folders:
        fsync_path(folder)
