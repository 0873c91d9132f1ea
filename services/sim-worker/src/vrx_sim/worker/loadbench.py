"""`vrobotix bench load`: worker processes on this machine, N fake headsets over Zenoh, one JSON line.

Workers run as real processes (python -m vrx_sim.worker), each listening on its own loopback port; the fake
headsets (HeadsetClient, scripted operators at 72 Hz) run in this process, one thread each, and play episodes
back to back for the given time, their frames sent by one thread (FramePump) for all of them. The
bare Zenoh round trip (a queryable echo on the same network) is measured in the same run as the baseline, and so
is the bare deadline (`WakeProbe`: how late a thread with no work starts its ticks beside the workers).
Workers are then drained, so their trajectories are uploaded and registered; the run's folder (trajectories,
worker logs) is removed once they are counted, unless it is kept (see run_folder). With `connect` (a running
deployment's Zenoh endpoints) no worker is started: the headsets alone run here, as Zenoh clients of that
deployment's router, on the live workers that have the scene (the freest first), and late ticks are those of the
run on those workers.
"""

from __future__ import annotations

import gc
import json
import logging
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
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import zenoh

from vrx.v1 import worker_pb2
from vrx_schemas import keys
from vrx_sim.quantiles import percentile
from vrx_sim.settings import SimWorkerSettings
from vrx_sim.storage import LocalRegistry
from vrx_sim.worker import cpu, schedtrace
from vrx_sim.worker.client import ClientError, EpisodeReport, FramePump, HeadsetClient, RecordedInputs, record_inputs
from vrx_sim.worker.settings import DEPLOYED_REALTIME_PRIORITY, WorkerSettings, ZenohSettings, spread_phase
from vrx_sim.world import shared_world

log = logging.getLogger(__name__)

RTT_KEY = "vrx/bench/echo"
RTT_PROBE_PERIOD_S = 0.02
INPUT_KINDS = ("scripted", "recorded")


