"""Paper metrics from trajectories: closed-form answers on synthetic recordings, one real episode, aggregation."""

from __future__ import annotations

import dataclasses
import json
import math
import struct
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np
import pytest
from rich.console import Console
from rich.table import Table

from vrx.v1 import state_pb2
from vrx_schemas.trajectory import EpisodeHeader, EpisodeOutcome
from vrx_sim.collect import collect
from vrx_sim.metrics import (
    EpisodeMetrics,
    MetricsSummary,
    clear_model_cache,
    episode_metrics,
    report_table,
    summarize,
)
from vrx_sim.recording import TrajectoryWriter, read_trajectory
from vrx_sim.session import SUCCESS_HOLD_S
from vrx_sim.tasks.base import bind_cube
from vrx_sim.tasks.place import PLACE_TOLERANCE
from vrx_sim.world import World, shared_world

TICKS = 301  # ticks 0..300: 300 intervals of 10 ms
CUBE_ACC = np.array([0.3, -0.4, 1.2])  # |a| = 1.3 m/s^2
TARGET = np.array([0.52, 0.14, 0.025])
OFFSET = np.array([0.03, -0.04, 0.0])  # final cube position - target: 5 cm
JOINT_AMPL = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7])  # rad/s
JOINT_FREQ = 2.0  # Hz: 6 full periods over the 3 s
SUCCESS_TICKS = (*range(100, 121), *range(250, TICKS))  # an early streak, then the final one from tick 250
T0_NS = 1_700_000_000_000_000_000


@pytest.fixture(scope="module")
def place_world() -> World:
    return shared_world("panda", "place")


@pytest.fixture(scope="module")
def push_world() -> World:
    return shared_world("panda", "push")


def _header(world: World, episode_id: str = "synthetic-0001", mode: str = "controller") -> EpisodeHeader:
    return EpisodeHeader(
        episode_id=episode_id,
        robot=world.robot.name,
        task=world.task_name,
        seed=7,
        control_mode=mode,
        operator_id="test",
        tick_hz=world.physics.tick_hz,
        substeps=world.physics.substeps,
        timestep=world.physics.timestep,
        mujoco_version=mujoco.__version__,
        model_sha256=world.model_sha256,
        task_params={"target": TARGET.tolist(), "cube": "cube"},
    )


def _joint_velocity(t: float) -> np.ndarray:
    phase = np.arange(len(JOINT_AMPL)) * 0.7
    v: np.ndarray = JOINT_AMPL * np.sin(2 * np.pi * JOINT_FREQ * t + phase)
    return v


def write_synthetic(
    path: Path,
    world: World,
    outcome: EpisodeOutcome | None,
    *,
    ticks: int = TICKS,
    success_ticks: Sequence[int] = SUCCESS_TICKS,
    mode: str = "controller",
) -> Path:
    """A recording whose metrics are known in closed form.

    Cube: linear velocity v(t) = CUBE_ACC * t (so every tick's acceleration is CUBE_ACC), angular velocity and
    gripper finger velocities wildly varying (they must not enter the metrics), final position TARGET + OFFSET.
    Arm joints: velocity A_j sin(w t + phi_j) over whole periods.
    """
    model = world.model
    cube = bind_cube(model, "cube")
    hz = world.physics.tick_hz
    rng = np.random.default_rng(3)
    writer = TrajectoryWriter(path, _header(world, mode=mode), world.model_mjb_zst, world.model_xml)
    start = TARGET + OFFSET - np.array([0.1, 0.0, 0.0])
    for i in range(ticks):
        t = i / hz
        qpos = world.home_qpos()
        qvel = np.zeros(model.nv)
        frac = i / (TICKS - 1)
        qpos[cube.qpos : cube.qpos + 7] = [*(start + frac * (TARGET + OFFSET - start)), 1.0, 0.0, 0.0, 0.0]
        qvel[cube.dof : cube.dof + 3] = CUBE_ACC * t
        qvel[cube.dof + 3 : cube.dof + 6] = rng.normal(scale=50.0, size=3)
        qvel[world.index.arm_dof] = _joint_velocity(t)
        gripper_dof = [model.jnt_dofadr[model.joint(n).id] for n in world.robot.gripper_joints]
        qvel[gripper_dof] = rng.normal(scale=50.0, size=len(gripper_dof))
        state = state_pb2.SimState(
            tick=i,
            time=i * world.physics.substeps * world.physics.timestep,
            qpos=qpos.tolist(),
            qvel=qvel.tolist(),
            act=[],
            ctrl=world.home_ctrl().tolist(),
            mocap_pos=np.zeros(3 * model.nmocap).tolist(),
            mocap_quat=np.tile([1.0, 0.0, 0.0, 0.0], model.nmocap).tolist(),
        )
        status = state_pb2.TaskStatus(tick=i, phase=0, grasped=False, success=i in success_ticks, episode_time=i / hz)
        writer.write_tick(T0_NS + i * 10_000_000, state, status, None)
    if outcome is None:
        writer.abort()
    else:
        writer.close(outcome)
    return path


