"""`vrobotix bench load --via gateway`: the load benchmark through the WebSocket gateway.

The same stack as `vrobotix up` (session service process with its embedded router, sim-worker processes), and N
gateway fake headsets (GatewayClient, scripted operators at 72 Hz) on one event loop in this process, playing
episodes back to back for the given time. Reports the fields of the Zenoh benchmark (vrx_sim.worker.loadbench):
the bare Zenoh round trip is measured in the same run (a query to an echo queryable through the same router),
latency is input sent -> state received through gateway and Zenoh both ways. Given a running deployment's
gateway url, a token and its router's endpoints, only the headsets run here (on another machine than the workers).
"""

from __future__ import annotations

import asyncio
import gc
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import httpx
import zenoh
from prometheus_client.parser import text_string_to_metric_families

from vrx.v1 import worker_pb2
from vrx_session import eventloop
from vrx_session.auth import LocalTokens
from vrx_session.client import GatewayClient
from vrx_session.stack import UpStack, free_port, wait_for
from vrx_sim.worker import cpu, schedtrace
from vrx_sim.worker.client import ClientError, EpisodeReport, RecordedInputs
from vrx_sim.worker.loadbench import (
    INPUT_KINDS,
    RTT_KEY,
    SCHED_TRACE_FILE,
    START_SPACING_S,
    LoadBenchResult,
    PlayMeters,
    ProcessCPU,
    RttProbe,
    WakeProbe,
    all_loads,
    recordings_for,
    refuse_keep_on_deployment,
    refuse_trace_on_deployment,
    run_folder,
    zenoh_rtt_us,
)
from vrx_sim.worker.settings import ZenohSettings

log = logging.getLogger(__name__)


async def _operators(
    url: str, token: str, operators: int, seconds: float, task: str, recordings: list[RecordedInputs]
) -> tuple[list[EpisodeReport], int]:
    reports: list[EpisodeReport] = []
    errors = 0
    stop_at = time.monotonic() + seconds

    async def operator(k: int) -> None:
        nonlocal errors
        seed = 1000 * k
        await asyncio.sleep(START_SPACING_S * k)  # people do not all press start in the same millisecond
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
        except (ClientError, OSError) as exc:  # counted in the line; named here, on stderr
            errors += 1
            log.warning("headset %d gave up: %s: %s", k, type(exc).__name__, exc)

    await asyncio.gather(*(operator(k) for k in range(operators)))
    return reports, errors


def run_gateway_load_bench(
    operators: int = 8,
    seconds: float = 20.0,
    workers: int = 2,
    task: str = "push",
    inputs: str = "scripted",
    connect: Sequence[str] = (),
    url: str = "",
    token: str = "",
    keep: Path | None = None,
    sched_trace: bool = False,
) -> LoadBenchResult:
    """inputs: 'scripted' (the closed-loop scripted operator per headset) or 'recorded' (its inputs recorded
    offline and played back open loop: the cheap fake headset). url, token and connect: a running deployment's
    gateway (ws://host:port), an operator token of it and its Zenoh router's endpoints (for the workers' loads
    and the round trip): nothing is started here but the headsets; service_cpu_cores and trajectories_uploaded
    are then null (the service and the registries are not on this machine). keep: the run's folder (the service's
    and the workers' logs, the object store) is this one, left in place (run_folder). sched_trace: the kernel's
    scheduler trace of the playing time, as the Zenoh benchmark's (vrx_sim.worker.loadbench.run_load_bench)."""
    if inputs not in INPUT_KINDS:
        raise ValueError(f"inputs must be one of {', '.join(INPUT_KINDS)}, not {inputs!r}")
    if (url or token or connect) and not (url and token and connect):
        raise ValueError("a running deployment needs its gateway url, an operator token and its Zenoh endpoints")
    recordings = recordings_for(task, min(operators, 8)) if inputs == "recorded" else []
    if url:
        refuse_keep_on_deployment(keep)
        refuse_trace_on_deployment(sched_trace)
        return _gateway_run(Deployment(url, token, list(connect)), operators, seconds, task, recordings)
    if sched_trace:
        schedtrace.check()  # before the stack starts
    with run_folder("vrx-gwload-", keep) as root:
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
        try:
            assert stack.service is not None
            here = Deployment(stack.url, token, [stack.endpoint], service_pid=stack.service.pid, workers=workers)
            return _gateway_run(
                here,
                operators,
                seconds,
                task,
                recordings,
                before_count=stack.stop,
                registries=lambda: [root / "workers" / wid / "registry.sqlite" for wid in stack.worker_ids()],
                sched_trace=root / SCHED_TRACE_FILE if sched_trace else None,
            )
        finally:
            stack.stop()


@dataclass(frozen=True)
class Deployment:
    """Where the gateway headsets play: the gateway's url, an operator token, the Zenoh endpoints of its router;
    on this machine also the service's pid (its CPU is measured) and how many workers to wait for."""

    url: str
    token: str
    endpoints: list[str]
    service_pid: int | None = None
    workers: int | None = None  # None: the live workers with the scene, however many


