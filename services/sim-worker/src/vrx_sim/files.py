"""File-system durability and checksums shared by the recorder, the spool and the object store."""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Iterable
from pathlib import Path
from typing import IO

FileDigest = tuple[str, int]  # (sha256 hex, size in bytes) of a file's contents

log = logging.getLogger("vrx_sim.files")

# An fsync slower than this is logged: a disk that stalls holds up whatever thread waits on it (a worker's
# preparation thread opens sessions and starts episodes between the fsyncs of the files it closes).
SLOW_FSYNC_S = 0.2


def fsync_fd(fd: int, what: str | Path) -> None:
    """os.fsync, logged with its duration when slower than SLOW_FSYNC_S; `what` names the file in the log."""
    start = time.monotonic()
    os.fsync(fd)
    spent = time.monotonic() - start
    if spent > SLOW_FSYNC_S:
        log.warning("slow fsync", extra={"path": str(what), "seconds": round(spent, 3)})


def fsync_path(path: Path) -> None:
    """fsync a closed file's contents, or a directory's entries (a fsynced file in an unsynced directory can
    vanish: new or renamed entries need their directory synced too)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        fsync_fd(fd, path)
    finally:
        os.close(fd)


WRITEBACK_SLICE_BYTES = 1 << 20


def write_through(file: IO[bytes], pieces: Iterable[bytes]) -> int:
    """Writes `pieces` at the file's position in slices of 1 MiB, each handed to the kernel's writeback as soon
    as it is written and left out of the page cache (posix_fadvise DONTNEED, where the OS has it); returns the
    bytes written, and the file's position is after them. For large writes beside real-time work: a recorder
    that wrote each episode's 12 MB model in one call, fsynced at once, kept a woken real-time thread of the
    same machine waiting for its core (40 operators, 2 cores: 1.4-5.0 % of a bare 100 Hz thread's ticks late,
    the workers' 9.4-15.6 %); in slices written back as they go, 0.11-0.27 % and 1.1-2.8 % (alternating runs)."""
    file.flush()
    fd, position = file.fileno(), file.tell()
    advise = getattr(os, "posix_fadvise", None)
    written = 0
    for piece in pieces:
        view = memoryview(piece)
        for start in range(0, len(view), WRITEBACK_SLICE_BYTES):
            part = view[start : start + WRITEBACK_SLICE_BYTES]
            done = 0
            while done < len(part):
                done += os.write(fd, part[done:])
            if advise is not None:
                advise(fd, position + written, done, os.POSIX_FADV_DONTNEED)
            written += done
    file.seek(position + written)
    return written
