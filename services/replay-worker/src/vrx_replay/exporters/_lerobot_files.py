"""What the LeRobot exporter adds to the files lerobot wrote, once ``finalize`` has closed them.

- 16-bit planes (depth, segmentation) as image columns of the data files. They are not given to lerobot's writer:
  it would compute their statistics from an 8-bit RGB conversion of every pixel of ~100 frames read back from PNG
  (12 ms a 256x256 frame, four times the rest of the export), statistics that are wrong for millimetres anyway.
  Each episode's PNGs are staged in a side file while the episode is added, and joined to its rows here, in the
  column layout lerobot's image features have (a Hugging Face ``Image``: struct of bytes and path).
- The Hugging Face fingerprint in the data files' schema metadata is dropped: it is random (a cache key, never read
  back) and would make two exports of the same episodes differ.
- Episode metadata columns in meta/episodes, the splits in meta/info.json, the planes' statistics in meta/stats.json.
"""

from __future__ import annotations

import io
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import PIL.Image
import pyarrow as pa  # type: ignore[import-untyped]
import pyarrow.parquet as pq  # type: ignore[import-untyped]

from vrx_replay.exporters.base import ExportError

PLANES_DIR = ".planes"  # staging of the planes inside the export folder, removed by finish
PNG_LEVEL = 1  # zlib level: 16-bit depth compresses within ~15% of level 6 at a third of the time
IMAGE_TYPE = pa.struct([("bytes", pa.binary()), ("path", pa.string())])


def png16(plane: np.ndarray[Any, np.dtype[np.uint16]]) -> bytes:
    """One 16-bit grayscale PNG (PIL mode I;16), lossless."""
    buffer = io.BytesIO()
    PIL.Image.fromarray(np.ascontiguousarray(plane)).save(buffer, format="PNG", compress_level=PNG_LEVEL)
    return buffer.getvalue()


def side_file(root: Path, episode_index: int) -> Path:
    return root / PLANES_DIR / f"episode-{episode_index:06d}.parquet"


def write_side_file(root: Path, episode_index: int, pngs: Mapping[str, Sequence[bytes]]) -> None:
    """Stage one episode's PNGs, one column per plane feature, one row per frame."""
    columns = {
        key: pa.array([{"bytes": data, "path": f"frame-{k:06d}.png"} for k, data in enumerate(frames)], type=IMAGE_TYPE)
        for key, frames in pngs.items()
    }
    path = side_file(root, episode_index)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(columns), path, compression="none")


def rewrite_data_file(path: Path, root: Path, plane_keys: Sequence[str]) -> None:
    """Rewrite a data file with the staged planes of its episodes joined to their rows, and no random
    fingerprint; row groups (one per episode, as lerobot writes them) are kept."""
    source = pq.ParquetFile(path)
    metadata = dict(source.schema_arrow.metadata or {})
    hf = json.loads(metadata.get(b"huggingface", b"{}"))
    hf.pop("fingerprint", None)
    hf.setdefault("info", {}).setdefault("features", {}).update({key: {"_type": "Image"} for key in plane_keys})
    metadata[b"huggingface"] = json.dumps(hf).encode()
    tables = []
    for group in range(source.num_row_groups):
        table = source.read_row_group(group)
        if plane_keys:
            episodes = sorted(set(table.column("episode_index").to_pylist()))
            staged = pa.concat_tables([pq.read_table(side_file(root, int(e))) for e in episodes])
            if staged.num_rows != table.num_rows:
                raise ExportError(
                    f"{path.name}: episodes {episodes} have {table.num_rows} rows but {staged.num_rows} staged planes"
                )
            for key in plane_keys:
                table = table.append_column(key, staged.column(key))
        tables.append(table.replace_schema_metadata(metadata))
    source.close()
    with pq.ParquetWriter(path, schema=tables[0].schema, compression="snappy", use_dictionary=True) as writer:
        for table in tables:
            writer.write_table(table)


def add_episode_columns(root: Path, rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> None:
    """Append per-episode metadata columns to meta/episodes, row i of ``rows`` being episode_index i."""
    for path in sorted((root / "meta" / "episodes").rglob("*.parquet")):
        table = pq.read_table(path)
        selected = [rows[int(i)] for i in table.column("episode_index").to_pylist()]
        for column in columns:
            table = table.append_column(column, pa.array([row[column] for row in selected]))
        pq.write_table(table, path, compression="snappy")


def update_json(path: Path, changes: Mapping[str, Any]) -> None:
    """Merge top-level keys into a JSON file of meta/ (lerobot writes them with indent 4)."""
    data = json.loads(path.read_text())
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    path.write_text(json.dumps(data, indent=4) + "\n")