@dataclass(frozen=True)
class LoadBenchResult:
    operators: int
    workers: int
    seconds: float
    tick_rate_p50_hz: float
    late_ticks_pct: float
    # Of the working ticks, those late by the host: its hypervisor held the tick thread's virtual CPU for their
    # lateness (WorkerLoad.late_ticks_host); late_ticks_pct less this is the late share of the workers' own doing
    # and this machine's other threads'. 0 where the workers' kernel does not count what that needs.
    late_ticks_host_pct: float
    # Of the working ticks, those late but not by the host that started behind a long tick, its catch-up
    # (WorkerLoad.late_ticks_behind); late_ticks_pct less both: those that woke late.
    late_ticks_behind_pct: float
    # The baseline of late_ticks_pct: the late share of a thread that does nothing but wake for each deadline,
    # under the workers' policy, beside them for the run (`WakeProbe`); None where the workers are elsewhere.
    bare_late_ticks_pct: float
    bare_late_ticks_host_pct: float  # of the bare deadline's ticks, those late by the host (as late_ticks_host_pct)
    # The baseline of the ticks' cost: one bare MuJoCo tick of the scene (bare_tick_us), before and after the run
    # (their mean); None where the workers are elsewhere.
    bare_tick_us: float
    input_to_state_ms_p50: float
    input_to_state_ms_p99: float
    # Of those latencies, the p99 of the way back: from the state's making on its worker to its arrival (the
    # sending, the network, the headset's receiving; the rest is the input's way there, its wait for the tick and
    # the tick). None where the workers are elsewhere (two machines' clocks).
    state_return_ms_p99: float
    # Through the gateway, the p99 of that way back's first part: from the state's making to the gateway's
    # writing it to the headset's socket (ServerMessage.sent_ns); the rest is the socket and the headsets'
    # receiving. None over Zenoh, or where the workers are elsewhere.
    gateway_relay_ms_p99: float
    zenoh_rtt_us_p50: float
    # The same round trip while the headsets play (a query every RTT_PROBE_PERIOD_S from the headsets' process,
    # under their policy): what the machine's load alone makes of a message through that network and back,
    # nothing of the workers' ticks in it. The baseline of the latencies: their tail over this one's is ours.
    zenoh_rtt_loaded_ms_p50: float
    zenoh_rtt_loaded_ms_p99: float
    dropped_frames: int
    # Frames the fake headsets themselves skipped, their process behind its own frame clock (`next_frame`): no
    # input was sent for them. Above 0, the load generator was short of a core too, not only the workers.
    headset_frames_skipped: int
    trajectories_uploaded: int | None  # None: the workers' registries are not reachable from here
    episodes: int
    episodes_succeeded: int
    client_errors: int
    # How near the machine was to its limit: the share of wall time the busy workers' ticks took (per second,
    # median; 100 leaves no time between ticks) and the cores the fake headsets themselves used (this process:
    # its headsets and its Zenoh runtime). They stand in for machines elsewhere; on one machine they compete
    # with the workers for the same cores.
    tick_busy_pct: float
    # Of that tick time, the share the tick threads ran (median): below 100 they waited for the cores or the GIL.
    tick_oncpu_pct: float
    # The wall time of one session's tick (WorkerLoad.session_tick_us, median over the samples): with the tick
    # budget (VRX_WORKER_TICK_BUDGET_PCT) it sets how many sessions a worker takes on this machine now.
    session_tick_us: float
    # The busiest seconds: the 90th percentile of the same per-second shares. Ticks fall behind in those seconds
    # (near 100 a tick that overruns is caught up slowly, and every tick until then starts late).
    tick_busy_p90_pct: float
    # This machine while the headsets played (Linux's /proc/stat, every core): the share of its cores' time spent
    # working (neither idle nor waiting for I/O), and the share its hypervisor took for others (steal). Near 100,
    # nothing is left for the moment the ticks need more; None where it cannot be read.
    machine_busy_pct: float
    machine_steal_pct: float
    realtime: bool | None  # every busy worker's tick thread ran real-time (VRX_WORKER_REALTIME_PRIORITY)
    zenoh_realtime: bool | None  # and every one's Zenoh threads (VRX_WORKER_REALTIME_ZENOH)
    # The kernel's cap on real-time threads the workers ran under (WorkerLoad.realtime_cap_pct, the tightest; 95 by
    # default): past it, a core's real-time threads wait to the end of the second (vrx_sim.worker.cpu). None: none.
    realtime_cap_pct: float | None
    headsets_cpu_cores: float
    headsets_realtime: bool | None  # the headsets' process ran real-time (`headsets_thread`); None: not said
    # Through the gateway: the cores of the session service's process (gateway, router, assignment); None direct.
    service_cpu_cores: float
    # Through the gateway: the states the gateway itself dropped while the headsets played (a headset that fell
    # behind: past STATE_QUEUE_LIMIT queued the oldest goes; its /metrics), between episodes too, so it can exceed
    # dropped_frames (425 against 409 in one run); None direct.
    gateway_states_dropped: int | None = None
    # With a scheduler trace of the playing time (`--sched-trace`, vrx_sim.worker.schedtrace; None without): the
    # share of it in which two or more workers' tick threads ran at once, the p99 of the workers' Zenoh threads'
    # waits for a core, and of their waits over 2 ms the share in which every core ran a tick thread.
    ticks_overlap_pct: float | None = None
    zenoh_wait_ms_p99: float | None = None
    zenoh_waits_behind_ticks_pct: float | None = None

    @classmethod
    def summarize(
        cls,
        *,
        operators: int,
        workers: int,
        seconds: float,
        samples: Sequence[worker_pb2.WorkerLoad],
        before: Sequence[worker_pb2.WorkerLoad],
        after: Sequence[worker_pb2.WorkerLoad],
        reports: Sequence[EpisodeReport],
        rtt_us: float,
        loaded_rtt_us: Sequence[float] = (),
        registries: Iterable[Path] | None,
        client_errors: int,
        meters: PlayMeters | None = None,
        headsets_realtime: bool | None = None,
        bare_late_ticks_pct: float = math.nan,
        bare_late_ticks_host_pct: float = math.nan,
        one_clock: bool = True,
        gateway_states_dropped: int | None = None,
    ) -> LoadBenchResult:
        """The result of a run (either benchmark) from what it sampled: the loads of busy workers once a second
        while the headsets played (their tick rates and busy shares), the workers' loads before and after (late
        ticks are those of the run: `late_share_pct`), every headset's episode reports, the workers' registries
        (those that exist; None: not reachable from here, e.g. a deployment elsewhere), what `PlayMeters` measured
        of the playing time (the cores of the headsets' process, of the machine and of the session service, the
        bare MuJoCo tick) and the late share of the bare deadline beside the workers (`WakeProbe`); one_clock: the
        workers are on this machine (their stamps and the headsets' clock compare); gateway_states_dropped: the
        states the gateway dropped meanwhile (None: not through one, or not read)."""
        latencies = np.array([ms for r in reports for ms in r.latency_ms])
        returns = np.array([ms for r in reports for ms in r.return_ms]) if one_clock else np.array([])
        relays = np.array([ms for r in reports for ms in r.relay_ms]) if one_clock else np.array([])
        return cls(
            operators=operators,
            workers=workers,
            seconds=seconds,
            tick_rate_p50_hz=float(np.median([ld.tick_rate_hz for ld in samples])) if samples else float("nan"),
            late_ticks_pct=late_share_pct(before, after),
            late_ticks_host_pct=late_share_pct(before, after, "late_ticks_host"),
            late_ticks_behind_pct=late_share_pct(before, after, "late_ticks_behind"),
            bare_late_ticks_pct=bare_late_ticks_pct,
            bare_late_ticks_host_pct=bare_late_ticks_host_pct,
            bare_tick_us=meters.bare_tick_us if meters is not None else math.nan,
            input_to_state_ms_p50=percentile(latencies, 50),
            input_to_state_ms_p99=percentile(latencies, 99),
            state_return_ms_p99=percentile(returns, 99),
            gateway_relay_ms_p99=percentile(relays, 99),
            zenoh_rtt_us_p50=rtt_us,
            zenoh_rtt_loaded_ms_p50=percentile(loaded_rtt_us, 50) / 1e3,
            zenoh_rtt_loaded_ms_p99=percentile(loaded_rtt_us, 99) / 1e3,
            dropped_frames=sum(r.dropped_frames for r in reports),
            headset_frames_skipped=sum(r.frames_skipped for r in reports),
            trajectories_uploaded=_registered(registries),
            episodes=len(reports),
            episodes_succeeded=sum(r.success for r in reports),
            client_errors=client_errors,
            tick_busy_pct=float(np.median([ld.tick_busy_pct for ld in samples])) if samples else float("nan"),
            tick_oncpu_pct=float(np.median([ld.tick_oncpu_pct for ld in samples])) if samples else float("nan"),
            session_tick_us=percentile([ld.session_tick_us for ld in samples if ld.HasField("session_tick_us")], 50),
            tick_busy_p90_pct=percentile([ld.tick_busy_pct for ld in samples], 90),
            machine_busy_pct=meters.machine.busy_pct if meters is not None else math.nan,
            machine_steal_pct=meters.machine.steal_pct if meters is not None else math.nan,
            realtime=all(ld.realtime for ld in samples) if samples else None,
            zenoh_realtime=all(ld.zenoh_realtime for ld in samples) if samples else None,
            realtime_cap_pct=min(
                (ld.realtime_cap_pct for ld in samples if ld.HasField("realtime_cap_pct")), default=None
            ),
            headsets_cpu_cores=meters.headsets.cores if meters is not None else math.nan,
            headsets_realtime=headsets_realtime,
            service_cpu_cores=meters.service.cores if meters is not None and meters.service is not None else math.nan,
            gateway_states_dropped=gateway_states_dropped,
            **schedtrace.headline(meters.sched_summary() if meters is not None else None),
        )

    def to_json(self) -> dict[str, object]:
        """Rounded; a value that could not be measured (NaN) becomes null, as JSON has no NaN."""
        return {
            k: (round(v, 3) if math.isfinite(v) else None) if isinstance(v, float) else v
            for k, v in asdict(self).items()
        }


