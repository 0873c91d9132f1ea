"""`vrobotix bench load --via gateway`: the load benchmark through the WebSocket gateway.

The same stack as `vrobotix up` (session service process with its embedded router, sim-worker processes), and N
gateway fake headsets (GatewayClient, scripted operators at 72 Hz) on one event loop in this process, playing
episodes back to back for the given time. Reports the fields of the Zenoh benchmark (vrx_sim.worker.loadbench):
the bare Zenoh round trip is measured in the same run (a query to an echo queryable through the same router),
latency is input sent -> state received through gateway and Zenoh both ways.
"""

from __future__ import annotations

import asyncio
import gc
import statistics
import time
from pathlib import Path

import zenoh

from vrx.v1 import worker_pb2
from vrx_schemas import keys
from vrx_session.auth import LocalTokens
from vrx_session.client import GatewayClient
from vrx_session.stack import UpStack, free_port, wait_for
from vrx_sim.worker import cpu
from vrx_sim.worker.client import ClientError, EpisodeReport, RecordedInputs, record_inputs
from vrx_sim.worker.loadbench import RTT_KEY, LoadBenchResult, ProcessCPU, run_folder
from vrx_sim.worker.settings import ZenohSettings

INPUT_KINDS = ("scripted", "recorded")


def _loads(session: zenoh.Session) -> list[worker_pb2.WorkerLoad]:
    out = []
    for reply in session.get(keys.ALL_WORKER_LOADS, timeout=5.0, consolidation=zenoh.ConsolidationMode.NONE):
        if reply.ok is not None:
            out.append(worker_pb2.WorkerLoad.FromString(reply.ok.payload.to_bytes()))
    return out


def _rtt_us(session: zenoh.Session, samples: int = 300) -> float:
    times = []
    for _ in range(samples):
        t0 = time.perf_counter_ns()
        if any(reply.ok is not None for reply in session.get(RTT_KEY, timeout=2.0)):
            times.append((time.perf_counter_ns() - t0) / 1e3)
    return float(statistics.median(times)) if times else float("nan")


async def _operators(
    url: str, token: str, operators: int, seconds: float, task: str, recordings: list[RecordedInputs]
) -> tuple[list[EpisodeReport], int]:
    reports: list[EpisodeReport] = []
    errors = 0
    stop_at = time.monotonic() + seconds

    async def operator(k: int) -> None:
        nonlocal errors
        seed = 1000 * k
        await asyncio.sleep(0.05 * k)  # people do not all press start in the same millisecond
        try:
            async with GatewayClient(url, token, timeout_s=30.0) as client:
                await client.open_session(task)
                i = 0
                while time.monotonic() < stop_at:
                    left = max(1.0, stop_at - time.monotonic())
                    rec = recordings[(k + i) % len(recordings)] if recordings else None
                    episode_seed = rec.seed if rec is not None else seed + i
                    reports.append(await client.run_episode(task, episode_seed, max_wall_s=left, recorded=rec))
                    i += 1
        except (ClientError, OSError):
            errors += 1

    await asyncio.gather(*(operator(k) for k in range(operators)))
    return reports, errors


def recordings_for(task: str, count: int) -> list[RecordedInputs]:
    """Recorded operator inputs of seeds 0..count-1 (computed before the measured run)."""
    return [record_inputs(task, seed) for seed in range(count)]


def run_gateway_load_bench(
    operators: int = 8, seconds: float = 20.0, workers: int = 2, task: str = "push", inputs: str = "scripted"
) -> LoadBenchResult:
    """inputs: 'scripted' (the closed-loop scripted operator per headset) or 'recorded' (its inputs recorded
    offline and played back open loop: the cheap fake headset)."""
    if inputs not in INPUT_KINDS:
        raise ValueError(f"inputs must be one of {', '.join(INPUT_KINDS)}, not {inputs!r}")
    recordings = recordings_for(task, min(operators, 8)) if inputs == "recorded" else []
    with run_folder("vrx-gwload-") as root:
        return _gateway_run(root, operators, seconds, workers, task, recordings)


def _gateway_run(
    root: Path, operators: int, seconds: float, workers: int, task: str, recordings: list[RecordedInputs]
) -> LoadBenchResult:
    stack = UpStack(
        root,
        workers=workers,
        port=free_port(),
        zenoh_port=free_port(),
        capacity=-(-operators // workers) + 1,
        preload=f"panda/{task}",
    )
    token = LocalTokens(root / "session" / "tokens.json").add("load")
    stack.start()
    observer: zenoh.Session | None = None
    echo: zenoh.Session | None = None
    policy: int | None = None
    try:
        policy = cpu.background_thread()  # the headsets stand in for machines elsewhere, as in the Zenoh benchmark
        observer = zenoh.open(ZenohSettings(connect=[stack.endpoint], listen=["tcp/127.0.0.1:0"]).config())
        echo = zenoh.open(ZenohSettings(connect=[stack.endpoint], listen=["tcp/127.0.0.1:0"]).config())
        echo_q = echo.declare_queryable(RTT_KEY, lambda q: q.reply(RTT_KEY, b"x"))
        obs = observer
        wait_for(
            f"{workers} workers with the {task} scene",
            lambda: sum(f"panda/{task}" in ld.scenes for ld in _loads(obs)) >= workers,
            120.0,
        )
        time.sleep(1.0)
        rtt = _rtt_us(observer)
        samples: list[worker_pb2.WorkerLoad] = []
        headsets_cpu = ProcessCPU()
        assert stack.service is not None
        service_cpu = ProcessCPU(stack.service.pid)
        done = False

        def sample_loads() -> None:
            deadline = time.monotonic() + seconds
            while not done and time.monotonic() < deadline:
                time.sleep(1.0)
                samples.extend(ld for ld in _loads(obs) if ld.sessions)
            headsets_cpu.stop()
            service_cpu.stop()

        async def main() -> tuple[list[EpisodeReport], int]:
            sampler = asyncio.get_running_loop().run_in_executor(None, sample_loads)
            out = await _operators(stack.url, token, operators, seconds, task, recordings)
            await sampler
            return out

        gc.freeze()  # as the Zenoh benchmark: the set-up stays, full collections would stall the headsets' timing
        headsets_cpu.start()
        service_cpu.start()
        reports, errors = asyncio.run(main())
        done = True
        loads = _loads(observer)
        echo_q.undeclare()  # type: ignore[no-untyped-call]
    finally:
        cpu.set_thread_policy(policy)
        stack.stop()
        for s in (observer, echo):
            if s is not None:
                s.close()  # type: ignore[no-untyped-call]
    return LoadBenchResult.summarize(
        operators=operators,
        workers=workers,
        seconds=seconds,
        samples=samples,
        loads=loads,
        reports=reports,
        rtt_us=rtt,
        registries=[root / "workers" / wid / "registry.sqlite" for wid in stack.worker_ids()],
        client_errors=errors,
        headsets_cpu_cores=headsets_cpu.cores,
        service_cpu_cores=service_cpu.cores,
    )
