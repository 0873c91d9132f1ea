"""The command line as a user types it: collect, report and bench end with the JSON line scripts rely on."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

from vrx_sim.recording import read_trajectory
from vrx_sim.worker import cpu, schedtrace

SUMMARY_FIELDS = [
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


def vrobotix(*args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "vrobotix", *args], capture_output=True, text=True, timeout=timeout, check=False
    )


def last_json_line(stdout: str) -> dict[str, object]:
    return json.loads(stdout.strip().splitlines()[-1])


def test_collect_writes_one_trajectory_per_episode_and_ends_with_the_summary_line(tmp_path: Path) -> None:
    out = tmp_path / "place"
    run = vrobotix(
        "collect",
        "--task",
        "place",
        "--mode",
        "controller",
        "--episodes",
        "2",
        "--seed",
        "5",
        "--out",
        str(out),
        "--json",
    )
    assert run.returncode == 0, run.stderr
    assert len(list(out.glob("*.mcap"))) == 2
    summary = last_json_line(run.stdout)
    assert list(summary) == SUMMARY_FIELDS
    assert summary["task"] == "place" and summary["mode"] == "controller" and summary["episodes"] == 2
    assert 0.0 <= float(summary["success_rate"]) <= 1.0  # type: ignore[arg-type]
    assert "Task Success Rate" in run.stderr  # the table people read

    again = vrobotix("report", str(out), "--json")
    assert again.returncode == 0, again.stderr
    assert last_json_line(again.stdout) == summary  # the same metrics, recomputed from the files


def test_report_keeps_the_robots_of_one_folder_apart(tmp_path: Path) -> None:
    """Two robots' episodes of one task and mode in one folder: one line each, naming its robot (pooling them
    would report neither robot's figures)."""
    lines = {}
    for robot in ("panda", "vrx_arm6"):
        out = tmp_path / robot
        args = ("--task", "push", "--mode", "controller", "--episodes", "1", "--out", str(out), "--robot", robot)
        run = vrobotix("collect", *args, "--json")
        assert run.returncode == 0, run.stderr
        lines[robot] = last_json_line(run.stdout)
    both = vrobotix("report", str(tmp_path), "--json")
    assert both.returncode == 0, both.stderr
    rows = [json.loads(line) for line in both.stdout.strip().splitlines()[-2:]]
    assert [row["robot"] for row in rows] == ["panda", "vrx_arm6"]
    for row in rows:
        robot = row.pop("robot")
        assert row == lines[robot]  # each robot's own metrics, as collect printed them
    assert "vrx_arm6" in both.stderr  # the table's columns name the robots


def test_unknown_task_is_refused_with_the_choices() -> None:
    run = vrobotix("collect", "--task", "juggle", "--mode", "controller", "--episodes", "1")
    assert run.returncode == 2
    assert "juggle" in run.stderr and "push" in run.stderr


def test_unknown_robot_names_the_known_ones(tmp_path: Path) -> None:
    run = vrobotix("collect", "--task", "push", "--mode", "controller", "--robot", "r2d2", "--out", str(tmp_path))
    assert run.returncode == 2
    assert "r2d2" in run.stderr and "panda" in run.stderr


def test_report_on_a_folder_without_trajectories_says_so(tmp_path: Path) -> None:
    run = vrobotix("report", str(tmp_path))
    assert run.returncode == 2 and "no .mcap trajectories" in run.stderr


def test_bench_sim_prints_its_own_baseline_and_the_ratio() -> None:
    run = vrobotix("bench", "sim", "--sessions", "2", "--ticks", "20")
    assert run.returncode == 0, run.stderr
    result = last_json_line(run.stdout)
    for key in ("raw_tick_us", "session_tick_us", "ratio", "sessions_per_core"):
        assert float(result[key]) > 0, key  # type: ignore[arg-type]
    assert abs(float(result["ratio"]) - float(result["session_tick_us"]) / float(result["raw_tick_us"])) < 0.02  # type: ignore[arg-type]
    assert result["lockstep"] is True  # the baseline stepped the sessions' very states, bodies asleep included
    assert result["paced"] is False and result["paced_rounds_pct"] is None  # back to back unless asked


def test_bench_sim_paced_sleeps_to_each_round_s_deadline_as_a_worker_does() -> None:
    run = vrobotix("bench", "sim", "--task", "push", "--sessions", "2", "--ticks", "20", "--paced")
    assert run.returncode == 0, run.stderr
    result = last_json_line(run.stdout)
    assert result["paced"] is True and result["lockstep"] is True
    # Two sessions' round takes well under half a period: nearly every round waited for its deadline (a pacer
    # that never slept would give 0 %). The ratio still compares the two sides of the same rounds.
    assert float(result["paced_rounds_pct"]) > 50  # type: ignore[arg-type]
    assert abs(float(result["ratio"]) - float(result["session_tick_us"]) / float(result["raw_tick_us"])) < 0.02  # type: ignore[arg-type]
    assert "% of rounds on their deadline" in " ".join(run.stderr.split())  # the summary says how pacing held