BARE_TICK_S = 0.5  # how long bare_tick_us steps


def bare_tick_us(task: str, seconds: float = BARE_TICK_S) -> float:
    """The median wall time of one bare MuJoCo tick (mj_step over the tick's substeps) of the benchmark's scene,
    from its home pose, stepped in this process for `seconds`: how fast the machine runs the workers' physics at
    that moment. The same code on this machine ran the bare tick of `vrobotix bench sim` in 198 us and, an hour
    later, in 257 us; the workers' tick_busy_pct followed (44-51 % against 55-76 %). The physics options are the
    workers' (VRX_SIM_SUBSTEPS: they read this environment)."""
    world = shared_world("panda", task, SimWorkerSettings().physics)
    model, substeps = world.model, world.physics.substeps
    data = mujoco.MjData(model)
    data.qpos[:] = world.home_qpos()
    data.ctrl[:] = world.home_ctrl()
    mujoco.mj_forward(model, data)
    clock = time.perf_counter_ns
    took: list[int] = []
    end = clock() + round(seconds * 1e9)
    while (t0 := clock()) < end:
        mujoco.mj_step(model, data, substeps)
        took.append(clock() - t0)
    return float(np.median(took)) / 1e3


def _registered(registries: Iterable[Path] | None) -> int | None:
    if registries is None:
        return None
    return sum(len(LocalRegistry(p).records()) for p in registries if p.exists())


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


