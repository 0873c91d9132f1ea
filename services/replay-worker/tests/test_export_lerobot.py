"""The LeRobot v3.0 export, read back with lerobot's own LeRobotDataset and trained on with lerobot-train."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from vrx_replay.episode import EpisodeData
from vrx_replay.exporters import DatasetSpec, ExportError, make_exporter
from vrx_replay.exporters._lerobot_rlds_planes import depth_to_mm
from vrx_replay.exporters.lerobot import (
    depth_key,
    image_key,
    policy_input_features,
    segmentation_key,
    split_ranges,
)
from vrx_replay.testing import synthetic_episode

SPEC = DatasetSpec(
    name="vrx/stack-demo",
    robot="panda",
    fps=30.0,
    cameras=("front", "wrist"),
    modalities=("rgb", "depth", "segmentation"),
)
SIZE = (32, 24)  # width, height: even, as yuv420p video needs
PSNR_MIN_DB = 30.0


def episodes(spec: DatasetSpec = SPEC) -> list[tuple[EpisodeData, str]]:
    return [
        (synthetic_episode(n_frames=6 + seed, cameras=spec.cameras, size=SIZE, seed=seed, success=seed != 1), split)
        for seed, split in ((0, "train"), (1, "validation"), (2, "train"))
    ]


def export(out_dir: Path, items: list[tuple[EpisodeData, str]], spec: DatasetSpec = SPEC) -> list[str]:
    exporter = make_exporter("lerobot", out_dir, spec)
    for episode, split in items:
        exporter.add_episode(episode, split)
    return exporter.finish()


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0**2 / mse)


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[tuple[EpisodeData, str]], list[str]]:
    root = tmp_path_factory.mktemp("lerobot") / "export"
    items = episodes()
    files = export(root, items)
    return root, items, files


def test_frames_read_back_with_lerobot(exported: tuple[Path, list[tuple[EpisodeData, str]], list[str]]) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, items, files = exported
    ds = LeRobotDataset(SPEC.name, root=root)  # the default video backend (torchcodec)
    assert ds.num_episodes == len(items)
    assert ds.num_frames == sum(len(ep) for ep, _ in items) == len(ds)
    assert ds.fps == 30
    assert sorted(files) == sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())
    assert "meta/info.json" in files
    index = 0
    for episode_index, (episode, _split) in enumerate(items):
        worst_psnr = float("inf")
        for k in range(len(episode)):
            item = ds[index]
            index += 1
            assert int(item["episode_index"]) == episode_index
            assert int(item["frame_index"]) == k
            assert item["task"] == episode.instruction
            np.testing.assert_array_equal(item["observation.state"].numpy(), episode.state[k])
            np.testing.assert_array_equal(item["action"].numpy(), episode.action[k])
            for camera in SPEC.cameras:
                cam = episode.cameras[camera]
                assert cam.rgb is not None and cam.depth is not None and cam.segmentation is not None
                rgb = (item[image_key(camera)].numpy().transpose(1, 2, 0) * 255.0).round()
                worst_psnr = min(worst_psnr, psnr(rgb, cam.rgb[k]))
                depth = item[depth_key(camera)].numpy()
                assert depth.shape == (1, SIZE[1], SIZE[0])
                np.testing.assert_array_equal(depth[0], np.rint(cam.depth[k] * 1000.0).astype(np.int64))
                assert depth[0, 0, 0] == 0  # nothing hit stays 0
                np.testing.assert_array_equal(item[segmentation_key(camera)].numpy()[0], cam.segmentation[k] + 1)
        assert worst_psnr >= PSNR_MIN_DB, f"episode {episode_index}: RGB PSNR {worst_psnr:.1f} dB"


def test_episode_metadata_and_splits(exported: tuple[Path, list[tuple[EpisodeData, str]], list[str]]) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    root, items, _files = exported
    meta = LeRobotDatasetMetadata(SPEC.name, root=root)
    assert meta.total_episodes == len(items)
    assert meta.info["splits"] == {"train": "0:1,2:3", "validation": "1:2"}
    assert meta.robot_type == "panda"
    rows = sorted(
        (
            row
            for path in sorted((root / "meta" / "episodes").rglob("*.parquet"))
            for row in pq.read_table(path).to_pylist()
        ),
        key=lambda row: row["episode_index"],
    )
    for row, (episode, split) in zip(rows, items, strict=True):
        assert row["length"] == len(episode)
        assert row["episode_id"] == episode.episode_id
        assert row["operator_id"] == episode.operator_id
        assert row["campaign_id"] == episode.campaign_id
        assert row["success"] == episode.success
        assert row["seed"] == episode.seed
        assert row["split"] == split
        assert row["tasks"] == [episode.instruction]
    depth = meta.features[depth_key("front")]
    assert depth["dtype"] == "image" and depth["info"]["depth_unit"] == "mm"
    all_mm = np.concatenate([depth_to_mm(ep.cameras["front"].depth).ravel() for ep, _ in items])  # type: ignore[arg-type]
    stats = meta.stats[depth_key("front")]
    assert float(stats["min"].ravel()[0]) == float(all_mm.min()) == 0.0
    assert float(stats["max"].ravel()[0]) == float(all_mm.max())
    assert float(stats["mean"].ravel()[0]) == pytest.approx(float(all_mm.mean()), rel=1e-9)


def test_split_ranges_are_lerobot_ranges() -> None:
    assert split_ranges(["train"] * 3 + ["validation"] * 2) == {"train": "0:3", "validation": "3:5"}
    assert split_ranges(["validation", "train", "train", "validation"]) == {"validation": "0:1,3:4", "train": "1:3"}


def digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_same_episodes_give_the_same_bytes(tmp_path: Path) -> None:
    spec = replace(SPEC, cameras=("front",), modalities=("rgb", "depth"))
    items = episodes(spec)[:2]
    export(tmp_path / "a", items, spec)
    export(tmp_path / "b", items, spec)
    assert digest(tmp_path / "a") == digest(tmp_path / "b")


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"robot": "ur5"}, "robot"),
        ({"fps": 15.0}, "fps"),
        ({"cameras": {}}, "cameras"),
    ],
)
def test_episodes_that_disagree_with_the_spec_are_refused(
    tmp_path: Path, change: dict[str, object], message: str
) -> None:
    episode = replace(synthetic_episode(n_frames=4, cameras=SPEC.cameras, size=SIZE), **change)  # type: ignore[arg-type]
    exporter = make_exporter("lerobot", tmp_path / "x", SPEC)
    with pytest.raises(ExportError, match=message):
        exporter.add_episode(episode, "train")


def test_a_second_layout_is_refused(tmp_path: Path) -> None:
    spec = replace(SPEC, cameras=("front",), modalities=("rgb",))
    exporter = make_exporter("lerobot", tmp_path / "x", spec)
    exporter.add_episode(synthetic_episode(n_frames=4, cameras=spec.cameras, size=SIZE), "train")
    with pytest.raises(ExportError, match="image_sizes"):
        exporter.add_episode(synthetic_episode(n_frames=4, cameras=spec.cameras, size=(16, 12), seed=1), "train")


def test_a_fractional_rate_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ExportError, match="integer frame rate"):
        make_exporter("lerobot", tmp_path / "x", replace(SPEC, fps=29.97))


def test_encode_cost_per_frame(tmp_path: Path) -> None:
    """Measures what the LeRobot writer costs per 256x256 frame (one camera, RGB and RGB-D, lerobot already
    imported) and prints it as one JSON line; the export benchmark (vrobotix bench replay) holds the goal."""
    import lerobot.datasets.lerobot_dataset  # noqa: F401  (the import is not a per-frame cost)

    costs = {}
    for modalities in (("rgb",), ("rgb", "depth")):
        spec = DatasetSpec(name="vrx/bench", robot="panda", fps=30.0, cameras=("front",), modalities=modalities)
        episode = synthetic_episode(n_frames=90, cameras=spec.cameras, size=(256, 256), modalities=modalities)
        start = time.perf_counter()
        export(tmp_path / "-".join(modalities), [(episode, "train")], spec)
        costs["_".join(modalities)] = round(1000.0 * (time.perf_counter() - start) / len(episode), 2)
    print(json.dumps({"lerobot_write_ms_per_frame": costs, "size": "256x256", "frames": 90, "codec": "h264"}))
    assert all(cost > 0.0 for cost in costs.values())


def test_lerobot_train_runs_on_the_export(
    exported: tuple[Path, list[tuple[EpisodeData, str]], list[str]], tmp_path: Path
) -> None:
    root, _items, _files = exported
    config = {
        "dataset": {"repo_id": SPEC.name, "root": str(root)},
        "policy": {
            "type": "act",
            "device": "cpu",
            "push_to_hub": False,
            "pretrained_backbone_weights": None,
            "dim_model": 32,
            "dim_feedforward": 64,
            "n_heads": 2,
            "n_encoder_layers": 1,
            "n_decoder_layers": 1,
            "latent_dim": 8,
            "chunk_size": 4,
            "n_action_steps": 4,
            "use_vae": False,
            "input_features": policy_input_features(root),
            "output_features": {"action": {"type": "ACTION", "shape": [8]}},
        },
        "output_dir": str(tmp_path / "train"),
        "batch_size": 2,
        "steps": 2,
        "num_workers": 0,
        "save_freq": 2,
        "log_freq": 1,
        "wandb": {"enable": False},
    }
    config_path = tmp_path / "train.json"
    config_path.write_text(json.dumps(config))
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"}
    result = subprocess.run(
        [sys.executable, "-m", "lerobot.scripts.lerobot_train", f"--config_path={config_path}"],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        check=False,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    checkpoint = tmp_path / "train" / "checkpoints" / "000002" / "pretrained_model"
    assert (checkpoint / "model.safetensors").stat().st_size > 0
    assert json.loads((checkpoint / "config.json").read_text())["type"] == "act"
