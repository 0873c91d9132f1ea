"""A Zenoh configuration file under our settings: its tuning kept, our mode and endpoints over it, bad files
refused with their name."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import zenoh
from pydantic import ValidationError

from vrx_sim.worker.settings import DATA_QUEUE_BATCHES, DATA_QUEUE_KEY, ZenohSettings

TUNED = '{ mode: "client", transport: { link: { tx: { queue: { size: { data: 5 } } } } } }  // JSON5'


def test_the_data_queue_is_deeper_than_zenohs_unless_a_file_sets_it(tmp_path: Path) -> None:
    default = json.loads(zenoh.Config().get_json(DATA_QUEUE_KEY))
    assert default < DATA_QUEUE_BATCHES  # ours is deeper than Zenoh's own
    assert json.loads(ZenohSettings().config().get_json(DATA_QUEUE_KEY)) == DATA_QUEUE_BATCHES
    other = tmp_path / "tls.json5"  # a file about something else keeps our depth
    other.write_text("{ transport: { link: { tx: { batch_size: 32768 } } } }")
    conf = ZenohSettings(config_file=other).config()
    assert json.loads(conf.get_json(DATA_QUEUE_KEY)) == DATA_QUEUE_BATCHES
    assert json.loads(conf.get_json("transport/link/tx/batch_size")) == 32768


def test_a_config_file_is_the_start_and_our_settings_go_over_it(tmp_path: Path) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text(TUNED)
    conf = ZenohSettings(config_file=path, listen=["tcp/127.0.0.1:0"]).config()
    assert json.loads(conf.get_json(DATA_QUEUE_KEY)) == 5  # the file's tuning
    assert json.loads(conf.get_json("mode")) == "peer"  # ours, over the file's "client"
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    session = zenoh.open(conf)  # Zenoh takes it
    session.close()  # type: ignore[no-untyped-call]


def test_a_bad_config_file_is_refused_with_its_name(tmp_path: Path) -> None:
    with pytest.raises(ValidationError, match="config_file"):
        ZenohSettings(config_file=tmp_path / "missing.json5")
    for text in ("{ transport: ", '{ transport: { link: { tx: { queue: { size: { data: "many" } } } } } }'):
        path = tmp_path / "bad.json5"
        path.write_text(text)
        with pytest.raises(ValueError, match=r"bad\.json5 cannot be used"):
            ZenohSettings(config_file=path).config()


def test_the_environment_names_the_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text(TUNED)
    monkeypatch.setenv("VRX_ZENOH_CONFIG_FILE", str(path))
    assert ZenohSettings().config_file == path
    monkeypatch.setenv("VRX_ZENOH_CONFIG_FILE", "")  # left blank (as compose files do): no file
    assert ZenohSettings().config_file is None
