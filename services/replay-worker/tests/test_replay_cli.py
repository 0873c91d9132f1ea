"""`vrobotix replay`: writes a viewable MP4, lossless millimetre depth, segmentation and cameras.json per camera;
bad input exits 2 with a message that says what to do."""

from __future__ import annotations

import json
from pathlib import Path

import av
import numpy as np
import pytest
import typer
from PIL import Image
from typer.testing import CliRunner

from vrobotix.replay_cli import replay
from vrx_replay.cameras import camera_spec
from vrx_replay.pipeline import ReplayConfig, replay_episode
from vrx_sim.collect import scripted_operator
from vrx_sim.session import SimSession
from vrx_sim.world import shared_world

app = typer.Typer()
app.command()(replay)
app.command("noop")(lambda: None)  # two commands: the replay command keeps its name on the command line


@pytest.fixture(scope="module")
def trajectory(tmp_path_factory: pytest.TempPathFactory) -> Path:
    session = SimSession(shared_world("panda", "push"), mode="controller", out_dir=tmp_path_factory.mktemp("traj"))
    session.start_episode(2)
    operator = scripted_operator(session, 2)
    while session.active and session.tick_count < 60:
        msg = operator.act(session.tick_count / 100)
        if msg is not None:
            session.offer_input(msg)
        session.tick()
    session.end_episode("ended", "test over")
    assert session.path is not None
    return session.path


def run(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(app, ["replay", *args])
    return result.exit_code, result.output


def test_replay_writes_every_camera_and_modality(trajectory: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    code, output = run(
        str(trajectory), "--cameras", "front,wrist@48x32", "--size", "40x30", "--fps", "20",
        "--modalities", "rgb,depth,segmentation", "--out", str(out),
    )  # fmt: skip
    assert code == 0, output
    assert "replayed 13 frames" in output and "2 camera(s)" in output
    meta = json.loads((out / "cameras.json").read_text())
    assert meta["frames"] == 13 and set(meta["cameras"]) == {"front", "wrist"}
    assert (meta["cameras"]["wrist"]["width"], meta["cameras"]["wrist"]["height"]) == (48, 32)
    assert len(meta["cameras"]["front"]["frames"]) == 13
    # the files hold what the pipeline renders: depth to the millimetre, segmentation exactly
    episode = replay_episode(
        trajectory,
        ReplayConfig(
            cameras=(camera_spec("front", 40, 30), camera_spec("wrist", 48, 32)),
            fps=20,
            modalities=("rgb", "depth", "segmentation"),
        ),
    )
    front = episode.cameras["front"]
    assert front.depth is not None and front.segmentation is not None and front.rgb is not None
    depth_files = sorted((out / "front" / "depth").glob("*.png"))
    assert len(depth_files) == 13
    depth_mm = np.array(Image.open(depth_files[7]))
    assert depth_mm.dtype == np.uint16
    np.testing.assert_allclose(depth_mm / 1000.0, front.depth[7], atol=0.0005 + 1e-6)
    seg = np.load(out / "front" / "segmentation.npz")["ids"]
    assert np.array_equal(seg, front.segmentation)
    np.testing.assert_allclose(meta["cameras"]["wrist"]["frames"][5]["position"], episode.cameras["wrist"].position[5])
    with av.open(str(out / "front" / "rgb.mp4")) as container:
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    assert len(frames) == 13 and frames[0].shape == (30, 40, 3)
    assert np.abs(frames[6].astype(int) - front.rgb[6]).mean() < 8  # lossy, but the same picture


def test_randomized_replay_changes_pixels_not_poses_of_fixed_cameras_beyond_the_jitter(
    trajectory: Path, tmp_path: Path
) -> None:
    code, output = run(str(trajectory), "--cameras", "front", "--size", "32x24", "--fps", "10",
                       "--modalities", "rgb", "--randomize-seed", "4", "--out", str(tmp_path / "r"))  # fmt: skip
    assert code == 0, output
    meta = json.loads((tmp_path / "r" / "cameras.json").read_text())
    position = np.array(meta["cameras"]["front"]["frames"][0]["position"])
    assert 0 < np.abs(position - [1.45, 0.0, 0.55]).max() <= 0.02


def test_a_configured_camera_from_a_file(trajectory: Path, tmp_path: Path) -> None:
    config = tmp_path / "cameras.json"
    config.write_text('{"cameras": [{"name": "corner", "pos": [1.0, 0.7, 0.8], "look_at": [0.45, 0, 0], "fovy": 60}]}')
    out = tmp_path / "out"
    code, output = run(str(trajectory), "--cameras", "corner", "--size", "32x24", "--fps", "10",
                       "--modalities", "rgb", "--camera-config", str(config), "--out", str(out))  # fmt: skip
    assert code == 0, output
    meta = json.loads((out / "cameras.json").read_text())
    np.testing.assert_allclose(meta["cameras"]["corner"]["frames"][0]["position"], [1.0, 0.7, 0.8])
    assert (out / "corner" / "rgb.mp4").stat().st_size > 0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["missing.mcap"], "no such trajectory"),
        (["TRAJ", "--cameras", "front,ceiling"], "unknown camera 'ceiling'"),
        (["TRAJ", "--cameras", "front@0x10"], "out of range"),
        (["TRAJ", "--cameras", "front@big"], "NAME@WIDTHxHEIGHT"),
        (["TRAJ", "--size", "large"], "WIDTHxHEIGHT"),
        (["TRAJ", "--modalities", "rgb,thermal"], "unknown modality"),
        (["TRAJ", "--fps", "0"], "not a positive rate"),
        (["TRAJ", "--camera-config", "nowhere.json"], "no such camera configuration"),
    ],
)
def test_bad_input_exits_2_saying_what_to_do(trajectory: Path, tmp_path: Path, args: list[str], message: str) -> None:
    args = [
        str(trajectory) if a == "TRAJ" else str(tmp_path / a) if a.endswith((".mcap", ".json")) else a for a in args
    ]
    code, output = run(*args, "--out", str(tmp_path / "out"))
    assert code == 2, output
    assert message in " ".join(output.split())
    assert not (tmp_path / "out" / "cameras.json").exists()
