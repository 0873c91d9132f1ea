"""The robomimic HDF5 export, read back the way robomimic reads it (h5py: data/demo_<i> sorted by index,
mask/<split> demo names, env_args as JSON, model_file compiled by MuJoCo)."""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import replace
from pathlib import Path

import h5py
import mujoco
import numpy as np
import pytest

from vrx_replay.episode import EpisodeData, optical_from_mujoco
from vrx_replay.exporters import DatasetSpec, ExportError, make_exporter
from vrx_replay.testing import synthetic_episode

# A real scene for the synthetic bodies (link0, link1, hand, cube): the cube is a loose object (free joint).
SCENE_XML = """<mujoco model="synthetic-scene">
  <worldbody>
    <body name="link0"><geom type="cylinder" size="0.06 0.05"/>
      <body name="link1" pos="0 0 0.1"><joint name="joint1" axis="0 0 1"/><geom type="capsule" size="0.05 0.1"/>
        <body name="hand" pos="0 0 0.2"><geom type="box" size="0.02 0.06 0.02"/></body>
      </body>
    </body>
    <body name="cube" pos="0.5 0 0.02"><freejoint name="cube_joint"/><geom type="box" size="0.02 0.02 0.02"/></body>
  </worldbody>
</mujoco>"""

SPEC = DatasetSpec(name="stack-demo", robot="panda", fps=30.0, cameras=("front", "wrist"))


def episodes() -> list[tuple[EpisodeData, str]]:
    out = []
    for seed, split in ((0, "train"), (1, "validation"), (2, "train")):
        ep = synthetic_episode(n_frames=6 + seed, cameras=SPEC.cameras, size=(16, 12), seed=seed, success=seed != 1)
        out.append((replace(ep, model_xml=SCENE_XML), split))
    return out


def export(out_dir: Path, items: list[tuple[EpisodeData, str]], spec: DatasetSpec = SPEC) -> list[str]:
    exporter = make_exporter("hdf5", out_dir, spec)
    for episode, split in items:
        exporter.add_episode(episode, split)
    return exporter.finish()


def open_as_robomimic(path: Path) -> h5py.File:
    """robomimic's SequenceDataset opens its file this way (single-writer-multiple-reader mode)."""
    return h5py.File(path, "r", swmr=True, libver="latest")


def sorted_demos(f: h5py.File) -> list[str]:
    """robomimic's order: demo names sorted by their integer suffix."""
    names = list(f["data"].keys())
    return sorted(names, key=lambda name: int(name[5:]))