def _gateway_run(
    where: Deployment,
    operators: int,
    seconds: float,
    task: str,
    recordings: list[RecordedInputs],
    before_count: Callable[[], None] | None = None,
    registries: Callable[[], list[Path]] | None = None,
    sched_trace: Path | None = None,
) -> LoadBenchResult:
    scene = f"panda/{task}"
    meters = PlayMeters(sched=schedtrace.SchedTrace(sched_trace) if sched_trace is not None else None)
    observer: zenoh.Session | None = None
    echo: zenoh.Session | None = None
    policy: int | None = None
    probe = WakeProbe(seconds)  # the bare deadline beside the workers: on this machine only
    try:
        # The headsets stand in for machines elsewhere, as in the Zenoh benchmark, but stay SCHED_BATCH beside
        # real-time workers too (see vrx_sim.worker.loadbench.headsets_thread): real-time, they preempt the
        # gateway, fair-scheduled between them and the workers. 40 operators, two alternating pairs: p99
        # input-to-state 102 / 904 ms real-time against 61 / 170 ms SCHED_BATCH.
        policy = cpu.background_thread()
        client = ZenohSettings(mode="client", connect=where.endpoints)
        observer = zenoh.open(client.config())
        echo = zenoh.open(client.config())
        echo_q = echo.declare_queryable(RTT_KEY, lambda q: q.reply(RTT_KEY, b"x"))
        obs = observer
        wanted = where.workers or 1
        wait_for(
            f"{wanted} worker(s) with the {task} scene",
            lambda: sum(scene in ld.scenes for ld in all_loads(obs)) >= wanted,
            120.0,
        )
        time.sleep(1.0)
        rtt = zenoh_rtt_us(observer)
        here = where.service_pid is not None  # the workers are on this machine
        meters.service = ProcessCPU(where.service_pid) if here else None
        if here:
            meters.measure_bare_tick(task)
        before = all_loads(observer)
        samples: list[worker_pb2.WorkerLoad] = []
        done = False

        def sample_loads() -> None:
            deadline = time.monotonic() + seconds
            while not done and time.monotonic() < deadline:
                time.sleep(1.0)
                samples.extend(ld for ld in all_loads(obs) if ld.sessions)
            meters.stop()

        async def main() -> tuple[list[EpisodeReport], int]:
            sampler = asyncio.get_running_loop().run_in_executor(None, sample_loads)
            out = await _operators(where.url, where.token, operators, seconds, task, recordings)
            await sampler
            return out

        dropped_before = gateway_states_dropped(where.url)
        gc.freeze()  # as the Zenoh benchmark: the set-up stays, full collections would stall the headsets' timing
        if where.service_pid is not None:
            probe.start()
        meters.start()
        with RttProbe(observer, until=time.monotonic() + seconds) as loaded:
            reports, errors = eventloop.run(main())  # as the gateway's: the headsets' loop costs less CPU
        done = True
        after = all_loads(observer)
        dropped_after = gateway_states_dropped(where.url)
        bare_late, bare_late_host = probe.late_pcts()
        if here:
            meters.measure_bare_tick(task)
        echo_q.undeclare()  # type: ignore[no-untyped-call]
    finally:
        probe.close()
        meters.close()
        cpu.set_thread_policy(policy)
        for s in (observer, echo):
            if s is not None:
                s.close()  # type: ignore[no-untyped-call]
    if before_count is not None:
        before_count()
    return LoadBenchResult.summarize(
        operators=operators,
        workers=len({ld.worker_id for ld in after if scene in ld.scenes}),
        seconds=seconds,
        samples=samples,
        before=before,
        after=after,
        reports=reports,
        rtt_us=rtt,
        loaded_rtt_us=loaded.rtt_us,
        registries=registries() if registries is not None else None,
        client_errors=errors,
        meters=meters,
        bare_late_ticks_pct=bare_late,
        bare_late_ticks_host_pct=bare_late_host,
        one_clock=where.service_pid is not None,
        headsets_realtime=False,
        gateway_states_dropped=(
            round(dropped_after - dropped_before) if dropped_before is not None and dropped_after is not None else None
        ),
    )


def gateway_states_dropped(url: str) -> float | None:
    """The states the gateway at url (ws://host:port) has dropped so far for clients that fell behind (its
    /metrics, vrx_session_states_dropped_total); None where it cannot be read (a deployment that does not serve
    /metrics to this machine)."""
    metrics = "http" + url.removeprefix("ws") + "/metrics"
    try:
        text = httpx.get(metrics, timeout=5.0).raise_for_status().text
    except httpx.HTTPError:
        log.warning("the gateway's metrics could not be read: its dropped states are not counted", exc_info=True)
        return None
    for family in text_string_to_metric_families(text):
        for sample in family.samples:
            if sample.name == "vrx_session_states_dropped_total":
                return float(sample.value)
    return None
