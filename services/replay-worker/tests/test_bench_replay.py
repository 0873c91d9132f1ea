"""`vrobotix bench replay`: one JSON line whose figures are consistent with each other and with the episode."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from vrobotix.replay_cli import bench_replay
from vrx_replay.bench import run_replay_bench
from vrx_sim.collect import scripted_operator
from vrx_sim.session import SimSession
from vrx_sim.world import shared_world


@pytest.fixture(scope="module")
def trajectory(tmp_path_factory: pytest.TempPathFactory) -> Path:
    session = SimSession(shared_world("panda", "push"), mode="controller", out_dir=tmp_path_factory.mktemp("traj"))
    session.start_episode(0)
    operator = scripted_operator(session, 0)
    while session.active and session.tick_count < 40:
        msg = operator.act(session.tick_count / 100)
        if msg is not None:
            session.offer_input(msg)
        session.tick()
    session.end_episode("ended", "test over")
    assert session.path is not None
    return session.path


@pytest.mark.parametrize("exporter", ["null", "lerobot"])
def test_bench_figures_are_consistent(trajectory: Path, tmp_path: Path, exporter: str) -> None:
    result = run_replay_bench(
        width=32, height=32, fps=30.0, exporter=exporter, trajectory=trajectory, work_dir=tmp_path
    )
    assert result.frames == 13 and result.episode_s == pytest.approx(13 / 30)  # 0.4 s at 30 Hz, frame 0 at t = 0
    assert result.raw_render_fps > 0 and result.pipeline_fps > 0
    assert result.ratio == pytest.approx(result.pipeline_fps / result.raw_render_fps)
    wall = result.frames / result.pipeline_fps
    assert result.realtime_factor == pytest.approx(result.episode_s / wall)
    assert wall == pytest.approx(result.replay_s + result.export_s, rel=1e-6)
    assert 0 < result.verify_s < result.replay_s
    line = result.to_json()
    assert {"raw_render_fps", "pipeline_fps", "ratio", "realtime_factor"} <= set(line) and line["exporter"] == exporter
    assert list(tmp_path.iterdir()) == []  # the benchmark cleans up after itself


def test_bench_command_ends_with_one_json_line(monkeypatch: pytest.MonkeyPatch, trajectory: Path) -> None:
    import vrx_replay.bench as bench

    original = bench.run_replay_bench
    monkeypatch.setattr(bench, "run_replay_bench", lambda **kw: original(**kw, trajectory=trajectory))
    app = typer.Typer()
    app.command()(bench_replay)
    app.command("noop")(lambda: None)
    result = CliRunner().invoke(app, ["bench-replay", "--size", "32x32", "--exporter", "null"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout.strip().splitlines()[-1])
    assert payload["width"] == 32 and payload["exporter"] == "null" and payload["frames"] == 13
    bad = CliRunner().invoke(app, ["bench-replay", "--size", "32x32", "--exporter", "zip"])
    assert bad.exit_code == 2 and "unknown export format" in bad.output
