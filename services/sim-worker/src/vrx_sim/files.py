"""File-system durability and checksums shared by the recorder, the spool and the object store."""

from __future__ import annotations

import os
from pathlib import Path

FileDigest = tuple[str, int]  # (sha256 hex, size in bytes) of a file's contents


def fsync_path(path: Path) -> None:
    """fsync a closed file's contents, or a directory's entries (a fsynced file in an unsynced directory can
    vanish: new or renamed entries need their directory synced too)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
