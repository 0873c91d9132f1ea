"""`vrobotix export` as a user types it: a folder of collected trajectories becomes datasets in several formats,
each published with its manifest, readable with the consumers' own libraries; bad input exits 2 and says why."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import h5py
import pytest
from rosbags.rosbag2 import Reader

from vrx_sim.collect import collect

READER = """
import json, sys
from pathlib import Path
import tensorflow_datasets as tfds
from lerobot.datasets.lerobot_dataset import LeRobotDataset
out = Path(sys.argv[1])
[info] = (out / "rlds").rglob("dataset_info.json")
builder = tfds.builder_from_directory(str(info.parent))
steps = sum(len(list(ep["steps"])) for split in builder.info.splits for ep in builder.as_dataset(split=split))
dataset = LeRobotDataset("push", root=out / "lerobot")
frame = dataset[0]
print(json.dumps({"episodes": dataset.num_episodes, "rlds_steps": steps, "lerobot_frames": dataset.num_frames,
                  "image_shape": list(frame["observation.images.front"].shape), "task": frame["task"]}))
"""


def vrobotix(*args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "vrobotix", *args], capture_output=True, text=True, timeout=timeout, check=False
    )


@pytest.fixture(scope="module")
def collected(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("push")
    runs = list(collect("push", "controller", 2, 0, out))
    assert all(r.success for r in runs)
    return out


def test_export_writes_every_format_with_its_manifest(tmp_path: Path, collected: Path) -> None:
    out = tmp_path / "exports"
    run = vrobotix(
        "export", str(collected), "--format", "hdf5,rosbag,rlds,lerobot", "--out", str(out),
        "--size", "48x32", "--fps", "10", "--cameras", "front,wrist", "--validation", "0.5", "--seed", "1",
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout.strip().splitlines()[-1])
    assert summary["episodes"] == 2 and sum(summary["splits"].values()) == 2
    for fmt in ("hdf5", "rosbag", "rlds", "lerobot"):
        manifest = json.loads((out / fmt / "MANIFEST.json").read_text())
        assert manifest["meta"]["episodes"] == 2
        assert all((out / fmt / f["path"]).stat().st_size == f["size_bytes"] for f in manifest["files"])

    [h5] = (out / "hdf5").glob("*.hdf5")
    with h5py.File(h5, "r") as f:
        demos = sorted(f["data"].keys())
        assert len(demos) == 2
        demo = f["data"][demos[0]]
        n = demo.attrs["num_samples"]
        assert demo["obs"]["front_image"].shape == (n, 32, 48, 3)
        assert demo["obs"]["wrist_depth"].shape[:3] == (n, 32, 48)
        episode_s = n / 10.0
        assert 2.0 < episode_s < 30.0  # a push episode of a few seconds, at 10 Hz
        total = sum(int(f["data"][d].attrs["num_samples"]) for d in demos)
        masks = {k: {m.decode() for m in f["mask"][k][:]} for k in f["mask"]}
        assert set().union(*masks.values()) == set(demos)

    bags = [p.parent for p in (out / "rosbag").rglob("metadata.yaml")]
    assert len(bags) == 2
    with Reader(bags[0]) as reader:
        topics = {c.topic: c.msgcount for c in reader.connections}
    assert topics["/front/image_raw"] == topics["/joint_states"] > 0

    # TensorFlow and lerobot are read in a child: TensorFlow loaded into this process would crash the CPU
    # renderer of later tests (their LLVM and Mesa's llvmpipe clash).
    read = subprocess.run([sys.executable, "-c", READER, str(out)], capture_output=True, text=True, timeout=300)
    assert read.returncode == 0, read.stderr[-3000:]
    back = json.loads(read.stdout.strip().splitlines()[-1])
    assert back["episodes"] == 2 and back["rlds_steps"] == back["lerobot_frames"] == total  # the same frames
    assert back["image_shape"] == [3, 32, 48]
    assert back["task"] == "push the red cube into the green target zone"


def test_export_refuses_bad_input_with_a_reason(tmp_path: Path, collected: Path) -> None:
    run = vrobotix("export", str(tmp_path / "nowhere"), "--format", "hdf5")
    assert run.returncode == 2 and "neither a trajectory file nor a folder" in run.stderr
    run = vrobotix("export", str(collected), "--format", "csv", "--out", str(tmp_path / "o"))
    assert run.returncode == 2 and "unknown export format" in run.stderr
    run = vrobotix("export", str(collected), "--format", "hdf5", "--size", "big", "--out", str(tmp_path / "o"))
    assert run.returncode == 2 and "WIDTHxHEIGHT" in run.stderr
    run = vrobotix("export", str(collected), "--cameras", "ceiling", "--out", str(tmp_path / "o"))
    assert run.returncode == 2 and "ceiling" in run.stderr
