"""A trajectory replays exactly: kinematically (every body pose, bit for bit) and by re-simulation."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from vrx_sim.collect import scripted_operator
from vrx_sim.recording import read_trajectory
from vrx_sim.replay import kinematic_frames, resimulate
from vrx_sim.session import SimSession
from vrx_sim.world import shared_world


def record(task: str, tmp_path: Path, ticks: int = 400, seed: int = 3) -> tuple[Path, np.ndarray, np.ndarray]:
    """Run a scripted episode for `ticks` ticks; return its file and the live body poses after every tick."""
    session = SimSession(shared_world("panda", task), mode="controller", out_dir=tmp_path)
    session.start_episode(seed)
    operator = scripted_operator(session, seed)
    m, d = session.model, session.data
    mujoco.mj_kinematics(m, d)
    xpos, xquat = [d.xpos.copy()], [d.xquat.copy()]
    while session.active and session.tick_count < ticks:
        msg = operator.act(session.tick_count / 100)
        if msg is not None:
            session.offer_input(msg)
        session.tick()
        mujoco.mj_kinematics(m, d)  # the poses of this very state (step() leaves xpos one substep behind)
        xpos.append(d.xpos.copy())
        xquat.append(d.xquat.copy())
    if session.active:
        session.end_episode("ended", "test over")
    assert session.path is not None
    return session.path, np.array(xpos), np.array(xquat)


@pytest.mark.parametrize("task", ["place", "stack"])
def test_kinematic_replay_reproduces_every_body_pose_bit_exactly(task: str, tmp_path: Path) -> None:
    path, live_pos, live_quat = record(task, tmp_path)
    traj = read_trajectory(path)
    assert len(traj.tick) == len(live_pos)
    for row, data in kinematic_frames(traj):
        assert np.array_equal(data.xpos, live_pos[row]), f"body positions differ at tick {traj.tick[row]}"
        assert np.array_equal(data.xquat, live_quat[row]), f"body orientations differ at tick {traj.tick[row]}"


def test_the_robot_and_cube_actually_move_in_the_replayed_episode(tmp_path: Path) -> None:
    _path, live_pos, _ = record("place", tmp_path)
    assert np.abs(live_pos[-1] - live_pos[0]).max() > 0.05  # a replay of a still scene would prove nothing


def test_resimulation_from_recorded_controls_reproduces_every_state(tmp_path: Path) -> None:
    path, _, _ = record("place", tmp_path, ticks=300)
    assert resimulate(read_trajectory(path)) is None


def test_resimulation_reports_the_first_divergent_tick(tmp_path: Path) -> None:
    path, _, _ = record("place", tmp_path, ticks=200)
    traj = read_trajectory(path)
    traj.ctrl[120, 0] += 1e-3  # a control that was never applied
    divergence = resimulate(traj)
    assert divergence is not None and divergence.tick == 120
