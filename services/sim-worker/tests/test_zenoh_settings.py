"""A Zenoh configuration file under our settings: its tuning kept, our mode and endpoints over it, bad files
refused with their name."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import zenoh
from pydantic import ValidationError

from vrx_sim.worker.settings import ZenohSettings

TUNED = '{ mode: "client", transport: { link: { tx: { queue: { size: { data: 16 } } } } } }  // JSON5'


def test_a_config_file_is_the_start_and_our_settings_go_over_it(tmp_path: Path) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text(TUNED)
    conf = ZenohSettings(config_file=path, listen=["tcp/127.0.0.1:0"]).config()
    assert json.loads(conf.get_json("transport/link/tx/queue/size/data")) == 16  # the file's tuning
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
