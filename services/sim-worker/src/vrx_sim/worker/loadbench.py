"""`vrobotix bench load`: worker processes on this machine, N fake headsets over Zenoh, one JSON line.

Workers run as real processes (python -m vrx_sim.worker), each listening on its own loopback port; the fake
headsets (HeadsetClient, scripted operators at 72 Hz) run in this process, one thread each, and play episodes
back to back for the given time, their frames sent by one thread (FramePump) for all of them. The
bare Zenoh round trip (a queryable echo on the same network) is measured in the same run as the baseline.
Workers are then drained, so their trajectories are uploaded and registered; the run's folder (trajectories,
worker logs) is removed once they are counted (see run_folder).
"""

from __future__ import annotations

import gc
import math
import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import zenoh

from vrx.v1 import worker_pb2
from vrx_schemas import keys
from vrx_sim.storage import LocalRegistry
from vrx_sim.worker import cpu
from vrx_sim.worker.client import ClientError, EpisodeReport, FramePump, HeadsetClient, RecordedInputs, record_inputs
from vrx_sim.worker.settings import ZenohSettings

RTT_KEY = "vrx/bench/echo"
INPUT_KINDS = ("scripted", "recorded")


@dataclass(frozen=True)
class LoadBenchResult:
    operators: int
    workers: int
    seconds: float
    tick_rate_p50_hz: float
    late_ticks_pct: float
    input_to_state_ms_p50: float
    input_to_state_ms_p99: float
    zenoh_rtt_us_p50: float
    dropped_frames: int
    trajectories_uploaded: int
    episodes: int
    episodes_succeeded: int
    client_errors: int
    # How near the machine was to its limit: the share of wall time the busy workers' ticks took (per second,
    # median; 100 leaves no time between ticks) and the cores the fake headsets themselves used (this process:
    # its headsets and its Zenoh runtime). They stand in for machines elsewhere; on one machine they compete
    # with the workers for the same cores.
    tick_busy_pct: float
    headsets_cpu_cores: float
    # Through the gateway: the cores of the session service's process (gateway, router, assignment); None direct.
    service_cpu_cores: float

    @classmethod
    def summarize(
        cls,
        *,
        operators: int,
        workers: int,
        seconds: float,
        samples: Sequence[worker_pb2.WorkerLoad],
        loads: Sequence[worker_pb2.WorkerLoad],
        reports: Sequence[EpisodeReport],
        rtt_us: float,
        registries: Iterable[Path],
        client_errors: int,
        headsets_cpu_cores: float = math.nan,
        service_cpu_cores: float = math.nan,
    ) -> LoadBenchResult:
        """The result of a run (either benchmark) from what it sampled: the loads of busy workers once a second
        while the headsets played (their tick rates and busy shares), the workers' final loads, every headset's
        episode reports, the workers' registries (those that exist) and the cores the headsets' process and the
        session service used while they played (`ProcessCPU`)."""
        latencies = np.array([ms for r in reports for ms in r.latency_ms])
        return cls(
            operators=operators,
            workers=workers,
            seconds=seconds,
            tick_rate_p50_hz=float(np.median([ld.tick_rate_hz for ld in samples])) if samples else float("nan"),
            late_ticks_pct=float(np.mean([ld.late_ticks_pct for ld in loads])) if loads else float("nan"),
            input_to_state_ms_p50=float(np.percentile(latencies, 50)) if latencies.size else float("nan"),
            input_to_state_ms_p99=float(np.percentile(latencies, 99)) if latencies.size else float("nan"),
            zenoh_rtt_us_p50=rtt_us,
            dropped_frames=sum(r.dropped_frames for r in reports),
            trajectories_uploaded=sum(len(LocalRegistry(p).records()) for p in registries if p.exists()),
            episodes=len(reports),
            episodes_succeeded=sum(r.success for r in reports),
            client_errors=client_errors,
            tick_busy_pct=float(np.median([ld.tick_busy_pct for ld in samples])) if samples else float("nan"),
            headsets_cpu_cores=headsets_cpu_cores,
            service_cpu_cores=service_cpu_cores,
        )

    def to_json(self) -> dict[str, object]:
        """Rounded; a value that could not be measured (NaN) becomes null, as JSON has no NaN."""
        return {
            k: (round(v, 3) if math.isfinite(v) else None) if isinstance(v, float) else v
            for k, v in asdict(self).items()
        }


