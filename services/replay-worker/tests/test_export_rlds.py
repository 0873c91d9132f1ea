"""The RLDS (Open X-Embodiment) export, read back with tensorflow-datasets' builder_from_directory (in a process of
its own: TensorFlow and MuJoCo's EGL renderer cannot share one)."""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from vrx_replay.episode import EpisodeData
from vrx_replay.exporters import DatasetSpec, ExportError, make_exporter
from vrx_replay.exporters._lerobot_rlds_planes import depth_to_mm
from vrx_replay.exporters.rlds import dataset_dir, dataset_name
from vrx_replay.testing import synthetic_episode

SPEC = DatasetSpec(
    name="vrx/stack-demo",
    robot="panda",
    fps=30.0,
    cameras=("front", "wrist"),
    modalities=("rgb", "depth", "segmentation"),
)
SIZE = (16, 12)


def episodes(spec: DatasetSpec = SPEC) -> list[tuple[EpisodeData, str]]:
    items = []
    for seed, split in ((0, "train"), (1, "validation"), (2, "train")):
        ep = synthetic_episode(n_frames=4 + seed, cameras=spec.cameras, size=SIZE, seed=seed, success=seed != 1)
        items.append((replace(ep, interrupted=seed == 2), split))
    return items


def export(out_dir: Path, items: list[tuple[EpisodeData, str]], spec: DatasetSpec = SPEC) -> list[str]:
    exporter = make_exporter("rlds", out_dir, spec)
    for episode, split in items:
        exporter.add_episode(episode, split)
    return exporter.finish()


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[tuple[EpisodeData, str]], list[str]]:
    root = tmp_path_factory.mktemp("rlds") / "export"
    items = episodes()
    return root, items, export(root, items)


# TensorFlow cannot share a process with MuJoCo's EGL renderer (both carry LLVM), and other tests of this
# session render: the dataset is read back with tfds in a process of its own, and handed back pickled.
READER = """
import os, pickle, sys
out = os.fdopen(os.dup(1), "wb"); os.dup2(2, 1)
import tensorflow_datasets as tfds
builder = tfds.builder_from_directory(sys.argv[1])
info = {
    "name": builder.info.name,
    "splits": {name: split.num_examples for name, split in builder.info.splits.items()},
    "observation": {k: tuple(v.shape) for k, v in builder.info.features["steps"]["observation"].items()},
    "metadata": dict(builder.info.metadata or {}),
}
splits = {}
for name in info["splits"]:
    splits[name] = [
        {"steps": list(episode["steps"]), "episode_metadata": episode["episode_metadata"]}
        for episode in tfds.as_numpy(builder.as_dataset(split=name))
    ]
pickle.dump({"info": info, "splits": splits}, out)
out.flush()
"""


def read_back(root: Path, spec: DatasetSpec = SPEC) -> dict[str, Any]:
    env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "2"}
    result = subprocess.run(
        [sys.executable, "-c", READER, str(dataset_dir(root, spec))], capture_output=True, env=env, timeout=300
    )
    assert result.returncode == 0, result.stderr.decode()[-3000:]
    return pickle.loads(result.stdout)  # type: ignore[no-any-return]


@pytest.fixture(scope="module")
def read(exported: tuple[Path, list[tuple[EpisodeData, str]], list[str]]) -> dict[str, Any]:
    return read_back(exported[0])


def test_split_sizes_and_features(
    exported: tuple[Path, list[tuple[EpisodeData, str]], list[str]], read: dict[str, Any]
) -> None:
    root, items, files = exported
    assert sorted(files) == sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())
    info = read["info"]
    assert info["name"] == dataset_name(SPEC) == "stack_demo"
    for split in ("train", "validation"):
        assert info["splits"][split] == len(read["splits"][split]) == sum(1 for _, s in items if s == split)
    observation = info["observation"]
    assert set(observation) == {
        "image",
        "wrist_image",
        "depth",
        "wrist_depth",
        "segmentation",
        "wrist_segmentation",
        "state",
    }
    assert observation["image"] == (SIZE[1], SIZE[0], 3)
    assert observation["depth"] == (SIZE[1], SIZE[0], 1)
    assert info["metadata"]["depth_unit"] == "mm"