def xyzw(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def test_demos_read_back_as_robomimic_reads_them(tmp_path: Path) -> None:
    items = episodes()
    files = export(tmp_path, items)
    assert files == ["stack-demo.hdf5"]
    with open_as_robomimic(tmp_path / files[0]) as f:
        demos = sorted_demos(f)
        assert demos == ["demo_0", "demo_1", "demo_2"]
        assert f["data"].attrs["total"] == sum(len(ep) for ep, _ in items)
        masks = {key: [e.decode("utf-8") for e in np.array(f[f"mask/{key}"][:])] for key in ("train", "valid")}
        assert masks == {"train": ["demo_0", "demo_2"], "valid": ["demo_1"]}
        for name, (ep, split) in zip(demos, items, strict=True):
            demo = f[f"data/{name}"]
            assert demo.attrs["num_samples"] == len(ep)
            assert demo.attrs["episode_id"] == ep.episode_id
            assert demo.attrs["operator_id"] == ep.operator_id
            assert bool(demo.attrs["success"]) is ep.success
            assert demo.attrs["split"] == split
            assert json.loads(demo.attrs["header"]) == ep.header
            states = demo["states"][:]
            assert states.shape == (len(ep), 1 + ep.qpos.shape[1] + ep.qvel.shape[1])
            np.testing.assert_array_equal(states[:, 0], ep.timestamps)
            np.testing.assert_array_equal(states[:, 1 : 1 + ep.qpos.shape[1]], ep.qpos)
            np.testing.assert_array_equal(states[:, 1 + ep.qpos.shape[1] :], ep.qvel)
            np.testing.assert_array_equal(demo["actions"][:], ep.action)
            np.testing.assert_array_equal(demo["rewards"][:], ep.reward)
            assert demo["dones"][:].tolist() == [0] * (len(ep) - 1) + [1]
            model = mujoco.MjModel.from_xml_string(demo.attrs["model_file"])
            assert model.nbody == 5  # world + the four bodies


def test_observations_hold_the_episode_values(tmp_path: Path) -> None:
    items = episodes()
    files = export(tmp_path, items)
    ep = items[1][0]
    with open_as_robomimic(tmp_path / files[0]) as f:
        obs = f["data/demo_1/obs"]
        arm = [ep.joint_names.index(n) for n in ep.state_names[:-1]]
        np.testing.assert_array_equal(obs["robot0_joint_pos"][:], ep.joint_position[:, arm])
        np.testing.assert_array_equal(obs["robot0_joint_vel"][:], ep.joint_velocity[:, arm])
        np.testing.assert_array_equal(obs["robot0_gripper_qpos"][:], ep.joint_position[:, 7:])
        np.testing.assert_array_equal(obs["robot0_eef_pos"][:], ep.ee_pose[:, :3])
        np.testing.assert_array_equal(obs["robot0_eef_quat"][:], xyzw(ep.ee_pose[:, 3:]))
        cube = ep.body_names.index("cube")
        np.testing.assert_array_equal(obs["cube_pos"][:], ep.body_pose[:, cube, :3])
        np.testing.assert_array_equal(obs["cube_quat"][:], xyzw(ep.body_pose[:, cube, 3:]))
        assert "link1_pos" not in obs  # robot links are not objects
        np.testing.assert_array_equal(obs["object"][:], np.concatenate([obs["cube_pos"][:], obs["cube_quat"][:]], 1))
        for cam in SPEC.cameras:
            frames = ep.cameras[cam]
            image = obs[f"{cam}_image"]
            assert image.dtype == np.uint8 and image.chunks == (1, 12, 16, 3) and image.compression == "gzip"
            assert image[:].tobytes() == frames.rgb.tobytes()  # type: ignore[union-attr]
            depth = obs[f"{cam}_depth"]
            assert depth.dtype == np.float32 and depth.shape == (len(ep), 12, 16, 1)
            np.testing.assert_array_equal(depth[:][..., 0], frames.depth)
            np.testing.assert_array_equal(obs[f"{cam}_cam_pos"][:], frames.position)
            np.testing.assert_array_equal(obs[f"{cam}_cam_quat"][:], xyzw(optical_from_mujoco(frames.quaternion)))
        env = json.loads(f["data"].attrs["env_args"])
        assert env["env_name"] == "stack"
        kwargs = env["env_kwargs"]
        assert kwargs["robots"] == ["panda"] and kwargs["control_modes"] == ["controller"]
        assert kwargs["camera_names"] == ["front", "wrist"] and kwargs["camera_heights"] == [12, 12]
        assert kwargs["camera_intrinsics"]["front"]["fx"] == ep.cameras["front"].intrinsics.fx
        assert kwargs["fps"] == 30.0


def test_next_obs_is_obs_one_frame_later(tmp_path: Path) -> None:
    files = export(tmp_path, episodes()[:1])
    with open_as_robomimic(tmp_path / files[0]) as f:
        demo = f["data/demo_0"]
        assert set(demo["next_obs"].keys()) == set(demo["obs"].keys())
        for key in demo["obs"]:
            now, nxt = demo[f"obs/{key}"][:], demo[f"next_obs/{key}"][:]
            np.testing.assert_array_equal(nxt[:-1], now[1:])
            np.testing.assert_array_equal(nxt[-1], now[-1])


def test_same_episodes_give_the_same_bytes(tmp_path: Path) -> None:
    digests = []
    for run in ("a", "b"):
        time.sleep(1.1 if run == "b" else 0.0)  # HDF5 object times have 1 s resolution: none may be stored
        files = export(tmp_path / run, episodes())
        digests.append(hashlib.sha256((tmp_path / run / files[0]).read_bytes()).hexdigest())
    assert digests[0] == digests[1]


def test_finish_is_idempotent_and_refuses_more_episodes(tmp_path: Path) -> None:
    exporter = make_exporter("hdf5", tmp_path, SPEC)
    episode, split = episodes()[0]
    exporter.add_episode(episode, split)
    assert exporter.finish() == exporter.finish() == ["stack-demo.hdf5"]
    with pytest.raises(ExportError, match="finished"):
        exporter.add_episode(episode, split)


def test_empty_export_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ExportError, match="no episodes"):
        make_exporter("hdf5", tmp_path, SPEC).finish()


def test_episode_that_differs_from_the_spec_is_refused_naming_every_difference(tmp_path: Path) -> None:
    exporter = make_exporter("hdf5", tmp_path, SPEC)
    episode = replace(synthetic_episode(n_frames=4, cameras=("front", "side"), size=(16, 12)), robot="ur5e")
    with pytest.raises(ExportError) as err:
        exporter.add_episode(episode, "test")
    message = str(err.value)
    for fragment in ("'ur5e'", "['wrist']", "['side']", "split 'test'"):
        assert fragment in message


