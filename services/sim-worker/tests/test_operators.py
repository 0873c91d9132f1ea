"""Scripted operators behave like the paper's people, not like an oracle: mostly successful, seconds per trial,
human input streams, and body posture measurably worse than controllers."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from vrx_sim.collect import EpisodeRun, collect
from vrx_sim.recording import read_trajectory

EPISODES = 8


def runs(task: str, mode: str, seed: int = 100, out: Path | None = None, n: int = EPISODES) -> list[EpisodeRun]:
    return list(collect(task, mode, n, seed, out))


@pytest.mark.parametrize("task", ["push", "place", "stack"])
def test_controller_operators_mostly_succeed_within_seconds(task: str) -> None:
    episodes = runs(task, "controller")
    assert sum(r.success for r in episodes) >= EPISODES - 1, [r.reason for r in episodes if not r.success]
    mean_s = float(np.mean([r.duration_s for r in episodes]))
    assert 4.0 <= mean_s <= 15.0, mean_s


def test_posture_operators_are_measurably_slower_than_controller_operators() -> None:
    controller = [r.duration_s for r in runs("place", "controller")]
    posture = [r.duration_s for r in runs("place", "posture")]
    assert np.mean(posture) > 1.5 * np.mean(controller), (np.mean(posture), np.mean(controller))


def test_the_same_seed_reproduces_the_same_episode() -> None:
    first = runs("stack", "posture", seed=7, n=1)[0]
    again = runs("stack", "posture", seed=7, n=1)[0]
    assert (first.status, first.reason, first.duration_s) == (again.status, again.reason, again.duration_s)


def _input_positions(path: Path, mode: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    traj = read_trajectory(path)
    if mode == "controller":
        poses = [i.right.pose.position for i in traj.inputs]
    else:
        poses = [i.right_hand.wrist.position for i in traj.inputs]
    pos = np.array([[p.x, p.y, p.z] for p in poses])
    stamps = np.array([i.stamp_ns for i in traj.inputs]) * 1e-9
    grips = np.array([i.right.grip for i in traj.inputs])
    return pos, stamps, grips


def test_controller_input_is_a_headset_stream_with_clutching(tmp_path: Path) -> None:
    run = runs("place", "controller", seed=3, out=tmp_path, n=1)[0]
    assert run.path is not None
    _pos, stamps, grips = _input_positions(run.path, "controller")
    rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    assert 65 < rate < 80  # headset frames (72 Hz), not one input per 100 Hz tick
    traj = read_trajectory(run.path)
    seqs = [i.seq for i in traj.inputs]
    assert all(b > a for a, b in itertools.pairwise(seqs))
    releases = int(np.sum((grips[1:] < 0.5) & (grips[:-1] >= 0.5)))
    assert releases >= 1  # the operator let go of the grip to re-position the hand (clutch)


def test_body_tracking_input_is_noisier_than_controller_input(tmp_path: Path) -> None:
    def jitter(mode: str) -> float:
        run = runs("place", mode, seed=3, out=tmp_path / mode, n=1)[0]
        assert run.path is not None
        pos, _, _ = _input_positions(run.path, mode)
        # Second differences remove smooth reaching motion and leave frame-to-frame noise.
        return float(np.std(np.diff(pos, n=2, axis=0)))

    assert jitter("posture") > 5 * jitter("controller")
