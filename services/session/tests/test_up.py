"""`vrobotix up` end to end, as a subprocess: a gateway fake headset completes an episode and its trajectory
appears in the object store with its registry row; SIGTERM stops everything cleanly."""

from __future__ import annotations

import asyncio
import hashlib
import json
import signal
import subprocess
import sys
from pathlib import Path

import httpx

from vrx_session.client import GatewayClient
from vrx_session.stack import free_port, wait_for
from vrx_sim.storage import LocalRegistry

WAIT_S = 60.0
UP = "import typer; from vrobotix.up_cli import up; app = typer.Typer(); app.command()(up); app()"


def _http_status(url: str) -> int:
    """The status of a GET; 0 when nothing answers yet."""
    try:
        return httpx.get(url, timeout=5).status_code
    except httpx.TransportError:
        return 0


def test_up_serves_an_episode_into_the_object_store_and_registry(tmp_path: Path) -> None:
    data = tmp_path / "data"
    port, zport = free_port(), free_port()
    argv = [sys.executable, "-c", UP, "--no-api", "--workers", "1", "--data-dir", str(data), "--port", str(port)]
    proc = subprocess.Popen(
        [*argv, "--zenoh-port", str(zport), "--capacity", "2"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        info = json.loads(line)
        assert info["gateway"] == f"ws://127.0.0.1:{port}" and info["workers"] == ["up-0"] and info["token"]
        metrics = info["worker_metrics"]["up-0"]  # the worker's Prometheus metrics, its health beside them
        wait_for("the worker's /healthz", lambda: _http_status(metrics.replace("/metrics", "/healthz")) == 200, WAIT_S)
        assert "vrx_worker_up 1.0" in httpx.get(metrics, timeout=10).text

        async def episode() -> object:
            async with GatewayClient(info["gateway"], info["token"], timeout_s=WAIT_S) as client:
                for _ in range(int(WAIT_S)):  # the worker joins the router and compiles its scenes
                    try:
                        await client.open_session("push")
                        break
                    except Exception:
                        await asyncio.sleep(1.0)
                return await client.run_episode("push", seed=3, max_wall_s=45.0)

        report = asyncio.run(episode())
        registry = data / "workers" / "up-0" / "registry.sqlite"
        wait_for(
            "the trajectory's registry row",
            lambda: (
                registry.exists() and any(r.episode_id == report.episode_id for r in LocalRegistry(registry).records())
            ),  # type: ignore[attr-defined]
            WAIT_S,
        )
        (record,) = LocalRegistry(registry).records()
        assert record.status == report.status and record.operator_id == "dev" and record.task == "push"  # type: ignore[attr-defined]
        stored = data / "objects" / record.object_key
        assert stored.is_file() and hashlib.sha256(stored.read_bytes()).hexdigest() == record.sha256
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, err
        assert "stopped" in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_up_spreads_its_workers_ticks_over_the_period(tmp_path: Path) -> None:
    from vrx_session.stack import UpStack
    from vrx_sim.worker.settings import WorkerSettings

    stack = UpStack(tmp_path / "data", workers=4, port=free_port(), zenoh_port=free_port())
    phases = [
        WorkerSettings(worker_id=w, tick_phase=stack.worker_process_env(w)["VRX_WORKER_TICK_PHASE"]).tick_phase
        for w in stack.worker_ids()
    ]  # type: ignore[arg-type]
    assert phases == [0.0, 0.25, 0.5, 0.75]


def test_bench_load_via_gateway_prints_the_load_fields() -> None:
    import typer
    from typer.testing import CliRunner

    from vrobotix.up_cli import bench_load

    app = typer.Typer()
    app.command()(bench_load)
    argv = ["--operators", "2", "--seconds", "4", "--workers", "1", "--via", "gateway", "--inputs", "recorded"]
    result = CliRunner().invoke(app, argv)
    assert result.exit_code == 0, result.output
    line = json.loads(result.stdout.strip().splitlines()[-1])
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
        assert key in line, key
    assert line["via"] == "gateway" and line["operators"] == 2 and line["client_errors"] == 0
    assert 20 < line["bare_tick_us"] < 20_000  # the scene's bare tick, measured beside the stack it started
    assert line["episodes"] >= 2 and line["trajectories_uploaded"] == line["episodes"]
    assert 0 < line["input_to_state_ms_p50"] < 1000 and line["tick_rate_p50_hz"] > 10
    assert 0 < line["tick_busy_pct"] <= 100 and 0 < line["headsets_cpu_cores"] < 4
    assert 0 < line["tick_oncpu_pct"] <= 100 and 0 <= line["bare_late_ticks_pct"] <= 100
    assert 0 <= line["late_ticks_host_pct"] <= line["late_ticks_pct"]  # of the late ticks, those the host's steal made
    # each share rounded to 3 decimals in the line: two parts may exceed their whole by that much (0.167 + 0.167)
    assert 0 <= line["late_ticks_host_pct"] + line["late_ticks_behind_pct"] <= line["late_ticks_pct"] + 0.0015
    assert 0 <= line["bare_late_ticks_host_pct"] <= line["bare_late_ticks_pct"]
    assert 0 < line["session_tick_us"] < 10_000  # the workers measured what a session's tick costs
    assert line["tick_busy_pct"] <= line["tick_busy_p90_pct"] <= 100 and line["headset_frames_skipped"] >= 0
    assert 0 < line["machine_busy_pct"] <= 100 and 0 <= line["machine_steal_pct"] <= 100 - line["machine_busy_pct"]
    assert 0 < line["state_return_ms_p99"] <= line["input_to_state_ms_p99"]  # the way back is part of each
    assert 0 < line["gateway_relay_ms_p99"] <= line["state_return_ms_p99"]  # its way through the gateway is part
    assert 0 < line["zenoh_rtt_loaded_ms_p50"] <= line["zenoh_rtt_loaded_ms_p99"]  # measured while they played
    assert 0 < line["service_cpu_cores"] < 4  # the gateway forwarded every frame and state: it used CPU
    assert isinstance(line["gateway_states_dropped"], int) and line["gateway_states_dropped"] >= 0  # its /metrics
    assert line["headsets_realtime"] is False  # beside fair-scheduled workers the headsets never preempt them


def test_bench_load_plays_on_a_running_deployment_over_zenoh_and_through_its_gateway(tmp_path: Path) -> None:
    """The headsets alone against workers someone else started (here `vrobotix up`'s stack on this machine; on
    another machine in a real measurement): nothing else is started, the deployment records the episodes."""
    from vrx_session.auth import LocalTokens
    from vrx_session.loadbench import run_gateway_load_bench
    from vrx_session.stack import UpStack
    from vrx_sim.worker.loadbench import run_load_bench

    data = tmp_path / "data"
    stack = UpStack(  # bound as for headsets elsewhere; reached here through the loopback
        data, host="0.0.0.0", workers=1, port=free_port(), zenoh_port=free_port(), capacity=4, preload="panda/push"
    )
    token = LocalTokens(data / "session" / "tokens.json").add("bench")
    stack.start()
    try:
        direct = run_load_bench(operators=2, seconds=6, inputs="recorded", connect=[stack.endpoint])
        gateway = run_gateway_load_bench(
            operators=2,
            seconds=6,
            inputs="recorded",
            connect=[stack.endpoint],
            url=f"ws://127.0.0.1:{stack.port}",
            token=token,
        )
    finally:
        stack.stop()
    for result in (direct, gateway):
        line = result.to_json()
        assert line["workers"] == 1 and line["client_errors"] == 0 and line["episodes"] >= 2  # type: ignore[operator]
        assert line["trajectories_uploaded"] is None and line["service_cpu_cores"] is None  # not on this machine
        assert line["bare_late_ticks_pct"] is None  # the workers' machine is not this one: no baseline of theirs
        assert line["bare_tick_us"] is None
        assert line["state_return_ms_p99"] is None and line["gateway_relay_ms_p99"] is None  # nor their clock
        assert 0 < line["zenoh_rtt_loaded_ms_p50"] <= line["zenoh_rtt_loaded_ms_p99"]  # type: ignore[operator]
        assert 0 <= line["late_ticks_pct"] <= 100 and line["tick_rate_p50_hz"] > 10  # type: ignore[operator]
        assert 0 < line["input_to_state_ms_p50"] < 1000  # type: ignore[operator]
    registry = LocalRegistry(data / "workers" / "up-0" / "registry.sqlite")
    assert len(registry.records()) == direct.episodes + gateway.episodes  # every episode recorded over there


def test_bench_load_names_what_a_running_deployment_needs() -> None:
    import typer
    from typer.testing import CliRunner

    from vrobotix.up_cli import bench_load

    app = typer.Typer()
    app.command()(bench_load)
    for argv, says in (
        (["--connect", "tcp/127.0.0.1:7447", "--workers", "2"], "--workers starts workers here"),
        (["--url", "ws://127.0.0.1:8765", "--token", "t", "--via", "gateway"], "give its Zenoh endpoints"),
        (["--connect", "tcp/127.0.0.1:7447", "--via", "gateway"], "needs the gateway's --url"),
        (["--connect", "tcp/127.0.0.1:7447", "--url", "ws://127.0.0.1:8765", "--token", "t"], "add --via gateway"),
    ):
        result = CliRunner().invoke(app, argv)
        assert result.exit_code == 2, (argv, result.output)
        assert says in " ".join(result.output.replace("│", " ").split()), (argv, result.output)  # rich wraps it