def test_bench_sim_measures_whole_episodes_by_default() -> None:
    run = vrobotix("bench", "sim", "--task", "push", "--sessions", "2")
    assert run.returncode == 0, run.stderr
    result = last_json_line(run.stdout)
    assert result["episodes_ended"] == 2 and result["ticks_per_session"] is None
    # The mean is a weighted mean of the seconds' ratios: the worst second is at least the mean.
    assert float(result["worst_second_ratio"]) >= float(result["ratio"]) > 0  # type: ignore[arg-type]
    assert result["lockstep"] is True  # every session's bare copy ended where the session's episode ended


def test_defaults_come_from_vrx_sim_settings(tmp_path: Path) -> None:
    env = {**os.environ, "VRX_SIM_ROBOT": "r2d2", "VRX_SIM_DATA_DIR": str(tmp_path)}
    run = subprocess.run(
        [sys.executable, "-m", "vrobotix", "collect", "--task", "push", "--mode", "controller"],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
        env=env,
    )
    assert run.returncode == 2 and "r2d2" in run.stderr  # the robot named by VRX_SIM_ROBOT was used


def test_demo_collects_every_task_with_both_modalities(tmp_path: Path) -> None:
    env = {**os.environ, "VRX_SIM_SUBSTEPS": "5"}  # and simulates with the physics the settings name
    run = subprocess.run(
        [sys.executable, "-m", "vrobotix", "demo", "--episodes", "1", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
        env=env,
    )
    assert run.returncode == 0, run.stderr
    lines = [json.loads(line) for line in run.stdout.strip().splitlines()]
    assert {(s["task"], s["mode"]) for s in lines} == {
        (t, m) for t in ("push", "place", "stack") for m in ("controller", "posture")
    }
    files = sorted(tmp_path.rglob("*.mcap"))
    assert len(files) == 6
    assert {read_trajectory(f).header.substeps for f in files} == {5}


def test_bench_sim_steps_the_substeps_it_is_given() -> None:
    run = vrobotix("bench", "sim", "--task", "push", "--sessions", "1", "--ticks", "10", "--substeps", "2")
    assert run.returncode == 0, run.stderr
    result = last_json_line(run.stdout)
    assert result["substeps"] == 2 and result["lockstep"] is True


def _realtime_allowed() -> bool:
    """Whether this process may run a thread real-time (then so may the workers the benchmark starts)."""
    if not hasattr(os, "SCHED_FIFO"):
        return False
    granted: list[bool] = []
    t = threading.Thread(target=lambda: granted.append(cpu.realtime_thread(1, what="the probe")))
    t.start()
    t.join()
    return granted[0]


def test_bench_load_runs_workers_and_headsets_and_ends_with_its_json_line() -> None:
    """By default as deployed: real-time workers where granted, their Zenoh threads too, recorded inputs."""
    run = vrobotix("bench", "load", "--operators", "2", "--workers", "1", "--seconds", "6")
    assert run.returncode == 0, run.stderr
    result = last_json_line(run.stdout)
    for key in (
        "operators",
        "workers",
        "tick_rate_p50_hz",
        "late_ticks_pct",
        "input_to_state_ms_p50",
        "input_to_state_ms_p99",
        "zenoh_rtt_us_p50",
        "dropped_frames",
        "trajectories_uploaded",
        "tick_busy_pct",
        "headsets_cpu_cores",
    ):
        assert key in result, key
    assert result["operators"] == 2 and result["workers"] == 1
    assert float(result["tick_rate_p50_hz"]) > 50  # type: ignore[arg-type]
    assert 0 < float(result["tick_busy_pct"]) <= 100  # type: ignore[arg-type]  # two sessions' ticks took time
    assert 0 < float(result["tick_oncpu_pct"]) <= 100  # type: ignore[arg-type]
    assert 0 < float(result["session_tick_us"]) < 10_000  # type: ignore[arg-type]  # a session's tick, measured
    assert float(result["tick_busy_pct"]) <= float(result["tick_busy_p90_pct"]) <= 100  # type: ignore[arg-type]
    # the machine worked while they played (its workers and headsets at least), and its shares add up
    busy, steal = float(result["machine_busy_pct"]), float(result["machine_steal_pct"])  # type: ignore[arg-type]
    assert 0 < busy <= 100 and 0 <= steal <= 100 - busy
    assert int(result["headset_frames_skipped"]) >= 0  # type: ignore[call-overload]
    assert 0 < float(result["headsets_cpu_cores"]) < 4  # type: ignore[arg-type]
    assert result["service_cpu_cores"] is None  # no session service between headsets and workers
    assert 0 <= float(result["bare_late_ticks_pct"]) <= 100  # type: ignore[arg-type]  # the probe ran beside them
    late, host = float(result["late_ticks_pct"]), float(result["late_ticks_host_pct"])  # type: ignore[arg-type]
    assert 0 <= host <= late  # of the late ticks, those the host's steal made late
    # and the catch-up; the line rounds each share to 3 decimals, so two parts may exceed their whole by that much
    assert 0 <= host + float(result["late_ticks_behind_pct"]) <= late + 0.0015  # type: ignore[arg-type]
    assert 0 <= float(result["bare_late_ticks_host_pct"]) <= float(result["bare_late_ticks_pct"])  # type: ignore[arg-type]
    assert 20 < float(result["bare_tick_us"]) < 20_000  # type: ignore[arg-type]  # the substeps of a tick of the push scene
    realtime = _realtime_allowed()
    assert result["realtime"] is realtime and result["zenoh_realtime"] is realtime
    assert result["headsets_realtime"] is realtime  # just below real-time workers
    cap = cpu.realtime_cap_pct()  # the kernel's cap on real-time threads the workers ran under: this machine's
    assert result["realtime_cap_pct"] == (None if cap is None else round(cap, 3))
    assert result["inputs"] == "recorded"
    # the way back is part of each latency: its p99 is at most theirs
    assert 0 < float(result["state_return_ms_p99"]) <= float(result["input_to_state_ms_p99"])  # type: ignore[arg-type]
    assert result["gateway_relay_ms_p99"] is None and result["gateway_states_dropped"] is None  # no gateway on the way
    assert result["ticks_overlap_pct"] is None and result["zenoh_wait_ms_p99"] is None  # no scheduler trace asked for
    # the bare round trip again while the headsets played (every 20 ms): its tail is at least its median
    assert 0 < float(result["zenoh_rtt_loaded_ms_p50"]) <= float(result["zenoh_rtt_loaded_ms_p99"])  # type: ignore[arg-type]
    assert int(result["trajectories_uploaded"]) >= 2  # type: ignore[call-overload]  # both episodes registered


def test_bench_load_fair_runs_the_workers_default_policy_with_closed_loop_headsets(tmp_path: Path) -> None:
    kept = tmp_path / "run"
    traced = schedtrace.unavailable() is None  # root on Linux: the kernel's scheduler trace of the run too
    run = vrobotix(
        "bench", "load", "--operators", "1", "--workers", "1", "--seconds", "4", "--fair", "--inputs", "scripted",
        "--keep", str(kept), *(["--sched-trace"] if traced else []),
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    result = last_json_line(run.stdout)
    if traced:  # the trace names the worker's tick thread and its Zenoh threads, and says what they waited
        summary = json.loads((kept / "sched-trace.json").read_text())
        assert (kept / "sched-trace.txt").stat().st_size > 0 and summary["traced_s"] > 3
        threads = {t["thread"]: t for t in summary["threads"]}
        assert summary["cores"] == os.cpu_count() and threads["worker:load-0/vrx-tick-load-0"]["cpu_cores"] > 0
        assert any(name.startswith("worker:load-0/tx-") for name in threads)
        assert result["ticks_overlap_pct"] == 0.0  # one worker: no other tick to overlap with
        assert 0 <= float(result["zenoh_wait_ms_p99"]) < 1000  # type: ignore[arg-type]
    else:
        refused = vrobotix("bench", "load", "--operators", "1", "--seconds", "2", "--sched-trace")
        assert refused.returncode == 2 and "--sched-trace" in refused.stderr
    assert result["realtime"] is False and result["zenoh_realtime"] is False  # the workers' default: fair
    assert result["headsets_realtime"] is False  # beside fair-scheduled workers the headsets never preempt them
    assert result["inputs"] == "scripted" and int(result["episodes"]) >= 1  # type: ignore[call-overload]
    # --keep: the run's folder stays, with the worker's JSON log (its last tick stats) and the episodes' files
    log = kept / "worker0" / "worker.log"
    stopped = [r for r in map(json.loads, log.read_text().splitlines()) if r.get("msg") == "worker stopped"]
    assert len(stopped) == 1 and stopped[0]["ticks"] > 0
    assert len([f for f in kept.rglob("*.mcap") if f.is_file()]) >= int(result["episodes"])  # type: ignore[call-overload]
    # a folder that holds anything already is refused before a worker starts, and left as it was
    again = vrobotix("bench", "load", "--operators", "1", "--seconds", "2", "--keep", str(kept))
    said = " ".join(again.stderr.replace("│", " ").split())  # the error's words, unwrapped from its box
    assert again.returncode == 2 and "must be new or empty" in said and "--keep" in said
    assert log.read_text().count("worker stopped") == 1
