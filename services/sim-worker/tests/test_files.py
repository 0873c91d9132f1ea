"""vrx_sim.files: the large writes that go to disk as they are made."""

from __future__ import annotations

import logging
import os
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
