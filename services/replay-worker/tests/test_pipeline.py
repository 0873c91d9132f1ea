"""Replay of a recorded episode: poses equal the live session's, metric depth, geom segmentation, output rate,
configured cameras, and divergence detection at the frame that was altered."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np
import pytest

from vrx_replay.cameras import CameraSpec, wrist_camera
from vrx_replay.errors import ReplayError
from vrx_replay.pipeline import (
    ReplayConfig,
    ReplayDivergenceError,
    frame_rows,
    load,
    replay_episode,
    replay_source,
)
from vrx_sim.collect import scripted_operator
from vrx_sim.robots.description import DESCRIPTIONS_DIR, load_description
from vrx_sim.session import SimSession
from vrx_sim.world import build_world, shared_world

TICKS = 150
SIZE = (40, 30)


@dataclasses.dataclass(frozen=True)
class Recorded:
    path: Path
    live_pos: np.ndarray  # (ticks + 1, nbody, 3): body positions of the live session after every tick
    live_quat: np.ndarray


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Recorded:
    """A short scripted 'place' episode (1.5 s at 100 Hz) and the live body poses of every recorded tick."""
    session = SimSession(shared_world("panda", "place"), mode="controller", out_dir=tmp_path_factory.mktemp("traj"))
    session.start_episode(5)
    operator = scripted_operator(session, 5)
    m, d = session.model, session.data
    mujoco.mj_kinematics(m, d)
    pos, quat = [d.xpos.copy()], [d.xquat.copy()]
    while session.active and session.tick_count < TICKS:
        msg = operator.act(session.tick_count / 100)
        if msg is not None:
            session.offer_input(msg)
        session.tick()
        mujoco.mj_kinematics(m, d)
        pos.append(d.xpos.copy())
        quat.append(d.xquat.copy())
    session.end_episode("ended", "test over")
    assert session.path is not None
    return Recorded(session.path, np.array(pos), np.array(quat))


def config(*cameras: CameraSpec, **kw: object) -> ReplayConfig:
    return ReplayConfig(cameras=cameras or (CameraSpec("front", *SIZE),), **kw)  # type: ignore[arg-type]


def test_frames_are_the_nearest_recorded_ticks_at_the_output_rate(recorded: Recorded) -> None:
    ep = replay_episode(recorded.path, config(fps=30.0, modalities=("rgb",)))
    assert len(ep) == int(TICKS / 100 * 30) + 1  # 1.5 s at 30 Hz, frame 0 at t = 0
    np.testing.assert_allclose(ep.timestamps, np.arange(len(ep)) / 30.0)
    assert np.abs(ep.source_ticks / 100.0 - ep.timestamps).max() <= 0.005  # never more than half a tick off
    assert ep.cameras["front"].rgb is not None and ep.cameras["front"].rgb.shape == (len(ep), SIZE[1], SIZE[0], 3)
    assert ep.cameras["front"].depth is None  # not asked for


def test_frame_rows_pick_the_nearest_tick_and_never_run_past_the_end() -> None:
    times = np.arange(11) / 100.0  # 0.00 .. 0.10 s
    rows = frame_rows(times, 30.0)
    assert rows.tolist() == [0, 3, 7, 10]  # 0, 33.3, 66.7, 100 ms
    assert frame_rows(np.zeros(1), 30.0).tolist() == [0]


def test_replayed_body_poses_equal_the_live_session(recorded: Recorded) -> None:
    ep = replay_episode(recorded.path, config(modalities=("rgb",)))
    rows = ep.source_ticks  # tick k is row k: the file starts with tick 0, the state before any input
    assert np.array_equal(ep.body_pose[..., :3], recorded.live_pos[rows, 1:])
    assert np.array_equal(ep.body_pose[..., 3:], recorded.live_quat[rows, 1:])
    assert "cube" in ep.body_names and "panda0_link7" in ep.body_names
    assert np.abs(ep.body_pose[-1, :, :3] - ep.body_pose[0, :, :3]).max() > 0.02  # the arm did move


def test_state_action_and_episode_fields_follow_the_contract(recorded: Recorded) -> None:
    source = load(recorded.path, 30.0)
    ep = replay_source(source, config(modalities=("rgb",)))
    traj, index = source.traj, source.index
    rows = source.rows
    assert ep.state.dtype == np.float32 and ep.state.shape == (len(ep), 8)
    np.testing.assert_array_equal(ep.state[:, :7], traj.qpos[rows][:, index.arm_qpos].astype(np.float32))
    next_ctrl = traj.ctrl[np.minimum(rows + 1, len(traj) - 1)]  # the command that follows each observation
    np.testing.assert_array_equal(ep.action[:, :7], next_ctrl[:, index.arm_ctrl].astype(np.float32))
    assert ((ep.state[:, 7] >= 0) & (ep.state[:, 7] <= 1)).all()
    assert ep.state[0, 7] == pytest.approx(1.0, abs=1e-3)  # the gripper starts open
    assert ep.state_names[-1] == "gripper" and len(ep.state_names) == 8
    assert ep.joint_names[:7] == source.robot.arm_joints and len(ep.joint_names) == 9
    np.testing.assert_array_equal(ep.qpos, traj.qpos[rows])
    assert ep.instruction == "pick up the blue cube and place it on the green target"
    assert ep.task == "place" and ep.robot == "panda" and ep.seed == 5 and not ep.success
    assert ep.reward.shape == (len(ep),) and (ep.reward == 0).all()  # 1.5 s is too short to succeed
    assert ep.header["episode_id"] == ep.episode_id and ep.model_xml.startswith("<mujoco")
    site = source.model.site(source.robot.ee_site).id
    data = mujoco.MjData(source.model)
    data.qpos[:] = traj.qpos[rows[-1]]
    mujoco.mj_kinematics(source.model, data)
    np.testing.assert_array_equal(ep.ee_pose[-1, :3], data.site_xpos[site])


def test_depth_is_metric_and_segmentation_names_the_geoms_it_sees(recorded: Recorded) -> None:
    # A camera 60 cm above the table top looking straight down (identity: the camera looks down -z): every table
    # pixel is 0.6 m deep along the optical axis, the top face of the cube (5 cm high) 0.55 m.
    source = load(recorded.path, 30.0)
    cube_xy = source.traj.header.task_params["cube_xy"]
    above = CameraSpec("above", 64, 64, mount="world", pos=(cube_xy[0], cube_xy[1], 0.6), fovy=40.0)
    ep = replay_source(source, config(above, modalities=("rgb", "depth", "segmentation")))
    cam = ep.cameras["above"]
    assert cam.depth is not None and cam.segmentation is not None
    depth, seg = cam.depth[0], cam.segmentation[0]
    table, cube = source.model.geom("table").id, source.model.geom("cube_geom").id
    assert seg[32, 32] == cube and depth[32, 32] == pytest.approx(0.55, abs=1e-4)
    assert (seg == table).sum() > 100
    np.testing.assert_allclose(depth[seg == table], 0.6, atol=1e-4)
    np.testing.assert_allclose(depth[seg == cube], 0.55, atol=1e-4)
    # the cube's top face spans 5 cm at 0.55 m: f * 0.05 / 0.55 pixels wide
    width_px = (seg[32] == cube).sum()
    assert width_px == pytest.approx(cam.intrinsics.fy * 0.05 / 0.55, abs=2)


def test_nothing_hit_is_background_with_zero_depth(recorded: Recorded) -> None:
    ep = replay_episode(recorded.path, config(modalities=("depth", "segmentation")))
    cam = ep.cameras["front"]
    assert cam.depth is not None and cam.segmentation is not None and cam.rgb is None
    background = cam.segmentation == -1
    assert background.any() and (~background).any()
    assert np.array_equal(background, cam.depth == 0.0)
    assert cam.depth.dtype == np.float32 and cam.segmentation.dtype == np.int32


def test_a_configured_camera_at_a_scene_cameras_pose_sees_the_same_pixels(recorded: Recorded) -> None:
    source = load(recorded.path, 10.0)
    model, data = source.model, mujoco.MjData(source.model)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)
    front = model.camera("front").id
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, data.cam_xmat[front])
    copy = CameraSpec(
        "copy",
        *SIZE,
        mount="world",
        pos=tuple(data.cam_xpos[front]),
        quat=tuple(quat),  # type: ignore[arg-type]
        fovy=float(model.cam_fovy[front]),
    )
    ep = replay_source(source, config(CameraSpec("front", *SIZE), copy, modalities=("rgb", "depth")))
    a, b = ep.cameras["front"], ep.cameras["copy"]
    assert a.rgb is not None and b.rgb is not None and a.depth is not None and b.depth is not None
    assert np.array_equal(a.rgb, b.rgb)
    np.testing.assert_allclose(a.depth, b.depth, atol=1e-6)
    assert a.intrinsics == b.intrinsics


def test_the_wrist_camera_moves_with_the_hand(recorded: Recorded) -> None:
    wrist = wrist_camera(*SIZE)
    ep = replay_episode(recorded.path, config(CameraSpec("front", *SIZE), wrist, modalities=("rgb",)))
    cam, front = ep.cameras["wrist"], ep.cameras["front"]
    assert np.abs(front.position - front.position[0]).max() == 0.0  # a fixed camera stays put
    moved = np.linalg.norm(cam.position - cam.position[0], axis=1).max()
    tcp_moved = np.linalg.norm(ep.ee_pose[:, :3] - ep.ee_pose[0, :3], axis=1).max()
    assert moved > 0.02 and tcp_moved > 0.02
    for k in (0, len(ep) // 2, len(ep) - 1):  # camera = TCP frame * the fixed offset
        mat = np.empty(9)
        mujoco.mju_quat2Mat(mat, ep.ee_pose[k, 3:])
        expected = ep.ee_pose[k, :3] + mat.reshape(3, 3) @ np.array(wrist.pos)
        np.testing.assert_allclose(cam.position[k], expected, atol=1e-6)
    assert cam.rgb is not None and not np.array_equal(cam.rgb[0], cam.rgb[-1])


@pytest.mark.parametrize(("body", "qpos_index"), [("cube", "cube_x"), ("panda0_link4", "joint4")])
def test_an_altered_state_fails_replay_at_the_frame_that_shows_it(
    recorded: Recorded, body: str, qpos_index: str
) -> None:
    source = load(recorded.path, 30.0)
    model = source.model
    if qpos_index == "cube_x":
        address = int(model.jnt_qposadr[model.joint("cube_joint").id])
    else:
        address = int(source.index.arm_qpos[3])
    frame = 20
    row = int(source.rows[frame])
    source.traj.qpos[row, address] += 0.002  # 2 mm / 2 mrad that physics never produced
    with pytest.raises(ReplayDivergenceError) as info:
        replay_source(source, config(modalities=("rgb",)))
    err = info.value
    assert (err.frame, err.tick) == (frame, int(source.traj.tick[row]))
    assert err.body.endswith(body) or err.body == body
    assert max(err.error_m, err.error_rad) > 1e-3 and f"tick {err.tick}" in str(err)


def test_an_altered_state_between_output_frames_names_the_next_frame(recorded: Recorded) -> None:
    source = load(recorded.path, 30.0)
    row = int(source.rows[10]) + 1
    source.traj.qpos[row, source.index.arm_qpos[0]] += 0.01
    with pytest.raises(ReplayDivergenceError) as info:
        replay_source(source, config(modalities=("rgb",)))
    assert info.value.tick == int(source.traj.tick[row]) and info.value.frame == 11


def test_an_unverified_replay_renders_an_altered_trajectory(recorded: Recorded) -> None:
    source = load(recorded.path, 30.0)
    source.traj.qpos[int(source.rows[5]), 0] += 0.01
    ep = replay_source(source, config(modalities=("rgb",), verify=False))
    assert len(ep) == len(source.rows)


def test_bad_inputs_fail_with_what_to_do(tmp_path: Path, recorded: Recorded) -> None:
    with pytest.raises(ReplayError, match="no such trajectory"):
        replay_episode(tmp_path / "missing.mcap", config())
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file")
    with pytest.raises(ReplayError, match="cannot replay"):
        replay_episode(junk, config())
    with pytest.raises(ReplayError, match="unknown camera 'ceiling'"):
        replay_episode(recorded.path, config(CameraSpec("ceiling", *SIZE)))
    with pytest.raises(ReplayError, match="unknown modality"):
        config(modalities=("rgb", "thermal"))
    with pytest.raises(ReplayError, match="unknown render quality"):
        config(quality="ultra")


def test_pixels_do_not_depend_on_the_number_of_render_threads(recorded: Recorded) -> None:
    source = load(recorded.path, 20.0)
    modalities = ("rgb", "depth", "segmentation")
    one = replay_source(source, config(wrist_camera(*SIZE), modalities=modalities, render_threads=1, verify=False))
    three = replay_source(source, config(wrist_camera(*SIZE), modalities=modalities, render_threads=3, verify=False))
    for modality in modalities:
        assert np.array_equal(getattr(one.cameras["wrist"], modality), getattr(three.cameras["wrist"], modality))
    assert np.array_equal(one.cameras["wrist"].position, three.cameras["wrist"].position)


def test_progress_counts_every_frame_once(recorded: Recorded) -> None:
    seen: list[tuple[int, int]] = []
    ep = replay_episode(recorded.path, config(fps=10.0, render_threads=2), progress=lambda d, t: seen.append((d, t)))
    assert [d for d, _ in seen] == list(range(1, len(ep) + 1)) and {t for _, t in seen} == {len(ep)}


def test_the_high_preset_smooths_edges_and_keeps_segmentation_exact(recorded: Recorded) -> None:
    source = load(recorded.path, 5.0)
    modalities = ("rgb", "depth", "segmentation")
    fast = replay_source(source, config(modalities=modalities, quality="fast", verify=False))
    high = replay_source(source, config(modalities=modalities, quality="high", verify=False))
    a, b = fast.cameras["front"], high.cameras["front"]
    assert a.rgb is not None and b.rgb is not None and a.segmentation is not None and b.segmentation is not None
    assert not np.array_equal(a.rgb, b.rgb)  # multisampled edges
    assert np.array_equal(a.segmentation, b.segmentation)  # ids are never blended
    assert a.depth is not None and b.depth is not None
    np.testing.assert_allclose(a.depth, b.depth, atol=1e-6)  # depth is never resolved from the multisampled buffer


def test_a_truncated_recording_replays_as_an_interrupted_episode(recorded: Recorded, tmp_path: Path) -> None:
    data = recorded.path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) - 12_000])  # the last chunk of ticks and the outcome are lost
    source = load(cut, 30.0)
    assert source.traj.truncated and 0 < len(source.traj) < TICKS + 1
    ep = replay_source(source, config(modalities=("rgb",)))
    assert ep.interrupted and not ep.success and 0 < len(ep) < int(TICKS / 100 * 30) + 1


def test_an_episode_replays_with_the_robot_description_it_recorded(tmp_path: Path) -> None:
    """The description goes with the trajectory: a robot tried from a file of one's own (gone by replay time,
    unknown by name here) replays and exports its joints by the names it recorded."""
    packaged = DESCRIPTIONS_DIR / "vrx_arm6.toml"
    text = packaged.read_text().replace('name = "vrx_arm6"', 'name = "my_arm6"', 1)
    text = text.replace('path = "../urdf/vrx_arm6"', f'path = "{(packaged.parent / "../urdf/vrx_arm6").resolve()}"')
    own = tmp_path / "my_arm6.toml"
    own.write_text(text)
    session = SimSession(build_world(str(own), "push"), mode="controller", out_dir=tmp_path / "traj")
    session.start_episode(1)
    for _ in range(20):
        session.tick()
    session.end_episode("ended", "test over")
    own.unlink()
    assert session.path is not None
    ep = replay_source(load(session.path, 10.0), config(modalities=("rgb",)))
    assert ep.robot == "my_arm6" and len(ep) == 3
    assert ep.state_names == (*load_description("vrx_arm6").arm_joints, "gripper")
