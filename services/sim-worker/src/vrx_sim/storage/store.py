"""Object storage of trajectories through obstore: a local folder by default, any S3-compatible store in production.

URLs (``open_store``):

* ``file:///abs/path``: a folder (obstore LocalStore), created if missing. ``default_store_url(data_dir)`` is
  the embedded default, ``<data_dir>/objects``.
* ``memory://``: an in-memory store (tests); every call opens a new, empty one.
* ``s3://bucket/prefix``: S3 or any S3-compatible store (MinIO, R2). Credentials, region and endpoint come from
  the standard environment (``AWS_ACCESS_KEY_ID``, ``AWS_SECRET_ACCESS_KEY``, ``AWS_REGION``,
  ``AWS_ENDPOINT_URL`` ...); an ``http://`` endpoint is allowed when it is the one configured. Uploads carry an
  S3 additional checksum (SHA256), so the store itself rejects a body damaged in transit.

Uploads (``TrajectoryStore.upload``) never overwrite: the put is conditional (create only; S3 If-None-Match), so
of two writers of a key exactly one wins, and a key that already holds an object is compared by content
checksum: the same content is a no-op success (a retried or resumed upload), other content is
``ObjectConflictError``, naming the key. After a put the object's size and recorded checksum are read back; on
the local and in-memory stores, where it is cheap, the stored bytes are hashed again as well. On the local folder
store a file on the same file system is not copied but hard-linked (create only, like the put): the object is
then the very file that was hashed, so there is nothing to read back.

A put is single-part (a conditional put cannot be multipart), which bounds an object to 5 GB on S3: episodes are
tens of MB.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import unquote, urlsplit

import obstore as obs
from obstore.exceptions import AlreadyExistsError, BaseError
from obstore.store import LocalStore, MemoryStore, S3Store

from vrx_sim.errors import VrxSimError
from vrx_sim.files import fsync_path
from vrx_sim.storage import layout

if TYPE_CHECKING:
    from obstore.store import ClientConfig, ObjectStore

_HASH_BLOCK = 1 << 20
_ENDPOINT_VARS = ("AWS_ENDPOINT_URL_S3", "AWS_ENDPOINT_URL", "AWS_ENDPOINT")


class StoreError(VrxSimError):
    """Root of the object-store errors."""


class StoreUnavailableError(StoreError):
    """The store could not be read or written (network, credentials, disk): the upload is retried later."""


class ObjectConflictError(StoreError):
    """The key already holds other content. Trajectories are never overwritten: this needs a person."""

    def __init__(self, key: str, expected_sha256: str, found_sha256: str) -> None:
        super().__init__(
            f"object {key!r} already exists with other content (sha256 {found_sha256}, upload has "
            f"{expected_sha256}); trajectories are never overwritten"
        )
        self.key = key
        self.expected_sha256 = expected_sha256
        self.found_sha256 = found_sha256


class UploadVerificationError(StoreError):
    """The object read back after a put does not match what was sent."""


@dataclass(frozen=True)
class UploadResult:
    key: str
    sha256: str
    size_bytes: int
    created: bool  # False: the key already held this very content (nothing was written)


def file_sha256(path: Path) -> tuple[str, int]:
    """sha256 (hex) and size of a file, read in 1 MiB blocks."""
    with Path(path).open("rb") as f:
        digest = hashlib.file_digest(f, "sha256")
        size = f.tell()
    return digest.hexdigest(), size


def default_store_url(data_dir: Path) -> str:
    """The embedded default: a folder ``objects`` in the data dir."""
    return (Path(data_dir).resolve() / "objects").as_uri()


def open_store(url: str) -> ObjectStore:
    """An obstore store for a ``file://``, ``memory://`` or ``s3://`` URL (see the module docstring)."""
    parts = urlsplit(url)
    scheme = parts.scheme.lower()
    if scheme == "file":
        if parts.netloc not in ("", "localhost"):
            raise ValueError(f"store URL {url!r}: a file:// URL names a local folder, not host {parts.netloc!r}")
        path = Path(unquote(parts.path))
        if not path.is_absolute() or not parts.path:
            raise ValueError(f"store URL {url!r}: a file:// URL needs an absolute path (file:///abs/path)")
        path.mkdir(parents=True, exist_ok=True)
        return LocalStore(path)
    if scheme == "memory":
        return MemoryStore()
    if scheme in ("s3", "s3a"):
        if not parts.netloc:
            raise ValueError(f"store URL {url!r} names no bucket (s3://bucket/prefix)")
        endpoint = next((os.environ[v] for v in _ENDPOINT_VARS if os.environ.get(v)), "")
        client: ClientConfig | None = {"allow_http": True} if endpoint.startswith("http://") else None
        return S3Store.from_url(url, client_options=client, checksum_algorithm="SHA256")
    raise ValueError(f"store URL {url!r}: unsupported scheme {parts.scheme!r} (use file://, memory:// or s3://)")