@pytest.mark.parametrize("split", ["train", "validation"])
def test_steps_read_back_exactly(
    exported: tuple[Path, list[tuple[EpisodeData, str]], list[str]], read: dict[str, Any], split: str
) -> None:
    _root, items, _files = exported
    want = [ep for ep, s in items if s == split]
    got = read["splits"][split]
    assert len(got) == len(want)
    for record, episode in zip(got, want, strict=True):
        steps = record["steps"]
        assert len(steps) == len(episode)
        meta = record["episode_metadata"]
        assert meta["episode_id"].decode() == episode.episode_id
        assert meta["operator_id"].decode() == episode.operator_id
        assert meta["campaign_id"].decode() == episode.campaign_id
        assert meta["file_path"].decode().endswith(episode.episode_id)
        assert bool(meta["success"]) == episode.success
        assert int(meta["seed"]) == episode.seed
        for k, step in enumerate(steps):
            obs = step["observation"]
            np.testing.assert_array_equal(obs["state"], episode.state[k])
            np.testing.assert_array_equal(step["action"], episode.action[k])
            assert step["reward"] == episode.reward[k]
            assert step["discount"] == 1.0
            assert step["language_instruction"].decode() == episode.instruction
            assert bool(step["is_first"]) == (k == 0)
            assert bool(step["is_last"]) == (k == len(episode) - 1)
            assert bool(step["is_terminal"]) == (k == len(episode) - 1 and not episode.interrupted)
            for camera, prefix in (("front", ""), ("wrist", "wrist_")):
                cam = episode.cameras[camera]
                assert cam.rgb is not None and cam.depth is not None and cam.segmentation is not None
                np.testing.assert_array_equal(obs[f"{prefix}image"], cam.rgb[k])
                assert obs[f"{prefix}depth"].dtype == np.uint16
                np.testing.assert_array_equal(obs[f"{prefix}depth"][..., 0], np.rint(cam.depth[k] * 1000.0))
                np.testing.assert_array_equal(obs[f"{prefix}segmentation"][..., 0], cam.segmentation[k] + 1)


def test_export_beside_the_egl_renderer(tmp_path: Path) -> None:
    """The replay worker renders with MuJoCo (EGL) and exports in one process: the RLDS export works there (its
    TensorFlow runs in a writer process), and a split with no episode does not exist."""
    import mujoco

    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom type='sphere' size='.1'/></worldbody></mujoco>")
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    with mujoco.Renderer(model, 32, 32) as renderer:
        renderer.update_scene(data)
        assert renderer.render().shape == (32, 32, 3)
        items = [item for item in episodes() if item[1] == "train"]
        export(tmp_path, items)
    got = read_back(tmp_path)
    assert got["info"]["splits"] == {"train": len(items)}
    np.testing.assert_array_equal(got["splits"]["train"][0]["steps"][0]["observation"]["state"], items[0][0].state[0])


def digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_same_episodes_give_the_same_bytes(tmp_path: Path) -> None:
    items = episodes()[:2]
    export(tmp_path / "a", items)
    export(tmp_path / "b", items)
    assert digest(tmp_path / "a") == digest(tmp_path / "b")


def test_depth_is_the_lerobot_plane(
    exported: tuple[Path, list[tuple[EpisodeData, str]], list[str]], read: dict[str, Any]
) -> None:
    root, items, _files = exported
    episode = items[0][0]
    assert episode.cameras["front"].depth is not None
    first = read["splits"]["train"][0]["steps"][0]["observation"]["depth"][..., 0]
    np.testing.assert_array_equal(first, depth_to_mm(episode.cameras["front"].depth[0]))
    info = json.loads((dataset_dir(root, SPEC) / "dataset_info.json").read_text())
    assert info["name"] == "stack_demo"


@pytest.mark.parametrize(
    ("change", "message"),
    [({"robot": "ur5"}, "robot"), ({"fps": 15.0}, "fps"), ({"cameras": {}}, "cameras")],
)
def test_episodes_that_disagree_with_the_spec_are_refused(
    tmp_path: Path, change: dict[str, object], message: str
) -> None:
    episode = replace(synthetic_episode(n_frames=3, cameras=SPEC.cameras, size=SIZE), **change)  # type: ignore[arg-type]
    exporter = make_exporter("rlds", tmp_path, SPEC)
    with pytest.raises(ExportError, match=message):
        exporter.add_episode(episode, "train")


def test_an_unknown_split_is_refused(tmp_path: Path) -> None:
    exporter = make_exporter("rlds", tmp_path, SPEC)
    with pytest.raises(ExportError, match="split"):
        exporter.add_episode(synthetic_episode(n_frames=3, cameras=SPEC.cameras, size=SIZE), "test")
