"""File-system durability shared by the recorder and the spool."""

from __future__ import annotations

import os
from pathlib import Path


def fsync_directory(directory: Path) -> None:
    """Make new or renamed directory entries durable too: a fsynced file in an unsynced directory can vanish."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