class MachineCPU:
    """How busy this machine's cores were from start() to the first stop(), every process's work together: the
    shares (percent of all cores' time) spent working (user, system, interrupts: neither idle nor waiting for
    I/O, nor niced: the time the workers' keepers spin in, idle time kept awake, vrx_sim.worker.keepawake) and
    stolen by the hypervisor for others. NaN until then, and where Linux's /proc/stat is not there."""

    def __init__(self, stat: Path = Path("/proc/stat")) -> None:
        self.stat = stat
        self._start: np.ndarray | None = None
        self.busy_pct = math.nan
        self.steal_pct = math.nan

    def _now(self) -> np.ndarray | None:
        """user nice system idle iowait irq softirq steal, in clock ticks, over every core (guest time is in user)."""
        try:
            first = self.stat.read_text().split("\n", 1)[0].split()
        except OSError:
            return None
        if first[:1] != ["cpu"] or len(first) < 9:
            return None
        return np.array([int(v) for v in first[1:9]], dtype=np.int64)

    def start(self) -> None:
        self._start = self._now()

    def stop(self) -> None:
        if self._start is None or math.isfinite(self.busy_pct):
            return
        now = self._now()
        if now is None:
            return
        spent = now - self._start
        total = int(spent.sum())
        if total <= 0:
            return
        nice, idle, iowait, steal = int(spent[1]), int(spent[3]), int(spent[4]), int(spent[7])
        self.busy_pct = 100.0 * (total - nice - idle - iowait - steal) / total
        self.steal_pct = 100.0 * steal / total


@dataclass
class PlayMeters:
    """What both benchmarks measure of the playing time beside the workers' loads, started and stopped together
    (the first stop counts): the cores of the headsets' process (this one), of the machine and, through the
    gateway, of the session service's process; and the bare MuJoCo tick of the scene, measured before and after
    (`measure_bare_tick`, where the workers are on this machine)."""

    headsets: ProcessCPU = field(default_factory=ProcessCPU)
    machine: MachineCPU = field(default_factory=MachineCPU)
    service: ProcessCPU | None = None
    bare_ticks_us: list[float] = field(default_factory=list)
    sched: schedtrace.SchedTrace | None = None  # the kernel's scheduler trace of the playing time, if asked for

    def start(self) -> None:
        for meter in (self.headsets, self.machine, self.service, self.sched):
            if meter is not None:
                meter.start()

    def stop(self) -> None:
        for meter in (self.headsets, self.machine, self.service, self.sched):
            if meter is not None:
                meter.stop()

    def close(self) -> None:
        """Ends the scheduler trace if a failed run left it on (its tracefs instance goes)."""
        if self.sched is not None:
            self.sched.close()

    def sched_summary(self) -> dict[str, Any] | None:
        """The scheduler trace's summary (SchedTrace.summary, also written next to the trace); None: no trace, or
        it never stopped."""
        sched = self.sched
        return sched.summary() if sched is not None and sched.stopped else None

    def measure_bare_tick(self, task: str) -> None:
        self.bare_ticks_us.append(bare_tick_us(task))

    @property
    def bare_tick_us(self) -> float:
        """The mean of the bare ticks measured (NaN: none)."""
        return statistics.fmean(self.bare_ticks_us) if self.bare_ticks_us else math.nan