def test_episode_with_another_layout_than_the_first_is_refused(tmp_path: Path) -> None:
    exporter = make_exporter("hdf5", tmp_path, SPEC)
    exporter.add_episode(*episodes()[0])
    other = synthetic_episode(n_frames=4, cameras=SPEC.cameras, size=(32, 24))
    with pytest.raises(ExportError, match="image_sizes"):
        exporter.add_episode(other, "train")
    assert exporter.finish() == ["stack-demo.hdf5"]  # the refused episode left nothing behind
    with h5py.File(tmp_path / "stack-demo.hdf5", "r") as f:
        assert list(f["data"].keys()) == ["demo_0"]


def test_missing_modality_is_refused(tmp_path: Path) -> None:
    spec = replace(SPEC, modalities=("rgb", "depth", "segmentation"))
    episode = synthetic_episode(n_frames=4, cameras=SPEC.cameras, size=(16, 12), modalities=("rgb",))
    with pytest.raises(ExportError, match="no depth"):
        make_exporter("hdf5", tmp_path, spec).add_episode(episode, "train")


def test_segmentation_is_written_when_the_spec_asks_for_it(tmp_path: Path) -> None:
    spec = replace(SPEC, modalities=("rgb", "depth", "segmentation"))
    episode, split = episodes()[0]
    files = export(tmp_path, [(episode, split)], spec)
    with h5py.File(tmp_path / files[0], "r") as f:
        seg = f["data/demo_0/obs/front_segmentation_element"]
        assert seg.dtype == np.int32
        np.testing.assert_array_equal(seg[:][..., 0], episode.cameras["front"].segmentation)
        assert json.loads(f["data"].attrs["env_args"])["env_kwargs"]["camera_segmentations"] == "element"


def record_trajectory(out_dir: Path, ticks: int = 120, seed: int = 0) -> Path:
    """A short scripted episode of the real Panda scene, recorded as the sim-workers record it."""
    from vrx_sim.collect import scripted_operator
    from vrx_sim.session import SimSession
    from vrx_sim.world import shared_world

    session = SimSession(shared_world("panda", "place"), mode="controller", out_dir=out_dir)
    session.start_episode(seed)
    operator = scripted_operator(session, seed)
    while session.active and session.tick_count < ticks:
        msg = operator.act(session.tick_count / 100)
        if msg is not None:
            session.offer_input(msg)
        session.tick()
    if session.active:
        session.end_episode("ended", "test over")
    assert session.path is not None
    return session.path


def test_states_of_a_replayed_trajectory_restore_its_scene_from_model_file(tmp_path: Path) -> None:
    """robomimic resets a MuJoCo env to ``states[k]`` of the ``model_file`` scene: doing so must put every loose
    object, the task's target marker (a mocap body, in no state) and the arm where the observations say."""
    from vrx_replay.pipeline import episode_data, load

    # The replay's arrays without rendering (no camera): what is checked here is the state, not the images.
    episode = episode_data(load(record_trajectory(tmp_path), fps=10.0), cameras={})
    spec = DatasetSpec(name="place", robot=episode.robot, fps=10.0, cameras=())
    files = export(tmp_path / "export", [(episode, "train")], spec)
    with h5py.File(tmp_path / "export" / files[0], "r") as f:
        demo = f["data/demo_0"]
        model = mujoco.MjModel.from_xml_string(demo.attrs["model_file"])
        data = mujoco.MjData(model)
        states, obs = demo["states"][:], demo["obs"]
        assert states.shape == (len(episode), 1 + model.nq + model.nv)
        assert "cube_pos" in obs and "target_pos" in obs and "panda0_link1_pos" not in obs
        arm_qpos = [model.jnt_qposadr[model.joint(name).id] for name in episode.state_names[:-1]]
        cube, target = model.body("cube").id, model.body("target").id
        target_pose = episode.body_pose[0, episode.body_names.index("target")]
        assert np.abs(target_pose[:3] - mujoco.MjModel.from_xml_string(episode.model_xml).body_pos[target]).max() > 0
        np.testing.assert_array_equal(model.body_pos[target], target_pose[:3])  # placed as in this episode
        for k in range(len(episode)):
            data.time, data.qpos[:], data.qvel[:] = states[k, 0], states[k, 1 : 1 + model.nq], states[k, 1 + model.nq :]
            mujoco.mj_kinematics(model, data)
            np.testing.assert_allclose(data.xpos[cube], obs["cube_pos"][k], atol=1e-9)
            np.testing.assert_array_equal(data.xpos[target], obs["target_pos"][k])
            np.testing.assert_array_equal(data.qpos[arm_qpos], obs["robot0_joint_pos"][k])
        assert np.abs(obs["robot0_joint_pos"][-1] - obs["robot0_joint_pos"][0]).max() > 1e-3  # the arm moved
