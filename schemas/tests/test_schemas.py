"""The shared contracts: generated code is current, key expressions are built in one place and checked."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from vrx_schemas import keys
from vrx_schemas.trajectory import EpisodeHeader, EpisodeOutcome

SCHEMAS = Path(__file__).resolve().parents[1]


def test_generated_protobuf_modules_match_the_proto_files() -> None:
    # In a child: protoc's extension must not share a process with the libraries other tests load (TensorFlow).
    check = subprocess.run(
        [sys.executable, str(SCHEMAS / "tools" / "generate.py"), "--check"], capture_output=True, text=True, timeout=120
    )
    assert check.returncode == 0, f"run: uv run python schemas/tools/generate.py\n{check.stdout}{check.stderr}"


def test_session_keys_share_one_prefix_per_session() -> None:
    assert keys.session_input("s1") == "vrx/session/s1/input"
    assert keys.session_state("s1") == "vrx/session/s1/state"
    assert keys.session_control("s1").startswith("vrx/session/s1/")
    assert keys.worker_liveliness("w-3") == "vrx/workers/w-3"
    assert keys.worker_sessions("w-3", "open") == "vrx/workers/w-3/sessions/open"


@pytest.mark.parametrize("bad", ["", "a/b", "*", "x" * 65, "sp ace"])
def test_ids_that_would_break_a_key_expression_are_refused(bad: str) -> None:
    with pytest.raises(ValueError, match="session id"):
        keys.session_input(bad)


def test_episode_header_and_outcome_round_trip_through_metadata() -> None:
    header = EpisodeHeader(
        episode_id="e1",
        robot="panda",
        task="stack",
        seed=4,
        control_mode="posture",
        operator_id="op",
        tick_hz=100,
        substeps=5,
        timestep=0.002,
        mujoco_version="4.0.1",
        model_sha256="ab",
        sim_options={"impratio": 10.0},
        task_params={"target": [0.5, 0.1, 0.275]},
        campaign_id="c",
    )
    assert EpisodeHeader.from_metadata(header.to_metadata()) == header
    assert all(isinstance(v, str) for v in header.to_metadata().values())  # MCAP metadata is str -> str
    outcome = EpisodeOutcome("failed", "time limit", 4000, 40.0, False, True)
    assert EpisodeOutcome.from_metadata(outcome.to_metadata()) == outcome