def _outcome(success: bool, grasped: bool = True, ticks: int = TICKS - 1) -> EpisodeOutcome:
    return EpisodeOutcome(
        status="succeeded" if success else "failed",
        reason="test",
        ticks=ticks,
        duration_s=ticks / 100,
        success=success,
        grasped=grasped,
    )


def expected_joint_rms(hz: int = 100) -> float:
    """Exact RMS of finite-difference accelerations of A sin(w t + phi) sampled at hz over whole periods.

    (v(t+dt) - v(t)) / dt = A (2/dt) sin(w dt/2) cos(w (t + dt/2) + phi), and cos^2 averages to 1/2 over
    whole periods of samples, so RMS = (2/dt) sin(w dt/2) sqrt(mean_j A_j^2 / 2).
    """
    dt, w = 1.0 / hz, 2 * np.pi * JOINT_FREQ
    return float((2 / dt) * np.sin(w * dt / 2) * np.sqrt(np.mean(JOINT_AMPL**2) / 2))


# ---- closed-form answers ---------------------------------------------------------------------------------


def test_synthetic_success_metrics(tmp_path: Path, place_world: World) -> None:
    traj = read_trajectory(write_synthetic(tmp_path / "ok.mcap", place_world, _outcome(True)))
    m = episode_metrics(traj)
    assert m.task == "place" and m.mode == "controller" and m.seed == 7 and m.episode_id == "synthetic-0001"
    assert m.robot == place_world.robot.name == "panda"
    assert m.success is True and m.grasp_success is True and m.interrupted is False
    assert m.rms_cube_acc == pytest.approx(float(np.linalg.norm(CUBE_ACC)), rel=1e-9)  # = 1.3
    assert m.rms_joint_acc == pytest.approx(expected_joint_rms(), rel=1e-9)
    # and close to the continuous-time value A w / sqrt(2) (finite differences at 100 Hz: 0.07 % low)
    w = 2 * np.pi * JOINT_FREQ
    assert m.rms_joint_acc == pytest.approx(w * math.sqrt(np.mean(JOINT_AMPL**2) / 2), rel=1e-3)
    assert m.cube_error_cm == pytest.approx(5.0, abs=1e-9)
    assert m.duration_s == pytest.approx(3.0)
    assert m.completion_s == pytest.approx(2.5)  # first tick of the final streak, not the earlier one at 1.0 s


def test_failed_episode_completion_is_its_duration(tmp_path: Path, place_world: World) -> None:
    traj = read_trajectory(write_synthetic(tmp_path / "fail.mcap", place_world, _outcome(False, grasped=False)))
    m = episode_metrics(traj)
    assert m.success is False and m.grasp_success is False and m.interrupted is False
    assert m.completion_s == pytest.approx(m.duration_s) == pytest.approx(3.0)
    assert m.cube_error_cm == pytest.approx(5.0, abs=1e-9)


