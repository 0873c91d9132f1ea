"""Faults with real processes: a sim-worker SIGKILLed mid-episode (the operator is moved to another worker within
2 s; the killed worker's spool registers the partial trajectory as interrupted when it restarts), and a SIGKILLed
session service (the client reconnects with its resume token and the same worker session goes on)."""

from __future__ import annotations

import asyncio
import os
import signal
import time
from pathlib import Path
from typing import Any

from vrx.v1 import worker_pb2
from vrx_session.client import GatewayClient
from vrx_session.stack import free_port, port_open, wait_for
from vrx_sim.storage import LocalRegistry

WAIT_S = 60.0


def compiled(service: Any, worker_id: str) -> bool:
    loads = {ld.worker_id: ld for ld in service.app.service.directory.loads()}
    ld: worker_pb2.WorkerLoad | None = loads.get(worker_id)
    return ld is not None and "panda/push" in ld.scenes


def test_worker_killed_mid_episode_moves_the_operator_and_its_spool_registers_the_partial_episode(
    service: Any, processes: Any, tmp_path: Path
) -> None:
    dirs = {wid: tmp_path / wid for wid in ("fk-a", "fk-b")}
    procs = {wid: processes.worker(service.zenoh_endpoint, wid, d) for wid, d in dirs.items()}
    for wid in dirs:
        wait_for(f"worker {wid} with its scene", lambda wid=wid: compiled(service, wid), WAIT_S)
    token = service.tokens.add("op-kill")
    warm_token = service.tokens.add("op-warm")

    killed_at: list[float] = []

    async def scenario() -> tuple[GatewayClient, Any, Any, float]:
        async with (
            GatewayClient(service.url, token, timeout_s=WAIT_S) as c,
            GatewayClient(service.url, warm_token, timeout_s=WAIT_S) as other,
        ):
            first = await c.open_session("push")
            second = await other.open_session("push")
            assert {first.worker_id, second.worker_id} == set(dirs)  # least loaded: one each
            # the other worker has recorded an episode already (its first recording compresses the model)
            assert (await other.start("push", seed=9)).ok
            await asyncio.sleep(0.5)
            assert (await other.end("warm-up over")).ok
            episode = asyncio.create_task(c.run_episode("push", seed=4, max_wall_s=40.0))
            while c._last_tick < 100 and not episode.done():  # 1 s into the episode (its start can take a while)
                await asyncio.sleep(0.05)
            procs[first.worker_id].send_signal(signal.SIGKILL)
            killed_at.append(time.perf_counter())
            report = await asyncio.wait_for(episode, WAIT_S)
            assigned = await c.wait_session(WAIT_S)
            assert assigned is not None
            started = await c.start("push", seed=5)
            assert started.ok, started.error
            state = await c.wait_state(WAIT_S)
            t_state = time.perf_counter()
            assert state is not None
            assert (await c.end("test over")).ok
            return c, report, first, t_state

    client, report, first, t_state = asyncio.run(scenario())
    assert report.status == "interrupted" and report.states > 50, report.summary()
    moved = client.assigned
    assert moved is not None and moved.worker_id != first.worker_id and moved.session_id != first.session_id
    assert moved.reason == f"worker lost: {first.worker_id}"
    assert client.moves.reassigned == 1
    took = t_state - client.moves.worker_lost_at[0]
    told = client.moves.worker_lost_at[0] - killed_at[0]
    print(f"SIGKILL -> WORKER_LOST notice {told:.3f} s; notice -> the new session's first state {took:.3f} s")
    assert told < 2.0, f"the operator was told {told:.2f} s after the worker was killed"
    assert took < 2.0, f"from the WORKER_LOST notice to the new session's first state: {took:.2f} s"
    metrics = service.app.service.metrics
    assert metrics.value("vrx_session_reassignments_total") == 1
    # The killed worker restarts on its spool: the partial trajectory is uploaded and registered as interrupted.
    killed = first.worker_id
    processes.worker(service.zenoh_endpoint, killed, dirs[killed])
    registry = dirs[killed] / "registry.sqlite"
    wait_for(
        "the interrupted trajectory to be registered",
        lambda: registry.exists() and any(r.episode_id == report.episode_id for r in LocalRegistry(registry).records()),
        WAIT_S,
    )
    (record,) = [r for r in LocalRegistry(registry).records() if r.episode_id == report.episode_id]
    assert record.interrupted and record.status == "interrupted", record
    assert record.ticks > 50 and (dirs[killed] / "objects" / record.object_key).is_file()


def test_session_service_restart_the_client_resumes_the_same_worker_session(processes: Any, tmp_path: Path) -> None:
    port, zport = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    env = {
        **os.environ,
        "VRX_SESSION_PORT": str(port),
        "VRX_SESSION_ZENOH_LISTEN": endpoint,
        "VRX_SESSION_DATA_DIR": str(tmp_path / "session"),
    }
    from vrx_session.auth import LocalTokens

    token = LocalTokens(tmp_path / "session" / "tokens.json").add("op-restart")
    log_path = tmp_path / "session.log"
    svc = processes.service(env, log_path)
    processes.worker(endpoint, "rs-w", tmp_path / "rs-w")
    wait_for("the service to listen", lambda: port_open(port), WAIT_S)
    url = f"ws://127.0.0.1:{port}"

    async def scenario() -> tuple[GatewayClient, Any, Any, int, Any]:
        nonlocal svc
        async with GatewayClient(url, token, timeout_s=WAIT_S, reconnect_s=WAIT_S) as c:
            for _ in range(int(WAIT_S)):  # the worker joins the router and compiles its scene
                try:
                    first = await c.open_session("push")
                    break
                except Exception:
                    await asyncio.sleep(1.0)
            episode = asyncio.create_task(c.run_episode("push", seed=6, max_wall_s=45.0))
            while c._last_tick < 60 and not episode.done():  # well into the episode
                await asyncio.sleep(0.05)
            tick_at_kill = c._last_tick
            svc.send_signal(signal.SIGKILL)
            svc.wait()
            svc = processes.service(env, log_path)
            report = await asyncio.wait_for(episode, 90.0)
            return c, first, report, tick_at_kill, c.assigned

    client, first, report, tick_at_kill, after = asyncio.run(scenario())
    assert client.moves.reconnects >= 1 and client.moves.resumed == 1, client.moves
    assert after.session_id == first.session_id and after.worker_id == "rs-w" and after.resumed
    assert report.status in ("succeeded", "failed", "ended") and report.episode_id, report.summary()
    assert tick_at_kill > 50 and report.last_tick > tick_at_kill + 100, report.summary()  # the same episode went on
    text = log_path.read_text()
    assert text.count('"msg": "listening"') == 2 and '"msg": "session resumed"' in text