class ProcessCPU:
    """The cores a process used (CPU seconds of every thread, user and system, per wall second) from start() to
    the first stop(); NaN until then, and where it cannot be read. This process by default; another one by pid
    (read from Linux's /proc)."""

    def __init__(self, pid: int | None = None) -> None:
        self.pid = pid
        self._start: tuple[float, float] | None = None
        self.cores = math.nan

    def _now(self) -> tuple[float, float]:
        if self.pid is None:
            t = os.times()
            return t.user + t.system, time.monotonic()
        try:
            stat = Path(f"/proc/{self.pid}/stat").read_text()
        except OSError:  # not Linux, or the process has gone
            return math.nan, time.monotonic()
        fields = stat[stat.rindex(")") + 2 :].split()  # after the command name, which may hold spaces
        return (int(fields[11]) + int(fields[12])) / _CLOCK_TICKS, time.monotonic()  # utime + stime

    def start(self) -> None:
        self._start = self._now()

    def stop(self) -> None:
        if self._start is None or math.isfinite(self.cores):
            return
        (cpu0, wall0), (cpu1, wall1) = self._start, self._now()
        self.cores = (cpu1 - cpu0) / (wall1 - wall0) if wall1 > wall0 else math.nan


_CLOCK_TICKS = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_port(port: int, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.2)
    raise RuntimeError(f"a worker did not listen on port {port} within {timeout_s:.0f} s")


def _zenoh_rtt_us(session: zenoh.Session, samples: int = 300) -> float:
    """Median round trip of a tiny query to the echo queryable (another session on the same network)."""
    times = []
    for _ in range(samples):
        t0 = time.perf_counter_ns()
        if any(reply.ok is not None for reply in session.get(RTT_KEY, timeout=2.0)):
            times.append((time.perf_counter_ns() - t0) / 1e3)
    if len(times) < samples // 2:
        raise RuntimeError(f"the Zenoh echo answered {len(times)} of {samples} queries")
    return float(statistics.median(times))


def _load(session: zenoh.Session, worker_id: str) -> worker_pb2.WorkerLoad | None:
    for reply in session.get(keys.worker_load(worker_id), timeout=5.0):
        if reply.ok is not None:
            return worker_pb2.WorkerLoad.FromString(reply.ok.payload.to_bytes())
    return None


@contextmanager
def run_folder(prefix: str) -> Iterator[Path]:
    """A scratch folder for one benchmark run: removed once the run succeeded (its trajectories take ~12 MB per
    episode), kept and named in the error when it failed (the worker logs are in it)."""
    root = Path(tempfile.mkdtemp(prefix=prefix))
    try:
        yield root
    except BaseException as exc:
        exc.add_note(f"the run's folder (worker logs, trajectories) is kept: {root}")
        raise
    shutil.rmtree(root, ignore_errors=True)


def run_load_bench(
    operators: int = 8, seconds: float = 20.0, workers: int = 2, task: str = "push", inputs: str = "scripted"
) -> LoadBenchResult:
    """inputs: 'scripted' (the closed-loop scripted operator per headset) or 'recorded' (its inputs recorded
    offline before the run and played back open loop: a fake headset that costs little more than its I/O)."""
    if inputs not in INPUT_KINDS:
        raise ValueError(f"inputs must be one of {', '.join(INPUT_KINDS)}, not {inputs!r}")
    recordings = [record_inputs(task, seed) for seed in range(min(operators, 8))] if inputs == "recorded" else []
    with run_folder("vrx-load-") as root:
        return _zenoh_run(root, operators, seconds, workers, task, recordings)


