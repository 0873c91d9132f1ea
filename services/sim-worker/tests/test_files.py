"""vrx_sim.files: the large writes that go to disk as they are made."""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import pytest

from vrx_sim import files
from vrx_sim.files import WRITEBACK_SLICE_BYTES, write_through


def test_write_through_writes_every_byte_after_what_the_file_holds_and_leaves_its_position_after_them(
    tmp_path: Path,
) -> None:
    pieces = [b"h" * 10, os.urandom(3 * WRITEBACK_SLICE_BYTES + 17), b"", memoryview(b"tail").tobytes()]
    path = tmp_path / "episode.bin"
    with path.open("xb") as f:
        f.write(b"head")  # still in the file object's buffer
        written = write_through(f, pieces)
        assert f.tell() == 4 + written
        f.write(b"after")  # buffered writing goes on where the slices ended
    assert written == sum(len(p) for p in pieces)
    assert path.read_bytes() == b"head" + b"".join(pieces) + b"after"


def test_a_slow_fsync_is_logged_with_its_file_and_duration(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "episode.mcap"
    path.write_bytes(b"x" * 4096)
    with caplog.at_level(logging.WARNING, logger="vrx_sim.files"):
        monkeypatch.setattr(files, "SLOW_FSYNC_S", -1.0)  # every fsync counts as slow
        files.fsync_path(path)
    (record,) = caplog.records
    assert record.getMessage() == "slow fsync"
    assert record.path == str(path) and record.seconds >= 0  # type: ignore[attr-defined]


def test_write_behind_takes_writes_the_kernel_holds_up_without_waiting_and_lands_them_in_order(tmp_path: Path) -> None:
    fifo = tmp_path / "slow-disk"
    os.mkfifo(fifo)
    reader = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
    fd = os.open(fifo, os.O_WRONLY)  # a pipe's writer waits in the kernel once its buffer (64 kB) is full
    behind = files.WriteBehind()
    try:
        pieces = [bytes([k]) * 100_000 for k in range(5)]
        start = time.monotonic()
        for piece in pieces:
            behind.write(fd, piece)
        assert time.monotonic() - start < 0.5  # 500 kB handed over while the kernel holds the first write up
        assert not behind.wait(fd, timeout_s=0.2)  # nobody reads: the writes are still waiting
        os.set_blocking(reader, True)
        got = bytearray()
        while len(got) < 500_000:
            got += os.read(reader, 1 << 16)
        assert behind.wait(fd, timeout_s=10.0)
        assert bytes(got) == b"".join(pieces)
    finally:
        os.close(fd)
        os.close(reader)


def test_write_behind_raises_a_failed_write_where_the_caller_waits() -> None:
    behind = files.WriteBehind()
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        behind.write(write_end, b"lost")  # a pipe nobody can read: EPIPE
        with pytest.raises(OSError):
            behind.wait(write_end)
        assert behind.wait(write_end)  # raised once
    finally:
        os.close(write_end)