def test_push_has_no_grasp_metric(tmp_path: Path, push_world: World) -> None:
    traj = read_trajectory(write_synthetic(tmp_path / "push.mcap", push_world, _outcome(True, grasped=False)))
    m = episode_metrics(traj)
    assert m.task == "push" and m.grasp_success is None and m.success is True
    assert m.rms_cube_acc == pytest.approx(1.3, rel=1e-9)
    summary = summarize([m])
    assert summary.grasp_success_rate is None
    assert summary.to_json()["grasp_success_rate"] is None


def test_aborted_recording_counts_as_failed(tmp_path: Path, place_world: World) -> None:
    # The success streak is in the recording, but without an outcome the trial is not a success.
    traj = read_trajectory(write_synthetic(tmp_path / "abort.mcap", place_world, None, ticks=280))
    assert traj.interrupted and len(traj) == 280
    m = episode_metrics(traj)
    assert m.interrupted is True and m.success is False and m.grasp_success is False
    assert m.duration_s == pytest.approx(2.79)  # up to the last recorded tick
    assert m.completion_s == pytest.approx(m.duration_s)
    assert m.rms_cube_acc == pytest.approx(1.3, rel=1e-9)


def _outcome_record(data: bytes) -> tuple[int, int]:
    """Start and end offsets of the outcome metadata record (the first occurrence of its name is the record;
    the summary's metadata index comes later)."""
    at = data.find(b"vrx.outcome")
    assert at > 0
    start = at - 9 - 4  # opcode + record length, then the name's u32 length
    opcode, length = struct.unpack_from("<BQ", data, start)
    assert opcode == 0x0C  # METADATA
    return start, start + 9 + length


def test_truncated_file_counts_as_failed(tmp_path: Path, place_world: World) -> None:
    path = write_synthetic(tmp_path / "full.mcap", place_world, _outcome(True))
    data = path.read_bytes()
    start, _ = _outcome_record(data)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: start - 3000])  # cut inside the tick chunks, before the outcome
    traj = read_trajectory(cut)
    assert traj.truncated and traj.interrupted and 2 <= len(traj) < TICKS
    m = episode_metrics(traj)
    assert m.interrupted is True and m.success is False
    assert m.duration_s == pytest.approx(float(traj.tick[-1]) / 100)
    assert [mm.success for mm in (m, episode_metrics(read_trajectory(path)))] == [False, True]
    assert summarize([m, episode_metrics(read_trajectory(path))]).success_rate == 0.5


def test_outcome_without_footer_stands(tmp_path: Path, place_world: World) -> None:
    """The outcome is written after the last chunk: a file cut after it still holds every tick."""
    path = write_synthetic(tmp_path / "full.mcap", place_world, _outcome(True))
    data = path.read_bytes()
    _, end = _outcome_record(data)
    cut = tmp_path / "nofooter.mcap"
    cut.write_bytes(data[:end])
    traj = read_trajectory(cut)
    assert traj.truncated and not traj.interrupted and len(traj) == TICKS
    m = episode_metrics(traj)
    assert m.success is True and m.interrupted is False and m.completion_s == pytest.approx(2.5)


def test_too_few_ticks(tmp_path: Path, place_world: World) -> None:
    traj = read_trajectory(write_synthetic(tmp_path / "one.mcap", place_world, None, ticks=1))
    with pytest.raises(ValueError, match="at least two"):
        episode_metrics(traj)


def test_header_without_cube_or_target(tmp_path: Path, place_world: World) -> None:
    traj = read_trajectory(write_synthetic(tmp_path / "ok.mcap", place_world, _outcome(True)))
    for key in ("cube", "target"):
        params = {k: v for k, v in traj.header.task_params.items() if k != key}
        bad = dataclasses.replace(traj, header=dataclasses.replace(traj.header, task_params=params))
        with pytest.raises(ValueError, match=key):
            episode_metrics(bad)
    params = {**traj.header.task_params, "cube": "no_such_body"}
    bad = dataclasses.replace(traj, header=dataclasses.replace(traj.header, task_params=params))
    with pytest.raises(ValueError, match="no_such_body"):
        episode_metrics(bad)


