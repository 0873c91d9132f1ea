"""Replay in a spawned child: the same episode as in-process, errors raised in the parent, and a parent that
has TensorFlow loaded (which crashes next to Mesa's llvmpipe) replays safely."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from vrx_replay.cameras import CameraSpec
from vrx_replay.isolated import IsolatedReplayer
from vrx_replay.pipeline import ReplayConfig, ReplayDivergenceError, replay_episode
from vrx_sim.collect import scripted_operator
from vrx_sim.session import SimSession
from vrx_sim.world import shared_world

CONFIG = ReplayConfig(cameras=(CameraSpec("front", 32, 24),), fps=10.0, modalities=("rgb", "depth"))


@pytest.fixture(scope="module")
def trajectory(tmp_path_factory: pytest.TempPathFactory) -> Path:
    session = SimSession(shared_world("panda", "push"), mode="controller", out_dir=tmp_path_factory.mktemp("traj"))
    session.start_episode(4)
    operator = scripted_operator(session, 4)
    while session.active and session.tick_count < 40:
        msg = operator.act(session.tick_count / 100)
        if msg is not None:
            session.offer_input(msg)
        session.tick()
    session.end_episode("ended", "test over")
    assert session.path is not None
    return session.path


def test_the_child_replays_what_the_parent_would(trajectory: Path) -> None:
    with IsolatedReplayer() as replayer:
        child = replayer.replay(trajectory, CONFIG)
        with pytest.raises(Exception, match="no such trajectory"):
            replayer.replay(trajectory.with_name("missing.mcap"), CONFIG)
    here = replay_episode(trajectory, CONFIG)
    assert np.array_equal(child.cameras["front"].rgb, here.cameras["front"].rgb)  # type: ignore[arg-type]
    assert np.array_equal(child.body_pose, here.body_pose) and child.episode_id == here.episode_id


def test_a_divergence_error_crosses_the_process_boundary() -> None:
    import pickle

    err = ReplayDivergenceError(12, 4, "cube", 0.002, 0.0)
    back = pickle.loads(pickle.dumps(err))
    assert (back.tick, back.frame, back.body, back.error_m) == (12, 4, "cube", 0.002) and str(back) == str(err)


def test_a_parent_with_tensorflow_loaded_replays_in_the_child(trajectory: Path) -> None:
    script = textwrap.dedent(
        f"""
        import tensorflow  # loaded first, as an RLDS export loads it
        from pathlib import Path
        from vrx_replay.cameras import CameraSpec
        from vrx_replay.isolated import IsolatedReplayer
        from vrx_replay.pipeline import ReplayConfig
        config = ReplayConfig(cameras=(CameraSpec("front", 32, 24),), fps=10.0)
        with IsolatedReplayer() as replayer:
            episode = replayer.replay(Path({str(trajectory)!r}), config)
        print("frames", len(episode), int(episode.cameras["front"].rgb.sum() > 0))
        """
    )
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600, check=False)
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.strip().splitlines()[-1] == "frames 5 1"