class WakeProbe:
    """`python -m vrx_sim.worker.wakeprobe` for the playing time: the bare deadline beside the workers, under
    their policy (the same environment: VRX_WORKER_REALTIME_PRIORITY, VRX_WORKER_LATE_TOLERANCE_MS)."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self._proc: subprocess.Popen[str] | None = None

    def start(self) -> None:
        cmd = [sys.executable, "-m", "vrx_sim.worker.wakeprobe", "--seconds", str(self.seconds)]
        # Not the caller's real-time policy (a child inherits it): the probe's start-up (imports, ~0.2 s of CPU)
        # would run above the workers' helpers; the probe itself goes real-time for its ticks alone.
        with cpu.batch_while():
            self._proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def late_pcts(self) -> tuple[float, float]:
        """Its late share once it is done, and of it the host's (NaN, with the reason logged, if it failed or never
        started)."""
        proc = self._proc
        none = (math.nan, math.nan)
        if proc is None:
            return none
        try:
            out, err = proc.communicate(timeout=self.seconds + 60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
            log.warning("the bare-deadline probe did not finish: no baseline for the late ticks")
            return none
        lines = out.strip().splitlines()
        if proc.returncode != 0 or not lines:
            log.warning("the bare-deadline probe failed (exit %s): %s", proc.returncode, err.strip()[-500:])
            return none
        result = json.loads(lines[-1])
        return float(result["late_pct"]), float(result["late_host_pct"])

    def close(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.kill()
            self._proc.communicate()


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


def echo_rtt_us(session: zenoh.Session) -> float | None:
    """One round trip of a tiny query to the echo queryable, in us; None when no reply came."""
    t0 = time.perf_counter_ns()
    if any(reply.ok is not None for reply in session.get(RTT_KEY, timeout=2.0)):
        return (time.perf_counter_ns() - t0) / 1e3
    return None


def zenoh_rtt_us(session: zenoh.Session, samples: int = 300) -> float:
    """Median round trip of a tiny query to the echo queryable (another session on the same network)."""
    times = [t for _ in range(samples) if (t := echo_rtt_us(session)) is not None]
    if len(times) < samples // 2:
        raise RuntimeError(f"the Zenoh echo answered {len(times)} of {samples} queries")
    return float(statistics.median(times))


class RttProbe:
    """The echo's round trip, once every `period_s` on a thread of its own, until `until` (time.monotonic) or the
    end of its context: while the headsets play."""

    def __init__(self, session: zenoh.Session, until: float, period_s: float = RTT_PROBE_PERIOD_S) -> None:
        self.session = session
        self.until = until
        self.period_s = period_s
        self.rtt_us: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="vrx-rtt-probe", daemon=True)

    def _run(self) -> None:
        cpu.name_thread()  # vrx-rtt-probe
        while not self._stop.wait(self.period_s) and time.monotonic() < self.until:
            if (rtt := echo_rtt_us(self.session)) is not None:
                self.rtt_us.append(rtt)

    def __enter__(self) -> RttProbe:
        self._thread.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self._stop.set()
        self._thread.join()


# Between the starts of two headsets (both benchmarks): 40 of them join over 2 s. Started in the same instant over
# Zenoh, their 40 episodes started in the same second and, played from the same recordings, ended and started again
# together: in one run at 40 operators, 24 and 30 of the two workers' 31 and 35 late ticks fell in those two
# seconds (episode starts queue on one preparation thread, whose Python work then shares the GIL with the ticks).
START_SPACING_S = 0.05


def deployed_policy(realtime: bool, via_zenoh: bool) -> dict[str, str]:
    """The CPU policy of the benchmark's workers (and so of its headsets: headsets_thread), as variables their
    settings read: with `realtime`, as infra/compose.yaml deploys them, real-time where the machine grants it, and
    over Zenoh with their Zenoh threads real-time too (on a host without a gateway, as infra/README.md advises);
    otherwise the fair scheduler, the workers' own default. The caller's environment takes precedence."""
    wanted = {
        "VRX_WORKER_REALTIME_PRIORITY": str(DEPLOYED_REALTIME_PRIORITY if realtime else 0),
        "VRX_WORKER_REALTIME_ZENOH": "true" if realtime and via_zenoh else "false",
    }
    return {name: os.environ.get(name, value) for name, value in wanted.items()}


@contextmanager
def environment(variables: dict[str, str]) -> Iterator[None]:
    """`variables` in this process's environment (which the workers it starts inherit) inside the block only."""
    before = {name: os.environ.get(name) for name in variables}
    os.environ.update(variables)
    try:
        yield
    finally:
        for name, value in before.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def headsets_thread() -> tuple[int | None, bool]:
    """Sets the policy of the fake headsets' process on the calling thread, before any of the process's threads
    (the headsets', Zenoh's runtime) starts: they inherit it. Returns the policy the thread had (for
    cpu.set_thread_policy) and whether the headsets run real-time.

    The headsets stand in for machines elsewhere, each with a core of its own for the moment a state arrives.
    Where the workers' tick threads run real-time (VRX_WORKER_REALTIME_PRIORITY, read as the workers read it),
    the headsets run real-time one priority below them: they never delay a tick, and the workers' other threads
    (uploads, Zenoh's I/O) and everything else on the machine no longer delay them. Under SCHED_BATCH, at 40
    operators, 2 real-time workers and 16 Zenoh batches per link, the way back of a state took 35-113 ms at the
    p99 (three runs) and the loaded round trip 46-139 ms, the headsets waiting for a core; real-time, 3-7 ms
    and 1-4 ms, with no frame dropped. Otherwise (fair-scheduled workers) SCHED_BATCH: the headsets never
    preempt a worker's tick thread when they wake (see vrx_sim.worker.cpu)."""
    before = cpu.policy_of_thread(0)
    if cpu.helper_thread(WorkerSettings(worker_id="headsets").realtime_priority, "the fake headsets"):
        return before, True
    cpu.background_thread()
    return before, False