def test_model_is_loaded_once_per_hash(tmp_path: Path, place_world: World) -> None:
    traj = read_trajectory(write_synthetic(tmp_path / "ok.mcap", place_world, _outcome(True)))
    without_model = dataclasses.replace(traj, model_mjb=b"")
    clear_model_cache()
    with pytest.raises(ValueError, match="no model"):
        episode_metrics(without_model)  # nothing cached: the model bytes are needed
    first = episode_metrics(traj)
    assert episode_metrics(without_model) == first  # served from the cache keyed by header.model_sha256


def test_model_hash_mismatch_is_refused(tmp_path: Path, place_world: World) -> None:
    traj = read_trajectory(write_synthetic(tmp_path / "ok.mcap", place_world, _outcome(True)))
    forged = dataclasses.replace(traj, header=dataclasses.replace(traj.header, model_sha256="00" * 32))
    with pytest.raises(ValueError, match="does not match"):
        episode_metrics(forged)


# ---- a real episode --------------------------------------------------------------------------------------


def test_real_place_episode_is_plausible(tmp_path: Path) -> None:
    (run,) = collect("place", "controller", 1, 11, tmp_path)
    assert run.path is not None
    traj = read_trajectory(run.path)
    assert traj.outcome is not None
    m = episode_metrics(traj)
    values = (m.completion_s, m.cube_error_cm, m.rms_cube_acc, m.rms_joint_acc, m.duration_s)
    assert all(math.isfinite(v) and v >= 0 for v in values)
    assert m.success == traj.outcome.success == run.success
    assert m.grasp_success == traj.outcome.grasped == run.grasped
    assert m.duration_s == pytest.approx(run.duration_s)
    assert m.completion_s <= m.duration_s
    assert 0 < m.rms_cube_acc < 50 and 0 < m.rms_joint_acc < 50  # it moved, and nothing exploded
    if m.success:
        assert m.completion_s == pytest.approx(m.duration_s - SUCCESS_HOLD_S, abs=0.011)
        assert m.cube_error_cm <= 100 * PLACE_TOLERANCE
    row = summarize([m]).to_json()
    assert row["success_rate"] == (1.0 if m.success else 0.0)


# ---- aggregation -----------------------------------------------------------------------------------------


def _m(task: str = "place", mode: str = "controller", **kw: object) -> EpisodeMetrics:
    values: dict[str, object] = {
        "task": task,
        "mode": mode,
        "seed": 0,
        "episode_id": "e",
        "success": True,
        "grasp_success": True,
        "completion_s": 8.0,
        "cube_error_cm": 1.0,
        "rms_cube_acc": 1.0,
        "rms_joint_acc": 1.0,
        "duration_s": 8.5,
        "interrupted": False,
    }
    values.update(kw)
    return EpisodeMetrics(**values)  # type: ignore[arg-type]


JSON_KEYS = [
    "task",
    "mode",
    "episodes",
    "success_rate",
    "grasp_success_rate",
    "completion_s",
    "cube_error_cm",
    "rms_cube_acc",
    "rms_joint_acc",
]


def test_summarize_means_and_rates() -> None:
    episodes = [
        _m(completion_s=6.0, cube_error_cm=1.0, rms_cube_acc=0.5, rms_joint_acc=1.0),
        _m(success=False, completion_s=40.0, cube_error_cm=7.0, rms_cube_acc=1.5, rms_joint_acc=2.0),
        _m(success=False, grasp_success=False, completion_s=2.0, cube_error_cm=4.0, interrupted=True),
        _m(completion_s=8.0, cube_error_cm=2.0, rms_cube_acc=1.0, rms_joint_acc=3.0),
    ]
    s = summarize(episodes)
    assert (s.task, s.mode, s.episodes) == ("place", "controller", 4)
    assert s.success_rate == pytest.approx(0.5)
    assert s.grasp_success_rate == pytest.approx(0.75)
    assert s.completion_s == pytest.approx(14.0)  # all episodes, failed ones at their duration
    assert s.cube_error_cm == pytest.approx(3.5)
    assert s.rms_cube_acc == pytest.approx(1.0)
    assert s.rms_joint_acc == pytest.approx(1.75)