def _zenoh_run(
    root: Path, operators: int, seconds: float, workers: int, task: str, recordings: list[RecordedInputs]
) -> LoadBenchResult:
    ports = [_free_port() for _ in range(workers)]
    capacity = -(-operators // workers) + 1
    procs = []
    for i, port in enumerate(ports):
        env = {
            **os.environ,
            "VRX_ZENOH_LISTEN": f"tcp/127.0.0.1:{port}",
            "VRX_WORKER_WORKER_ID": f"load-{i}",
            "VRX_WORKER_CAPACITY": str(capacity),
            "VRX_WORKER_PRELOAD": f"panda/{task}",
            "VRX_WORKER_DRAIN_TIMEOUT_S": "5",
            "VRX_SIM_DATA_DIR": str(root / f"worker{i}"),
        }
        (root / f"worker{i}").mkdir(parents=True, exist_ok=True)
        with (root / f"worker{i}" / "worker.log").open("wb") as log_file:  # JSON logs, tick stats included
            procs.append(
                subprocess.Popen([sys.executable, "-m", "vrx_sim.worker"], env=env, stdout=log_file, stderr=log_file)
            )
    session: zenoh.Session | None = None
    headsets_cpu = ProcessCPU()
    stack = ExitStack()
    # The headsets stand in for machines elsewhere: from here this process's threads (the headsets' and Zenoh's,
    # whose runtime starts with the first session) never preempt a worker's tick thread when they wake (see
    # vrx_sim.worker.cpu). The workers started above set their own policies.
    policy = cpu.background_thread()
    echo_port = _free_port()
    echo = zenoh.open(ZenohSettings(connect=[], listen=[f"tcp/127.0.0.1:{echo_port}"]).config())
    echo_queryable = echo.declare_queryable(RTT_KEY, lambda q: q.reply(RTT_KEY, b"x"))
    try:
        for port in ports:
            _wait_port(port, 60)
        endpoints = [f"tcp/127.0.0.1:{p}" for p in [*ports, echo_port]]
        session = zenoh.open(ZenohSettings(connect=endpoints, listen=["tcp/127.0.0.1:0"]).config())
        for i in range(workers):  # wait until every worker lists the scene (compiled, its first episode warmed)
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                ld = _load(session, f"load-{i}")
                if ld is not None and f"panda/{task}" in ld.scenes:
                    break
                time.sleep(0.3)
        time.sleep(2.0)
        rtt = _zenoh_rtt_us(session)
        reports: list[EpisodeReport] = []
        errors = [0]
        lock = threading.Lock()
        stop_at = time.monotonic() + seconds

        def operator(k: int) -> None:
            assert session is not None
            seed = 1000 * k
            try:
                with HeadsetClient(session, f"load-{k % workers}", operator_id=f"load-op-{k}") as client:
                    i = 0
                    while time.monotonic() < stop_at:
                        left = max(1.0, stop_at - time.monotonic())
                        rec = recordings[(k + i) % len(recordings)] if recordings else None
                        episode_seed = rec.seed if rec is not None else seed + i
                        report = client.run_episode(task, episode_seed, max_wall_s=left, recorded=rec, pump=pump)
                        with lock:
                            reports.append(report)
                        i += 1
            except ClientError:
                with lock:
                    errors[0] += 1

        threads = [threading.Thread(target=operator, args=(k,), daemon=True) for k in range(operators)]
        pump = stack.enter_context(FramePump())  # one thread sends every headset's frames
        gc.freeze()  # the set-up (recordings, imports) stays: full collections would stall the headsets' timing
        headsets_cpu.start()
        for t in threads:
            t.start()
        samples: list[worker_pb2.WorkerLoad] = []  # once a second while the operators play: what they experience
        while any(t.is_alive() for t in threads) and time.monotonic() < stop_at + 120:
            time.sleep(1.0)
            if time.monotonic() < stop_at:
                samples += [ld for i in range(workers) if (ld := _load(session, f"load-{i}")) is not None]
            else:
                headsets_cpu.stop()  # the playing time is over (the first call counts)
        headsets_cpu.stop()
        loads = [ld for i in range(workers) if (ld := _load(session, f"load-{i}")) is not None]
    finally:
        stack.close()
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=90)
            except subprocess.TimeoutExpired:
                p.kill()
        if session is not None:
            session.close()  # type: ignore[no-untyped-call]
        cpu.set_thread_policy(policy)
        echo_queryable.undeclare()  # type: ignore[no-untyped-call]
        echo.close()  # type: ignore[no-untyped-call]
    return LoadBenchResult.summarize(
        operators=operators,
        workers=workers,
        seconds=seconds,
        samples=samples,
        loads=loads,
        reports=reports,
        rtt_us=rtt,
        registries=[root / f"worker{i}" / "registry.sqlite" for i in range(workers)],
        client_errors=errors[0],
        headsets_cpu_cores=headsets_cpu.cores,
    )