def all_loads(session: zenoh.Session) -> list[worker_pb2.WorkerLoad]:
    """The load of every live worker the session reaches (one wildcard query)."""
    out = []
    for reply in session.get(keys.ALL_WORKER_LOADS, timeout=5.0, consolidation=zenoh.ConsolidationMode.NONE):
        if reply.ok is not None:
            out.append(worker_pb2.WorkerLoad.FromString(reply.ok.payload.to_bytes()))
    return out


def late_share_pct(
    before: Iterable[worker_pb2.WorkerLoad], after: Iterable[worker_pb2.WorkerLoad], late: str = "late_ticks"
) -> float:
    """The share of the working ticks between two sets of loads (the same workers, later) that started late (the
    count in the field `late`: late_ticks_host, late_ticks_behind for those parts), over all workers together; NaN when
    none worked. A worker missing from `before` counts from its start."""
    first = {ld.worker_id: ld for ld in before}
    count = working = 0
    for ld in after:
        was = first.get(ld.worker_id)
        count += getattr(ld, late) - (getattr(was, late) if was is not None else 0)
        working += ld.working_ticks - (was.working_ticks if was is not None else 0)
    return 100.0 * count / working if working > 0 else math.nan


def serving_workers(loads: Iterable[worker_pb2.WorkerLoad], scene: str, sessions: int) -> list[str]:
    """Which worker each of `sessions` new sessions goes to: among the live workers that have the scene and are
    not draining, always the one with the most free places (a deployment's own assignment does the same)."""
    free = {ld.worker_id: ld.capacity - ld.sessions for ld in loads if scene in ld.scenes and not ld.draining}
    if not free:
        raise RuntimeError(f"no live worker has the {scene} scene: start the deployment with it (vrobotix up)")
    out: list[str] = []
    for _ in range(sessions):
        worker = max(sorted(free), key=lambda w: free[w])
        if free[worker] <= 0:
            raise RuntimeError(
                f"the workers with the {scene} scene have {len(out)} free places (by their capacity and tick "
                f"budget, VRX_WORKER_TICK_BUDGET_PCT), not {sessions}: fewer operators, or more workers"
            )
        free[worker] -= 1
        out.append(worker)
    return out


def recordings_for(task: str, count: int) -> list[RecordedInputs]:
    """Recorded operator inputs of seeds 0..count-1 (computed before the measured run)."""
    return [record_inputs(task, seed) for seed in range(count)]


def unfit_to_keep(folder: Path) -> str | None:
    """Why a run cannot be kept in this folder (None: it can): it must be new or empty."""
    if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
        return f"the folder to keep the run in must be new or empty: {folder} is not"
    return None


@contextmanager
def run_folder(prefix: str, keep: Path | None = None) -> Iterator[Path]:
    """A scratch folder for one benchmark run: removed once the run succeeded (its trajectories take ~3.5 MB per
    episode), kept and named in the error when it failed (the worker logs are in it). With `keep` the run uses that
    folder (made if absent; refused unless empty, so no earlier run's files mix in) and leaves it in place: the
    worker logs with their tick stats and long ticks, the spools and the stored trajectories."""
    if keep is not None:
        if unfit := unfit_to_keep(keep):
            raise ValueError(unfit)
        keep.mkdir(parents=True, exist_ok=True)
        yield keep
        return
    root = Path(tempfile.mkdtemp(prefix=prefix))
    try:
        yield root
    except BaseException as exc:
        exc.add_note(f"the run's folder (worker logs, trajectories) is kept: {root}")
        raise
    shutil.rmtree(root, ignore_errors=True)


SCHED_TRACE_FILE = "sched-trace.txt"


def refuse_trace_on_deployment(sched_trace: bool) -> None:
    """The scheduler trace is of this machine's cores: a run on a running deployment has its workers elsewhere."""
    if sched_trace:
        raise ValueError("the scheduler trace records this machine: a run on a running deployment has no worker here")


def refuse_keep_on_deployment(keep: Path | None) -> None:
    """A run on a running deployment (connect) starts no worker here: it has no folder to keep."""
    if keep is not None:
        raise ValueError("a run on a running deployment has no folder here to keep: its logs are the deployment's")


