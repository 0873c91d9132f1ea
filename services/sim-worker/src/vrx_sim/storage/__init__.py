"""Trajectory storage: local spool -> object store (checksummed, write-once) -> registration with the API."""

from vrx_sim.storage.layout import TrajectoryRecord, checksum_sidecar_key, trajectory_key
from vrx_sim.storage.registry import (
    LocalRegistry,
    RegistrationConflictError,
    RegistryError,
    TrajectoryRegistry,
    UnavailableError,
)
from vrx_sim.storage.spool import ItemResult, ItemState, RecoveryReport, Spool, SpoolError, Uploader, backoff_delay
from vrx_sim.storage.store import (
    ObjectConflictError,
    StoreError,
    StoreUnavailableError,
    TrajectoryStore,
    UploadResult,
    UploadVerificationError,
    default_store_url,
    file_sha256,
    open_store,
)

__all__ = [
    "ItemResult",
    "ItemState",
    "LocalRegistry",
    "ObjectConflictError",
    "RecoveryReport",
    "RegistrationConflictError",
    "RegistryError",
    "Spool",
    "SpoolError",
    "StoreError",
    "StoreUnavailableError",
    "TrajectoryRecord",
    "TrajectoryRegistry",
    "TrajectoryStore",
    "UnavailableError",
    "UploadResult",
    "UploadVerificationError",
    "Uploader",
    "backoff_delay",
    "checksum_sidecar_key",
    "default_store_url",
    "file_sha256",
    "open_store",
    "trajectory_key",
]
