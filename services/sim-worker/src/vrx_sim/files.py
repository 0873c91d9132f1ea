"""File-system durability and checksums shared by the recorder, the spool and the object store."""

from __future__ import annotations

import logging
import os
import queue
import sys
import threading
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


class WriteBehind:
    """One thread that writes the bytes handed to it, to each file descriptor at its position, in the order they
    were handed over: for writers that must not wait on the disk. A write can wait in the kernel for seconds while
    the file system's journal commits (or under dirty-page throttling): a real-time tick thread that wrote its
    sessions' trajectory chunks itself was seen blocked 2-3 s, all of its sessions with it. `wait` is where the
    caller meets the disk (before an fsync or a close), and where a failed write is raised."""

    def __init__(self) -> None:
        self._queue: queue.SimpleQueue[tuple[int, bytes] | threading.Event] = queue.SimpleQueue()
        self._errors: dict[int, OSError] = {}
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None

    def write(self, fd: int, data: bytes) -> None:
        """Queues data to be written at fd's position (after everything queued for it before)."""
        if self._thread is None:
            with self._lock:
                if self._thread is None:  # the thread takes the policy of the one that starts it
                    self._thread = threading.Thread(target=self._run, name="vrx-write-behind", daemon=True)
                    self._thread.start()
        self._queue.put((fd, data))

    def wait(self, fd: int, timeout_s: float | None = None) -> bool:
        """True once everything queued so far is written, False if timeout_s passed first (fd must then stay open:
        its bytes are still to come); raises the first OSError a write to fd met (the bytes queued for fd after
        it were dropped: they would have landed out of place).

        While the interpreter shuts down (a writer closed by its finaliser, at exit) the thread no longer runs:
        daemon threads stop at finalisation, so what is queued would never land (each writer left open at exit
        waited out its timeout and lost its last chunk). The caller then writes the queue itself, in order."""
        if self._thread is not None:
            if sys.is_finalizing():
                self._write_queued()
            else:
                written = threading.Event()
                self._queue.put(written)
                if not written.wait(timeout_s):
                    return False
        error = self._errors.pop(fd, None)
        if error is not None:
            raise error
        return True

    def _run(self) -> None:
        while True:
            self._handle(self._queue.get())

    def _write_queued(self) -> None:
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return
            self._handle(item)

    def _handle(self, item: tuple[int, bytes] | threading.Event) -> None:
        if isinstance(item, threading.Event):
            item.set()
            return
        fd, data = item
        if fd in self._errors:
            return
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view) :]
        except OSError as exc:
            self._errors[fd] = exc


# The recorder's: one thread for every episode file of the process.
WRITE_BEHIND = WriteBehind()
