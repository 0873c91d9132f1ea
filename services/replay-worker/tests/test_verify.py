"""Replay QA of a recorded trajectory: a real episode passes with its metrics; a state physics never produced,
a non-finite value, a foreign model or an unreadable file fail with the check and the tick that show it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vrx_replay.verify import verify_file, verify_trajectory
from vrx_sim.collect import collect
from vrx_sim.recording import read_trajectory


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    [run] = list(collect("push", "controller", 1, 3, tmp_path_factory.mktemp("verify")))
    assert run.path is not None
    return run.path


def test_a_recorded_episode_verifies_with_its_metrics(recorded: Path) -> None:
    report = verify_file(recorded)
    assert report.ok and report.problems == []
    assert report.ticks > 100 and not report.truncated
    assert report.metrics is not None and report.metrics["task"] == "push" and report.metrics["success"] is True


def test_an_altered_state_fails_resimulation_at_its_tick(recorded: Path) -> None:
    traj = read_trajectory(recorded)
    row = len(traj) // 2
    traj.qvel[row, 0] += 1e-3
    report = verify_trajectory(traj)
    assert not report.ok
    [problem] = report.problems
    assert (
        problem["code"] == "resimulation" and problem["source"] == "replay" and problem["tick"] == int(traj.tick[row])
    )
    assert "qvel" in problem["message"]


def test_a_non_finite_value_is_named_with_its_tick(recorded: Path) -> None:
    traj = read_trajectory(recorded)
    traj.ctrl[7, 2] = np.nan
    report = verify_trajectory(traj)
    assert not report.ok and report.problems == [
        {"code": "finite", "source": "replay", "message": "non-finite ctrl", "tick": 7}
    ]


def test_a_model_that_is_not_the_recorded_one_fails(recorded: Path) -> None:
    traj = read_trajectory(recorded)
    mjb = bytearray(traj.model_mjb)
    mjb[len(mjb) // 2] ^= 0xFF
    object.__setattr__(traj, "model_mjb", bytes(mjb))
    report = verify_trajectory(traj)
    assert [p["code"] for p in report.problems] == ["model"]


def test_an_unreadable_file_fails_readable(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(b"not an mcap file")
    report = verify_file(path)
    assert not report.ok and report.problems[0]["code"] == "readable"