def run_load_bench(
    operators: int = 8,
    seconds: float = 20.0,
    workers: int = 2,
    task: str = "push",
    inputs: str = "scripted",
    connect: Sequence[str] = (),
    keep: Path | None = None,
    sched_trace: bool = False,
) -> LoadBenchResult:
    """inputs: 'scripted' (the closed-loop scripted operator per headset) or 'recorded' (its inputs recorded
    offline before the run and played back open loop: a fake headset that costs little more than its I/O).
    connect: Zenoh endpoints of a running deployment (its router or workers, e.g. on another machine): no worker
    is started, the headsets play on the deployment's workers and only they run here; the trajectories they
    record stay in the deployment (trajectories_uploaded is null). keep: the run's folder is this one, left in
    place (run_folder). sched_trace: the kernel's scheduler trace of the playing time goes to the run's folder
    (sched-trace.txt, its summary sched-trace.json; vrx_sim.worker.schedtrace) and its figures to the result:
    Linux and root, and the workers here (schedtrace.TraceUnavailable, ValueError with connect)."""
    if inputs not in INPUT_KINDS:
        raise ValueError(f"inputs must be one of {', '.join(INPUT_KINDS)}, not {inputs!r}")
    recordings = recordings_for(task, min(operators, 8)) if inputs == "recorded" else []
    if connect:
        refuse_keep_on_deployment(keep)
        refuse_trace_on_deployment(sched_trace)
        return _play(list(connect), None, operators, seconds, task, recordings)
    if sched_trace:
        schedtrace.check()  # before any worker starts
    with run_folder("vrx-load-", keep) as root:
        trace = root / SCHED_TRACE_FILE if sched_trace else None
        return _local_run(root, operators, seconds, workers, task, recordings, trace)


def _local_run(
    root: Path,
    operators: int,
    seconds: float,
    workers: int,
    task: str,
    recordings: list[RecordedInputs],
    sched_trace: Path | None = None,
) -> LoadBenchResult:
    """Worker processes on this machine (drained at the end, so that their trajectories are uploaded)."""
    ports = [_free_port() for _ in range(workers)]
    capacity = -(-operators // workers) + 1
    procs = []
    for i, port in enumerate(ports):
        env = {
            **os.environ,
            "VRX_ZENOH_LISTEN": f"tcp/127.0.0.1:{port}",
            "VRX_WORKER_WORKER_ID": f"load-{i}",
            "VRX_WORKER_CAPACITY": str(capacity),
            "VRX_WORKER_TICK_PHASE": spread_phase(i, workers),
            "VRX_WORKER_PRELOAD": f"panda/{task}",
            "VRX_WORKER_DRAIN_TIMEOUT_S": "5",
            "VRX_SIM_DATA_DIR": str(root / f"worker{i}"),
        }
        (root / f"worker{i}").mkdir(parents=True, exist_ok=True)
        with (root / f"worker{i}" / "worker.log").open("wb") as log_file:  # JSON logs, tick stats included
            procs.append(
                subprocess.Popen([sys.executable, "-m", "vrx_sim.worker"], env=env, stdout=log_file, stderr=log_file)
            )

    def drain() -> None:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=90)
            except subprocess.TimeoutExpired:
                p.kill()

    try:
        for port in ports:
            _wait_port(port, 60)
        return _play(
            [f"tcp/127.0.0.1:{p}" for p in ports],
            [f"load-{i}" for i in range(workers)],
            operators,
            seconds,
            task,
            recordings,
            before_count=drain,
            registries=[root / f"worker{i}" / "registry.sqlite" for i in range(workers)],
            sched_trace=sched_trace,
        )
    finally:
        drain()