class TrajectoryStore:
    """Write-once trajectory objects with their content checksum (see the module docstring)."""

    def __init__(
        self,
        store: ObjectStore,
        *,
        url: str = "",
        checksum_in_attributes: bool | None = None,
        verify_content: bool | None = None,
    ) -> None:
        self.store = store
        self.url = url
        local = isinstance(store, LocalStore | MemoryStore)
        # The local folder store keeps no attributes: its checksums go to sidecar objects.
        self.checksum_in_attributes = (
            not isinstance(store, LocalStore) if checksum_in_attributes is None else checksum_in_attributes
        )
        self.verify_content = local if verify_content is None else verify_content

    @classmethod
    def from_url(cls, url: str) -> TrajectoryStore:
        return cls(open_store(url), url=url)

    def __repr__(self) -> str:
        return f"TrajectoryStore({self.url or self.store!r})"

    # ---- writing ----------------------------------------------------------------------------------------
    def upload(self, key: str, path: Path, sha256: str | None = None) -> UploadResult:
        """Puts the file at `key` unless the key already holds the same content; see the module docstring.

        Raises ObjectConflictError (other content at the key), StoreUnavailableError (store errors: retry) or
        UploadVerificationError (what reads back differs from the file).
        """
        if sha256 is None:
            sha256, size = file_sha256(path)
        else:
            size = Path(path).stat().st_size
        layout.check_sha256(sha256)
        linked = self._link(key, path)
        created = self._put(key, path, sha256) if linked is None else linked
        if not created:
            found, found_size = self._stored_checksum(key)
            if found != sha256 or found_size != size:
                raise ObjectConflictError(key, sha256, found)
        if not self.checksum_in_attributes:
            self._write_sidecar(key, sha256, fresh=created)
        self._verify(key, sha256, size, same_file=linked is not None and self._is_linked(key, path))
        self._make_durable(key)
        return UploadResult(key, sha256, size, created)

    def _local_path(self, key: str) -> Path | None:
        if isinstance(self.store, LocalStore) and self.store.prefix is not None:
            return Path(self.store.prefix) / key
        return None

    def _link(self, key: str, path: Path) -> bool | None:
        """On the local folder store, the object becomes a hard link to the file where both are on one file
        system (the embedded default: spool and objects in one data folder): no copy of megabytes, and no read-back,
        since the object is the very bytes hashed. True: linked; False: the key exists already; None: not
        linkable here (other store, other file system), so the caller copies."""
        target = self._local_path(key)
        if target is None:
            return None
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            os.link(path, target)
        except FileExistsError:
            return False
        except OSError as exc:
            if exc.errno in (errno.EXDEV, errno.EPERM, errno.EMLINK, errno.ENOTSUP, errno.EOPNOTSUPP):
                return None
            raise StoreUnavailableError(f"linking {key!r} into {self!r} failed: {exc}") from exc
        return True

    def _is_linked(self, key: str, path: Path) -> bool:
        target = self._local_path(key)
        try:
            return target is not None and Path(path).samefile(target)
        except OSError:
            return False

    def _make_durable(self, key: str) -> None:
        """On the local folder store, fsyncs the object and its sidecar (obstore does not): the spool deletes its
        copy once the trajectory is registered, so the object must survive a power loss by then."""
        target, sidecar = self._local_path(key), self._local_path(layout.checksum_sidecar_key(key))
        if target is None or sidecar is None:
            return
        for path in (target, sidecar):
            with contextlib.suppress(FileNotFoundError):
                fsync_path(path)
        fsync_path(target.parent)

    def _put(self, key: str, path: Path, sha256: str) -> bool:
        attributes = {layout.CHECKSUM_ATTRIBUTE: sha256, "Content-Type": layout.CONTENT_TYPE}
        try:
            if self.checksum_in_attributes:
                try:
                    obs.put(self.store, key, Path(path), attributes=attributes, mode="create", use_multipart=False)
                    return True
                except NotImplementedError:  # this store keeps no attributes after all: use sidecars
                    self.checksum_in_attributes = False
            obs.put(self.store, key, Path(path), mode="create", use_multipart=False)
            return True
        except AlreadyExistsError:
            return False
        except (BaseError, OSError) as exc:
            raise StoreUnavailableError(f"put of {key!r} to {self!r} failed: {exc}") from exc

    def _write_sidecar(self, key: str, sha256: str, *, fresh: bool) -> None:
        """The sidecar of an object: rewritten after a fresh put (the object just written is what it describes),
        else written only where missing (a worker stopped between the object and its sidecar)."""
        sidecar = layout.checksum_sidecar_key(key)
        body = layout.sidecar_text(sha256, key).encode()
        try:
            obs.put(self.store, sidecar, body, mode="overwrite" if fresh else "create")
        except AlreadyExistsError:
            found = self._sidecar_checksum(key)
            if found != sha256:  # the content matched, so the sidecar is stale: correct it
                obs.put(self.store, sidecar, body, mode="overwrite")
        except (BaseError, OSError) as exc:
            raise StoreUnavailableError(f"put of {sidecar!r} to {self!r} failed: {exc}") from exc

    def _verify(self, key: str, sha256: str, size: int, *, same_file: bool = False) -> None:
        """Reads back the size and the recorded checksum, and on local stores hashes the stored bytes again
        (unless the object is the uploaded file itself, a hard link)."""
        found_size = self.size(key)
        if found_size != size:
            raise UploadVerificationError(f"object {key!r} reads back {found_size} bytes, the file has {size}")
        recorded = self.recorded_sha256(key)
        if recorded != sha256:
            raise UploadVerificationError(f"object {key!r} has checksum {recorded} recorded, the file has {sha256}")
        if self.verify_content and not same_file and (found := self.content_sha256(key)[0]) != sha256:
            raise UploadVerificationError(f"object {key!r} reads back with sha256 {found}, the file has {sha256}")

    # ---- reading ----------------------------------------------------------------------------------------
    def size(self, key: str) -> int:
        try:
            return int(obs.head(self.store, key)["size"])
        except FileNotFoundError:
            raise
        except (BaseError, OSError) as exc:
            raise StoreUnavailableError(f"head of {key!r} in {self!r} failed: {exc}") from exc

    def exists(self, key: str) -> bool:
        try:
            self.size(key)
        except FileNotFoundError:
            return False
        return True

    def read(self, key: str) -> bytes:
        """The whole object (tests and tools; replay workers stream)."""
        try:
            return bytes(obs.get(self.store, key).bytes())
        except FileNotFoundError:
            raise
        except (BaseError, OSError) as exc:
            raise StoreUnavailableError(f"get of {key!r} from {self!r} failed: {exc}") from exc

    def content_sha256(self, key: str) -> tuple[str, int]:
        """sha256 and size of the stored bytes, streamed (on the local folder store, hashed from the object's file:
        the same bytes, without a Python loop over the stream's blocks)."""
        local = self._local_path(key)
        if local is not None:
            try:
                return file_sha256(local)
            except OSError as exc:
                raise StoreUnavailableError(f"reading {key!r} from {self!r} failed: {exc}") from exc
        digest = hashlib.sha256()
        size = 0
        try:
            for block in obs.get(self.store, key).stream(min_chunk_size=_HASH_BLOCK):
                view = memoryview(block)
                digest.update(view)
                size += len(view)
        except (BaseError, OSError) as exc:
            raise StoreUnavailableError(f"get of {key!r} from {self!r} failed: {exc}") from exc
        return digest.hexdigest(), size

    def recorded_sha256(self, key: str) -> str | None:
        """The checksum recorded with the object (attribute or sidecar), None if none is."""
        try:
            result = obs.get(self.store, key, options={"head": True})
            found = result.attributes.get(layout.CHECKSUM_ATTRIBUTE)
        except (BaseError, OSError) as exc:
            raise StoreUnavailableError(f"head of {key!r} in {self!r} failed: {exc}") from exc
        if found is not None:
            try:
                return layout.check_sha256(found)
            except ValueError:
                return None
        return self._sidecar_checksum(key)

    def _sidecar_checksum(self, key: str) -> str | None:
        try:
            text = bytes(obs.get(self.store, layout.checksum_sidecar_key(key)).bytes()).decode()
            return layout.parse_sidecar(text)
        except FileNotFoundError:
            return None
        except (UnicodeDecodeError, ValueError):
            return None
        except (BaseError, OSError) as exc:
            raise StoreUnavailableError(f"get of the checksum of {key!r} from {self!r} failed: {exc}") from exc

    def _stored_checksum(self, key: str) -> tuple[str, int]:
        """The checksum the object at `key` answers to, and its size: its content's where that is cheap to read
        (or no checksum is recorded), else the recorded one."""
        if not self.verify_content:
            recorded = self.recorded_sha256(key)
            if recorded is not None:
                return recorded, self.size(key)
        return self.content_sha256(key)
