"""The task contract between the API and the replay workers: payload validation and dataset splits."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from vrx_schemas.tasks import ExportDataset, assign_split, default_broker_url


def test_splits_are_deterministic_and_near_the_fraction() -> None:
    ids = [f"ep-{i:05d}" for i in range(4000)]
    splits = [assign_split(i, 7, 0.2) for i in ids]
    assert splits == [assign_split(i, 7, 0.2) for i in ids]
    assert 0.17 < splits.count("validation") / len(ids) < 0.23
    assert splits != [assign_split(i, 8, 0.2) for i in ids]  # another seed, another draw
    assert {assign_split(i, 7, 0.0) for i in ids} == {"train"}
    assert {assign_split(i, 7, 1.0) for i in ids} == {"validation"}


def test_a_member_keeps_its_split_when_the_dataset_grows() -> None:
    """A trajectory's split depends on itself only: growing the selection moves no earlier member."""
    before = {i: assign_split(i, 3, 0.1) for i in (f"a{k}" for k in range(100))}
    assert all(assign_split(i, 3, 0.1) == s for i, s in before.items())


def test_a_fraction_outside_0_1_is_refused() -> None:
    with pytest.raises(ValueError, match="validation_fraction"):
        assign_split("x", 0, 1.5)


def test_export_payload_names_the_bad_field() -> None:
    with pytest.raises(ValidationError, match="formats"):
        ExportDataset.model_validate({"export_id": "e", "dataset_id": "d", "formats": ["csv"], "output_prefix": "p"})
    with pytest.raises(ValidationError, match="fps"):
        ExportDataset.model_validate(
            {"export_id": "e", "dataset_id": "d", "formats": ["hdf5"], "fps": 0, "output_prefix": "p"}
        )


def test_the_embedded_broker_is_a_sqlite_file_in_the_data_dir(tmp_path: Path) -> None:
    url = default_broker_url(tmp_path)
    assert url.startswith("sqla+sqlite:////") and url.endswith("/queue.sqlite")