def _play(
    endpoints: list[str],
    worker_ids: list[str] | None,
    operators: int,
    seconds: float,
    task: str,
    recordings: list[RecordedInputs],
    before_count: Callable[[], None] | None = None,
    registries: list[Path] | None = None,
    sched_trace: Path | None = None,
) -> LoadBenchResult:
    """N headsets over Zenoh on the workers reached through `endpoints` (worker_ids: wait for these to list the
    scene; None: the deployment's live workers that have it); before_count runs once they have played and their
    workers' loads are taken, before the registries (None: not reachable from here) are counted; sched_trace:
    where the scheduler trace of the playing time goes (None: none)."""
    scene = f"panda/{task}"
    session: zenoh.Session | None = None
    meters = PlayMeters(sched=schedtrace.SchedTrace(sched_trace) if sched_trace is not None else None)
    remote = worker_ids is None
    probe = WakeProbe(seconds)  # beside the workers: on this machine only
    stack = ExitStack()
    policy, headsets_realtime = headsets_thread()
    # The baseline: a query to an echo in this process, through the same network as the headsets' messages:
    # directly on this machine; a deployment elsewhere is joined as Zenoh clients of its router, as headsets
    # would be, the echo too.
    if remote:
        conf = echo_conf = ZenohSettings(mode="client", connect=endpoints)
    else:
        echo_port = _free_port()
        echo_conf = ZenohSettings(connect=[], listen=[f"tcp/127.0.0.1:{echo_port}"])
        conf = ZenohSettings(connect=[*endpoints, f"tcp/127.0.0.1:{echo_port}"], listen=["tcp/127.0.0.1:0"])
    echo = zenoh.open(echo_conf.config())
    echo_queryable = echo.declare_queryable(RTT_KEY, lambda q: q.reply(RTT_KEY, b"x"))
    try:
        session = zenoh.open(conf.config())
        z = session
        deadline = time.monotonic() + 60
        while True:  # every worker lists the scene (compiled, its first episode warmed)
            loads = all_loads(z)
            ready = {ld.worker_id for ld in loads if scene in ld.scenes}
            if (ready and remote) or (worker_ids is not None and ready >= set(worker_ids)):
                break
            if time.monotonic() > deadline:
                raise RuntimeError(f"no worker with the {scene} scene answered through {', '.join(endpoints)}")
            time.sleep(0.3)
        time.sleep(2.0)
        rtt = zenoh_rtt_us(z)
        if not remote:
            meters.measure_bare_tick(task)
        before = all_loads(z)
        assigned = (  # the worker of each headset
            serving_workers(before, scene, operators)
            if worker_ids is None
            else [worker_ids[k % len(worker_ids)] for k in range(operators)]
        )
        reports: list[EpisodeReport] = []
        errors = [0]
        lock = threading.Lock()
        stop_at = time.monotonic() + seconds

        def operator(k: int) -> None:
            seed = 1000 * k
            time.sleep(START_SPACING_S * k)  # as through the gateway: people do not all press start at once
            try:
                with HeadsetClient(z, assigned[k], operator_id=f"load-op-{k}") as client:
                    i = 0
                    while time.monotonic() < stop_at:
                        left = max(1.0, stop_at - time.monotonic())
                        rec = recordings[(k + i) % len(recordings)] if recordings else None
                        episode_seed = rec.seed if rec is not None else seed + i
                        report = client.run_episode(task, episode_seed, max_wall_s=left, recorded=rec, pump=pump)
                        with lock:
                            reports.append(report)
                        i += 1
            except ClientError as exc:  # counted in the line; named here, on stderr
                with lock:
                    errors[0] += 1
                log.warning("headset %d gave up: %s", k, exc)

        threads = [threading.Thread(target=operator, args=(k,), daemon=True) for k in range(operators)]
        pump = stack.enter_context(FramePump())  # one thread sends every headset's frames
        gc.freeze()  # the set-up (recordings, imports) stays: full collections would stall the headsets' timing
        stack.callback(probe.close)
        if not remote:
            probe.start()
        meters.start()
        loaded = stack.enter_context(RttProbe(z, until=stop_at))
        for t in threads:
            t.start()
        samples: list[worker_pb2.WorkerLoad] = []  # once a second while the operators play: what they experience
        while any(t.is_alive() for t in threads) and time.monotonic() < stop_at + 120:
            time.sleep(1.0)
            if time.monotonic() < stop_at:
                samples += [ld for ld in all_loads(z) if ld.sessions]
            else:
                meters.stop()  # the playing time is over (the first call counts)
        meters.stop()
        after = all_loads(z)
        bare_late, bare_late_host = probe.late_pcts()
        if not remote:
            meters.measure_bare_tick(task)
    finally:
        stack.close()
        meters.close()
        if session is not None:
            session.close()  # type: ignore[no-untyped-call]
        cpu.set_thread_policy(policy)
        echo_queryable.undeclare()  # type: ignore[no-untyped-call]
        echo.close()  # type: ignore[no-untyped-call]
    if before_count is not None:
        before_count()
    return LoadBenchResult.summarize(
        operators=operators,
        workers=len(set(assigned)) if remote else len(worker_ids or []),
        seconds=seconds,
        samples=samples,
        before=before,
        after=after,
        reports=reports,
        rtt_us=rtt,
        loaded_rtt_us=loaded.rtt_us,
        registries=registries,
        client_errors=errors[0],
        meters=meters,
        bare_late_ticks_pct=bare_late,
        bare_late_ticks_host_pct=bare_late_host,
        one_clock=not remote,
        headsets_realtime=headsets_realtime,
    )