def test_summarize_refuses_mixes_and_empty() -> None:
    with pytest.raises(ValueError, match="no episodes"):
        summarize([])
    with pytest.raises(ValueError, match=r"place/controller \(2\).*place/posture \(1\)"):
        summarize([_m(), _m(), _m(mode="posture")])
    with pytest.raises(ValueError, match=r"place/controller.*push/controller"):
        summarize([_m(), _m(task="push", grasp_success=None)])
    # one task and mode on two robots: not one cell either (the robot is named)
    with pytest.raises(ValueError, match=r"panda: place/controller \(1\).*vrx_arm6: place/controller \(2\)"):
        summarize([_m(robot="vrx_arm6"), _m(robot="panda"), _m(robot="vrx_arm6")])
    assert summarize([_m(robot="vrx_arm6"), _m(robot="vrx_arm6")]).robot == "vrx_arm6"


def test_to_json_exact_keys_and_rounding() -> None:
    s = summarize([_m(completion_s=1 / 3, cube_error_cm=2 / 3, rms_cube_acc=1 / 7), _m(success=False)])
    row = s.to_json()
    assert list(row) == JSON_KEYS
    assert row["success_rate"] == 0.5 and row["grasp_success_rate"] == 1.0 and row["episodes"] == 2
    assert row["completion_s"] == pytest.approx((1 / 3 + 8) / 2, abs=1e-3)
    assert row["rms_cube_acc"] == round((1 / 7 + 1) / 2, 4)
    assert json.loads(json.dumps(row)) == row
    assert list(summarize([_m(task="push", grasp_success=None)]).to_json()) == JSON_KEYS


def _render(table: Table) -> str:
    console = Console(record=True, width=200)
    console.print(table)
    return console.export_text()


def test_report_table_layout() -> None:
    summaries: list[MetricsSummary] = [
        summarize([_m(task="push", grasp_success=None, cube_error_cm=4.034), _m(task="push", grasp_success=None)]),
        summarize([_m(), _m(success=False, grasp_success=False)]),
    ]
    table = report_table(summaries)
    assert [str(c.header).split("\n")[:2] for c in table.columns[1:]] == [
        ["push", "controller"],
        ["place", "controller"],
    ]
    text = _render(table)
    lines = {
        line.split("│")[1].strip(): [c.strip() for c in line.split("│")[2:-1]]
        for line in text.splitlines()
        if line.count("│") >= 3
    }
    assert lines["Task Success Rate %"] == ["100.0", "50.0"]
    assert lines["Grasp Success Rate %"] == ["N/A", "50.0"]
    assert lines["Completion Time (s)"] == ["8.0", "8.0"]
    assert lines["Cube Error (cm)"] == ["2.52", "1.00"]
    assert "RMSE cube.a (m/s^2)" in lines and "RMSE joint.a (rad/s^2)" in lines
    assert len(table.rows) == 6


def test_report_table_names_the_robots_where_there_are_several() -> None:
    one = [summarize([_m(robot="panda")]), summarize([_m(robot="panda", mode="posture")])]
    assert [str(c.header).split("\n")[0] for c in report_table(one).columns[1:]] == ["place", "place"]
    two = [summarize([_m(robot="panda")]), summarize([_m(robot="vrx_arm6")])]
    assert [str(c.header).split("\n")[:3] for c in report_table(two).columns[1:]] == [
        ["panda", "place", "controller"],
        ["vrx_arm6", "place", "controller"],
    ]
