"""Domain randomisation: the same seed gives the same pixels, other seeds other pixels, and the state data is
untouched."""

from __future__ import annotations

import numpy as np
import pytest

from vrx_replay.cameras import CameraSpec, wrist_camera
from vrx_replay.episode import EpisodeData
from vrx_replay.errors import ReplayError
from vrx_replay.pipeline import ReplayConfig, Source, load, replay_source
from vrx_replay.randomize import RandomizationSpec, camera_jitter
from vrx_sim.collect import scripted_operator
from vrx_sim.session import SimSession
from vrx_sim.world import shared_world

CAMERAS = (CameraSpec("front", 40, 30), wrist_camera(40, 30))


@pytest.fixture(scope="module")
def source(tmp_path_factory: pytest.TempPathFactory) -> Source:
    session = SimSession(shared_world("panda", "stack"), mode="controller", out_dir=tmp_path_factory.mktemp("traj"))
    session.start_episode(1)
    operator = scripted_operator(session, 1)
    while session.active and session.tick_count < 50:
        msg = operator.act(session.tick_count / 100)
        if msg is not None:
            session.offer_input(msg)
        session.tick()
    session.end_episode("ended", "test over")
    assert session.path is not None
    return load(session.path, 10.0)


def replay(source: Source, seed: int | None) -> EpisodeData:
    randomization = RandomizationSpec(seed) if seed is not None else None
    config = ReplayConfig(cameras=CAMERAS, fps=10.0, modalities=("rgb", "depth"), randomization=randomization)
    return replay_source(source, config)


def rgb(ep: EpisodeData, camera: str) -> np.ndarray:
    frames = ep.cameras[camera].rgb
    assert frames is not None
    return frames


def test_same_seed_same_pixels_other_seed_other_pixels(source: Source) -> None:
    a, b, c, plain = replay(source, 7), replay(source, 7), replay(source, 8), replay(source, None)
    for cam in ("front", "wrist"):
        assert np.array_equal(rgb(a, cam), rgb(b, cam))
        assert np.array_equal(a.cameras[cam].position, b.cameras[cam].position)
        assert not np.array_equal(rgb(a, cam), rgb(c, cam))
        assert np.abs(rgb(a, cam).astype(int) - rgb(plain, cam)).mean() > 3  # visibly another variant


def test_state_data_is_untouched(source: Source) -> None:
    a, plain = replay(source, 3), replay(source, None)
    for field in ("state", "action", "qpos", "qvel", "body_pose", "ee_pose", "reward", "phase", "source_ticks"):
        assert np.array_equal(getattr(a, field), getattr(plain, field)), field
    assert source.model.geom_rgba is not None  # the replay model itself is never randomised
    fresh = load(source.path, 10.0)
    assert np.array_equal(source.model.geom_rgba, fresh.model.geom_rgba)
    assert np.array_equal(source.model.light_diffuse, fresh.model.light_diffuse)


def test_camera_jitter_is_bounded_and_per_camera(source: Source) -> None:
    spec = RandomizationSpec(5, camera_pos_m=0.01, camera_rot_deg=2.0)
    pos, mat = camera_jitter(spec, "front")
    assert np.abs(pos).max() <= 0.01
    angle = np.degrees(np.arccos(np.clip((np.trace(mat) - 1) / 2, -1, 1)))
    assert 0 < angle <= 2.0 + 1e-9
    other, _ = camera_jitter(spec, "wrist")
    assert not np.array_equal(pos, other)
    a, plain = replay(source, 5), replay(source, None)
    shift = np.abs(a.cameras["front"].position - plain.cameras["front"].position).max()
    assert 0 < shift <= 0.02  # the default jitter, applied to every frame of the episode alike
    np.testing.assert_allclose(
        a.cameras["front"].position - plain.cameras["front"].position,
        np.broadcast_to(a.cameras["front"].position[0] - plain.cameras["front"].position[0], (len(a), 3)),
        atol=1e-12,
    )


def test_negative_seed_is_refused() -> None:
    with pytest.raises(ReplayError, match="seed"):
        RandomizationSpec(-1)
