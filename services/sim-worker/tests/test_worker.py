"""The sim-worker runtime: deadline scheduler (fake clock), rendering, and a worker behind real Zenoh on loopback
(peer mode, explicit tcp/127.0.0.1 endpoints, multicast scouting off) driven by the fake headset client."""

from __future__ import annotations

import gc
import hashlib
import itertools
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import mujoco
import numpy as np
import pytest
import zenoh
from prometheus_client.parser import text_string_to_metric_families

from vrx.v1 import episode_pb2, input_pb2, state_pb2, worker_pb2
from vrx_schemas import keys
from vrx_sim.collect import scripted_operator
from vrx_sim.files import WRITE_BEHIND
from vrx_sim.recording import read_trajectory
from vrx_sim.scene import PhysicsOptions
from vrx_sim.session import SimSession, TickResult
from vrx_sim.settings import SimWorkerSettings
from vrx_sim.storage import LocalRegistry
from vrx_sim.worker import cpu, protocol, schedstat, wakeprobe
from vrx_sim.worker import runtime as runtime_module
from vrx_sim.worker.client import (
    FRAME_HZ,
    ClientError,
    FramePump,
    HeadsetClient,
    RemoteScene,
    next_frame,
    record_inputs,
)
from vrx_sim.worker.loadbench import (
    MachineCPU,
    ProcessCPU,
    WakeProbe,
    deployed_policy,
    environment,
    headsets_thread,
    late_share_pct,
    serving_workers,
)
from vrx_sim.worker.observe import ObserveServer
from vrx_sim.worker.render import body_poses, session_state, session_state_bytes
from vrx_sim.worker.runtime import WorkerRuntime
from vrx_sim.worker.scheduler import NS_PER_S, DeadlineScheduler, TickInfo
from vrx_sim.worker.settings import WorkerSettings, ZenohSettings, spread_phase
from vrx_sim.world import shared_world

PERIOD_NS = 10_000_000
WAIT_S = 20.0  # generous: CI machines are loaded


# ---- scheduler, fake clock ---------------------------------------------------------------------------------
class FakeClock:
    def __init__(self, oversleep_ns: int = 0) -> None:
        self.now = 1_000_000_000_000
        self.oversleep_ns = oversleep_ns  # a real sleep returns late

    def __call__(self) -> int:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += round(seconds * NS_PER_S) + self.oversleep_ns


def run_ticks(clock: FakeClock, n: int, cost_ns: Callable[[int], int]) -> tuple[DeadlineScheduler, list[TickInfo], int]:
    sched = DeadlineScheduler(period_s=0.01, tolerance_s=0.001, clock=clock, sleep=clock.sleep)
    sched.start()
    t0 = clock.now
    infos: list[TickInfo] = []

    def tick(info: TickInfo) -> None:
        infos.append(info)
        clock.now += cost_ns(info.index)

    sched.run(tick, lambda: len(infos) >= n)
    return sched, infos, t0


def test_scheduler_deadlines_do_not_drift_over_1000_ticks() -> None:
    rng = np.random.default_rng(0)
    costs = rng.integers(0, 9_000_000, size=1000)  # up to 9 ms of a 10 ms period
    clock = FakeClock(oversleep_ns=300_000)  # every sleep returns 0.3 ms late, as an OS does
    sched, infos, t0 = run_ticks(clock, 1000, lambda i: int(costs[i]))
    assert [i.index for i in infos] == list(range(1000))
    assert [i.deadline_ns - t0 for i in infos] == [k * PERIOD_NS for k in range(1000)]
    lateness = np.array([i.lateness_ns for i in infos])
    assert lateness.min() >= 0 and lateness.max() <= 300_000  # oversleep never accumulates
    st = sched.stats()
    assert st.ticks == 1000 and st.late_ticks == 0 and st.late_pct == 0.0
    assert st.tick_rate_hz == pytest.approx(100.0, rel=0.01)
    assert clock.now - t0 < 1000 * PERIOD_NS  # the 1000th tick ended within its own period


def test_scheduler_counts_late_ticks_and_catches_up_without_skipping() -> None:
    clock = FakeClock()
    # tick 5 takes 35 ms: ticks 6, 7, 8 are due before it ends and run back to back; tick 9 is on time again
    sched, infos, t0 = run_ticks(clock, 20, lambda i: 35_000_000 if i == 5 else 1_000_000)
    assert [i.index for i in infos] == list(range(20))
    assert [i.deadline_ns - t0 for i in infos] == [k * PERIOD_NS for k in range(20)]  # none skipped
    late = [i.index for i in infos if i.late]
    assert late == [6, 7, 8]
    assert infos[7].started_ns == infos[6].started_ns + 1_000_000  # back to back
    assert infos[9].started_ns == infos[9].deadline_ns  # caught up: waits for its deadline again
    st = sched.stats(clock.now)
    assert st.late_ticks == 3 and st.late_pct == pytest.approx(15.0)
    assert st.max_backlog == 2 and st.backlog == 0
    assert st.max_lateness_ms == pytest.approx(25.0)  # tick 6: due at 60 ms, started at 85


def test_scheduler_reports_the_share_of_the_last_second_spent_in_ticks() -> None:
    clock = FakeClock()
    # 3 ms of every 10 ms for two seconds, then 8 ms: the share follows the last second, not the whole run
    sched, _, _ = run_ticks(clock, 300, lambda i: 3_000_000 if i < 200 else 8_000_000)
    assert sched.stats().busy_pct == pytest.approx(80.0, abs=1.0)
    sched, _, _ = run_ticks(FakeClock(), 150, lambda i: 3_000_000)
    assert sched.stats().busy_pct == pytest.approx(30.0, abs=1.0)
    # half a second in: the share is of the time elapsed, not of a whole second
    sched, _, _ = run_ticks(FakeClock(), 50, lambda i: 5_000_000)
    assert sched.stats().busy_pct == pytest.approx(50.0, abs=1.5)
    # a tick that overruns its period (behind: the next ones run back to back) counts in full, up to 100 %
    sched, _, _ = run_ticks(FakeClock(), 120, lambda i: 25_000_000)
    assert sched.stats().busy_pct == pytest.approx(100.0)


def test_scheduler_reports_the_share_of_tick_time_its_thread_ran() -> None:
    clock = FakeClock()
    cpu = [0]  # the tick thread's CPU clock: what it ran of each tick's wall time
    sched = DeadlineScheduler(
        period_s=0.01, tolerance_s=0.001, clock=clock, sleep=clock.sleep, cpu_clock=lambda: cpu[0]
    )
    ran = 0

    def tick(info: TickInfo) -> None:
        nonlocal ran
        ran += 1
        preempted = info.index >= 100  # the second second: 4 ms of work stretched over 8 ms by other threads
        clock.now += 8_000_000 if preempted else 4_000_000
        cpu[0] += 4_000_000

    sched.run(tick, lambda: ran >= 100)
    assert sched.stats().oncpu_pct == pytest.approx(100.0)  # its own work: all of the tick on the CPU
    sched.run(tick, lambda: ran >= 200)
    st = sched.stats()
    assert st.oncpu_pct == pytest.approx(50.0, abs=1.0) and st.busy_pct == pytest.approx(80.0, abs=1.0)


def test_scheduler_keeps_each_long_tick_with_how_much_of_it_the_thread_ran() -> None:
    clock = FakeClock()
    cpu = [0]
    sched = DeadlineScheduler(
        period_s=0.01, tolerance_s=0.001, clock=clock, sleep=clock.sleep, cpu_clock=lambda: cpu[0], long_tick_s=0.02
    )
    ran = 0

    def tick(info: TickInfo) -> None:
        nonlocal ran
        ran += 1
        wall, work = {30: (66_000_000, 3_000_000), 60: (25_000_000, 25_000_000)}.get(info.index, (4_000_000, 4_000_000))
        clock.now += wall  # tick 30 waits 63 ms (blocked, or preempted), tick 60 computes for 25 ms
        cpu[0] += work

    sched.run(tick, lambda: ran >= 100)
    assert [(t.index, t.busy_ms, t.oncpu_ms) for t in sched.long_ticks] == [(30, 66.0, 3.0), (60, 25.0, 25.0)]
    assert sched.long_ticks[0].late_ms == 0.0 and sched.long_ticks[1].late_ms == 0.0  # the catching up: short ticks


class FakeUsage:
    """The kernel's counters of the tick thread, driven by the test: run-queue wait (ns) and switches."""

    def __init__(self) -> None:
        self.waited_ns = 0
        self.switches = 0

    def __call__(self) -> tuple[int, int]:
        return self.waited_ns, self.switches


def _attributing(clock: FakeClock, cpu: list[int], usage: FakeUsage) -> DeadlineScheduler:
    return DeadlineScheduler(
        period_s=0.01,
        tolerance_s=0.001,
        clock=clock,
        sleep=clock.sleep,
        cpu_clock=lambda: cpu[0],
        usage=usage,
        long_tick_s=0.02,
    )


def test_late_ticks_after_a_tick_the_host_stole_are_the_hosts_and_after_a_wait_or_long_work_the_processs() -> None:
    clock, cpu, usage = FakeClock(), [0], FakeUsage()
    sched = _attributing(clock, cpu, usage)
    ran = 0

    def tick(info: TickInfo) -> None:
        nonlocal ran
        ran += 1
        clock.now += 2_000_000
        cpu[0] += 2_000_000
        if info.index == 10:  # 40 ms more of wall time, none of it run, never switched out: the host held the CPU
            clock.now += 40_000_000
        elif info.index == 30:  # 40 ms more, switched out and back in: it waited (the GIL, a lock, preempted)
            clock.now += 40_000_000
            usage.switches += 1
            usage.waited_ns += 15_000_000  # 15 ms of it runnable, another thread on its core
        elif info.index == 50:  # 40 ms more of its own work
            clock.now += 40_000_000
            cpu[0] += 40_000_000

    sched.run(tick, lambda: ran >= 80)
    st = sched.stats()
    # each stall makes the next 4 ticks late (due while it ran, caught up back to back at 2 ms each)
    assert st.late_ticks == 12 and st.late_host_ticks == 4 and st.stolen_ms == pytest.approx(40.0)
    assert st.late_host_pct == pytest.approx(100.0 * 4 / st.working_ticks)
    # the other 8 started behind: the tick before them ran past their deadline (its wait, its own work)
    assert st.late_behind_ticks == 8 and st.late_behind_pct == pytest.approx(100.0 * 8 / st.working_ticks)
    stolen = {t.index: (t.switches, t.queued_ms, t.stolen_ms) for t in sched.long_ticks}
    assert stolen == {10: (0, 0.0, 40.0), 30: (1, 15.0, 0.0), 50: (0, 0.0, 0.0)}


def test_a_wake_up_the_host_delayed_is_its_lateness_a_wait_on_the_run_queue_or_for_the_gil_is_not() -> None:
    clock, cpu, usage = FakeClock(), [0], FakeUsage()
    sched = _attributing(clock, cpu, usage)
    late_wake = {3: (5_000_000, 0, 0), 6: (5_000_000, 4_500_000, 0), 9: (5_000_000, 0, 1)}  # lateness, queued, GIL
    sleep = clock.sleep

    def sleeping(seconds: float) -> None:
        sleep(seconds)
        usage.switches += 1  # woken: switched in again
        oversleep, queued, gil = late_wake.get(sched.ticks, (0, 0, 0))
        clock.now += oversleep
        usage.waited_ns += queued  # of it, the time it waited runnable while another thread had the core
        usage.switches += gil  # woken, it waited for the GIL: one more switch

    sched.sleep = sleeping
    infos: list[TickInfo] = []

    def tick(info: TickInfo) -> None:
        infos.append(info)
        clock.now += 1_000_000
        cpu[0] += 1_000_000

    sched.run(tick, lambda: len(infos) >= 12)
    assert [i.index for i in infos if i.late] == [3, 6, 9]
    # tick 3's timer fired 5 ms late with nobody else on the core: the host; tick 6 waited 4.5 ms of its 5 for
    # another thread (0.5 ms of it the host's, inside the tolerance: this machine's); tick 9 waited for the GIL
    assert sched.stats().late_host_ticks == 1 and sched.stats().stolen_ms == pytest.approx(5.5)
    assert sched.stats().late_behind_ticks == 0  # each tick before them ended on time: they woke late


def test_without_the_kernels_counters_no_late_tick_is_put_on_the_host() -> None:
    clock, cpu = FakeClock(), [0]
    sched = DeadlineScheduler(
        period_s=0.01, tolerance_s=0.001, clock=clock, sleep=clock.sleep, cpu_clock=lambda: cpu[0], long_tick_s=0.02
    )
    sched.start()

    def tick(info: TickInfo) -> None:
        clock.now += 40_000_000 if info.index == 2 else 1_000_000  # none of it run: as a stolen tick would look

    for _ in range(10):
        sched.run_once(tick)
    st = sched.stats()
    assert st.late_ticks >= 3 and st.late_host_ticks == 0 and st.stolen_ms == 0.0
    assert [(t.index, t.switches, t.queued_ms, t.stolen_ms) for t in sched.long_ticks] == [(2, None, None, 0.0)]


def test_the_kernels_counters_of_a_thread_are_its_own_and_grow() -> None:
    read = schedstat.reader()
    assert read is not None  # Linux with CONFIG_SCHED_INFO, as the workers' machines
    first = read()
    time.sleep(0.01)  # a sleep: switched out, switched in again
    after = read()
    assert after.switches > first.switches and after.waited_ns >= first.waited_ns
    other = _in_a_thread(read)  # a thread of its own: its own file, fewer switches than this long-lived one
    assert isinstance(other, schedstat.ThreadStat) and other.switches >= 1
    assert schedstat.parse(b"80026931 766860 25\n") == (766860, 25)
    with pytest.raises(ValueError, match="three numbers"):
        schedstat.parse(b"12 34")
    assert schedstat.reader("/proc/no-such-file") is None


def test_idle_ticks_do_not_catch_up_and_are_never_late() -> None:
    clock = FakeClock()
    sched = DeadlineScheduler(period_s=0.01, tolerance_s=0.001, clock=clock, sleep=clock.sleep)
    sched.start()
    infos: list[TickInfo] = []

    def tick(info: TickInfo) -> None:
        infos.append(info)
        clock.now += 100_000_000 if info.index == 2 else 1_000_000  # tick 2 stalls 100 ms (a scene compiling)

    for _ in range(6):  # idle: no session runs
        sched.run_once(tick, working=False)
    # after the stall the idle loop starts again from now: no burst of 10 overdue empty ticks, none late
    assert infos[3].started_ns == infos[2].started_ns + 100_000_000 and infos[3].lateness_ns == 0
    assert [i.late for i in infos] == [False] * 6
    for _ in range(4):  # sessions run: a 100 ms stall now makes the following ticks late, and they catch up
        sched.run_once(tick, working=True)
    st = sched.stats(clock.now)
    assert st.ticks == 10 and st.working_ticks == 4 and st.late_ticks == 0 and st.late_pct == 0.0
    clock.now += 35_000_000
    sched.run_once(tick, working=True)
    assert infos[-1].late and sched.stats(clock.now).late_pct == pytest.approx(20.0)  # 1 of 5 working ticks


def test_phased_schedulers_tick_on_their_grid_of_the_clock_and_stay_on_it_after_stalls() -> None:
    clock = FakeClock()
    clock.now += 3_141_592  # an arbitrary start: the grid is the clock's, not the start's
    scheds = [
        DeadlineScheduler(
            period_s=0.01, tolerance_s=0.001, clock=clock, sleep=clock.sleep, phase=float(spread_phase(k, 4))
        )
        for k in range(4)
    ]
    infos: list[list[TickInfo]] = [[] for _ in scheds]
    for k, sched in enumerate(scheds):

        def tick(info: TickInfo, k: int = k) -> None:
            infos[k].append(info)
            clock.now += 103_700_000 if len(infos[k]) == 2 else 1_000_000  # the second tick stalls, off the grid

        for _ in range(4):
            sched.run_once(tick, working=False)  # after the stall the idle loop re-anchors: on the grid again
        for _ in range(3):
            sched.run_once(tick, working=True)
    for k, ticks in enumerate(infos):
        assert {i.deadline_ns % PERIOD_NS for i in ticks} == {k * PERIOD_NS // 4}  # 0, 2.5, 5, 7.5 ms
        assert all(b.deadline_ns - a.deadline_ns >= PERIOD_NS for a, b in itertools.pairwise(ticks))
        assert not any(i.late for i in ticks)
    clock.now += 35_000_000  # working ticks that fall behind catch up on the same grid, counted late
    sched = scheds[1]
    sched.run_once(lambda info: infos[1].append(info), working=True)
    assert infos[1][-1].late and infos[1][-1].deadline_ns % PERIOD_NS == PERIOD_NS // 4
    with pytest.raises(ValueError, match=r"0 <= phase < 1, not 1\.0"):
        DeadlineScheduler(phase=1.0)
    with pytest.raises(ValueError, match="worker index 2 is not one of 2"):
        spread_phase(2, 2)


def test_spinning_scheduler_yields_between_working_ticks_and_sleeps_between_idle_ones() -> None:
    clock = FakeClock()
    yields: list[int] = []
    sleeps: list[float] = []

    def yield_cpu() -> None:
        yields.append(clock.now)
        clock.now += 100_000  # a yield that found nothing else to run returns at once (here: 0.1 ms)

    def sleep(seconds: float) -> None:
        sleeps.append(seconds)
        clock.sleep(seconds)

    sched = DeadlineScheduler(period_s=0.01, clock=clock, sleep=sleep, spin=True, yield_cpu=yield_cpu)
    sched.start()
    infos: list[TickInfo] = []

    def tick(info: TickInfo) -> None:
        infos.append(info)
        clock.now += 4_000_000

    for _ in range(3):
        sched.run_once(tick, working=True)
    assert sleeps == [] and len(yields) == 2 * 60  # 6 ms to each next deadline, in 0.1 ms yields
    assert [i.lateness_ns for i in infos] == [0, 0, 0]
    for _ in range(2):
        sched.run_once(tick, working=False)
    assert len(yields) == 120 and sleeps == [pytest.approx(0.006)] * 2  # idle: nothing to keep the CPU for


def _shared_run(late_wake_s: dict[str, float], ticks: int, period_s: float = 0.01) -> tuple[DeadlineScheduler, list]:
    """Threads "a" and "b" run `ticks` ticks of one scheduler (run_shared); each one's wake-ups come
    late_wake_s[name] late (a core the host is running something else on). Returns the scheduler and, per tick,
    (index, the thread that ran it, whether it overlapped another tick or started before its deadline)."""
    names = threading.local()

    def sleep(seconds: float) -> None:
        time.sleep(seconds + late_wake_s[names.name])

    sched = DeadlineScheduler(period_s=period_s, tolerance_s=0.004, sleep=sleep)
    lock = threading.Lock()
    ran: list[tuple[int, str, bool]] = []
    beats: list[str] = []  # each thread's wake-ups, as the keeper of its core sees them
    inside = [0]

    def tick(info: TickInfo) -> None:
        inside[0] += 1
        ran.append((info.index, names.name, inside[0] > 1 or info.lateness_ns < 0))
        time.sleep(period_s / 5)  # releases the GIL: the other thread runs meanwhile, as in a worker
        inside[0] -= 1

    def run(name: str) -> None:
        names.name = name
        sched.run_shared(tick, lambda: len(ran) >= ticks, lambda: True, lock, lambda: beats.append(name))

    threads = [threading.Thread(target=run, args=(name,)) for name in late_wake_s]
    sched.start()
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    assert not any(t.is_alive() for t in threads)  # one saw stop() true: they all returned
    for name, late in late_wake_s.items():  # a thread on time beats at every deadline, whichever one runs the tick
        assert late or beats.count(name) >= ticks - 5, (name, beats.count(name), ticks)
    return sched, ran


def test_shared_ticks_run_once_each_on_whichever_thread_is_awake_first() -> None:
    sched, ran = _shared_run({"a": 0.0, "b": 0.0}, ticks=60)
    assert {name for _, name, _ in ran} == {"a", "b"}  # both awake at each deadline: either one wins
    assert [index for index, _, _ in ran] == list(range(60))  # none skipped, none run twice
    assert not any(wrong for _, _, wrong in ran)  # one tick at a time, none before its deadline
    assert sched.ticks == 60 and sched.working_ticks == 60


def test_a_shared_tick_run_while_a_thread_waited_for_the_lock_is_not_run_again_nor_the_next_one_early() -> None:
    sched = DeadlineScheduler(period_s=0.1, tolerance_s=0.01)
    lock = threading.Lock()
    ran: list[TickInfo] = []
    stop = threading.Event()
    lock.acquire()  # as another thread running a tick holds it
    sched.start()  # tick 0 is due now
    thread = threading.Thread(target=sched.run_shared, args=(ran.append, stop.is_set, lambda: True, lock), daemon=True)
    thread.start()
    try:
        time.sleep(0.02)  # it found tick 0 due and waits for the lock
        other = sched.begin(sched.clock())  # the other thread runs tick 0
        sched.end(other, sched.clock())
        lock.release()
        time.sleep(0.03)  # tick 1 is due 0.1 s after tick 0
        assert ran == []
        wait_for("tick 1", lambda: bool(ran), 2)
    finally:
        stop.set()
        thread.join(timeout=2)
    assert not thread.is_alive() and ran[0].index == 1 and ran[0].lateness_ns >= 0


def test_shared_ticks_go_on_time_while_one_thread_wakes_late() -> None:
    """Thread a's wake-ups come 25 ms late (its core taken by the host): b, on time, runs the ticks."""
    alone, _ = _shared_run({"a": 0.025}, ticks=10)
    assert alone.late_ticks >= 5  # alone, most ticks started late (some caught up within the tolerance)
    sched, ran = _shared_run({"a": 0.025, "b": 0.0}, ticks=40)
    by_b = sum(name == "b" for _, name, _ in ran)
    assert [index for index, _, _ in ran] == list(range(40))
    assert by_b >= 30 and sched.late_ticks <= 8, (by_b, sched.late_ticks)


@pytest.mark.parametrize(("sessions", "flushed_after"), [(3, [3]), (4, [2, 4]), (7, [4, 7]), (20, [10, 20])])
def test_a_tick_hands_its_states_over_midway_and_at_its_end(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, sessions: int, flushed_after: list[int]
) -> None:
    """Ticked as one group, the first half's states go out while the second half ticks (below 4 sessions, once at
    the end)."""
    zs = zenoh.open(ZenohSettings(listen=[f"tcp/127.0.0.1:{free_port()}"]).config())
    try:
        ws = WorkerSettings(worker_id="midway", tick_group=0)  # one group however many sessions
        runtime = WorkerRuntime(SimWorkerSettings(data_dir=tmp_path), zs, "midway", sessions, worker_settings=ws)
        ticked: list[object] = []
        flushes: list[int] = []
        monkeypatch.setattr(runtime, "_take_inputs", lambda hosted: hosted)  # each one's stand-in simulation
        monkeypatch.setattr(runtime_module, "_stage_ns", lambda _sim: (0, 0, 0, 0))
        monkeypatch.setattr(runtime_module, "advance_many", lambda sims: [None] * len(sims))
        monkeypatch.setattr(runtime, "_tick_session", lambda hosted, _sim, _seen, _step: ticked.append(hosted))
        monkeypatch.setattr(runtime, "_flush_sends", lambda: flushes.append(len(ticked)))
        runtime._ticking = [object() for _ in range(sessions)]  # type: ignore[misc]
        runtime._tick(TickInfo(1, 0, 0, False))
        assert ticked == runtime._ticking and flushes == flushed_after
    finally:
        zs.close()  # type: ignore[no-untyped-call]


@pytest.mark.parametrize(
    ("sessions", "group", "steps"),
    [
        (5, 2, "i0 i1 a2 t0 t1 f | i2 i3 a2 t2 t3 f | i4 a1 t4 f | f"),
        (4, 4, "i0 i1 i2 i3 a4 t0 t1 f t2 t3 f"),  # no more sessions than a group: one group, flushed midway
        (3, 0, "i0 i1 i2 a3 t0 t1 t2 f"),
    ],
)
def test_a_tick_in_groups_takes_each_groups_inputs_just_before_its_physics_and_sends_its_states_after(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, sessions: int, group: int, steps: str
) -> None:
    """An input that arrives while the earlier groups tick is applied in this tick, and a group's states do not
    wait for the later groups' physics."""
    zs = zenoh.open(ZenohSettings(listen=[f"tcp/127.0.0.1:{free_port()}"]).config())
    try:
        ws = WorkerSettings(worker_id="groups", tick_group=group)
        runtime = WorkerRuntime(SimWorkerSettings(data_dir=tmp_path), zs, "groups", sessions, worker_settings=ws)
        hosted = list(range(sessions))
        done: list[str] = []

        def took(k: int) -> int:
            done.append(f"i{k}")
            return k

        def advanced(sims: list[int]) -> list[None]:
            done.append(f"a{len(sims)}")
            return [None] * len(sims)

        monkeypatch.setattr(runtime, "_take_inputs", took)  # each session's stand-in simulation is its number
        monkeypatch.setattr(runtime_module, "_stage_ns", lambda _sim: (0, 0, 0, 0))
        monkeypatch.setattr(runtime_module, "advance_many", advanced)
        monkeypatch.setattr(runtime, "_tick_session", lambda h, _sim, _seen, _step: done.append(f"t{h}"))
        monkeypatch.setattr(runtime, "_flush_sends", lambda: done.append("f"))
        runtime._ticking = hosted  # type: ignore[assignment]
        runtime._tick(TickInfo(1, 0, 0, False))
        assert " ".join(done) == steps.replace(" |", "")
    finally:
        zs.close()  # type: ignore[no-untyped-call]


@pytest.mark.skipif(not hasattr(os, "SCHED_BATCH"), reason="no SCHED_BATCH on this OS")
@pytest.mark.parametrize("batch_helpers", [True, False])
def test_the_tick_thread_leaves_the_batch_policy_its_process_gives_every_thread(
    make_worker: Callable[..., Worker], batch_helpers: bool
) -> None:
    """As the worker process does (vrx_sim.worker.__main__): it starts SCHED_BATCH, and its threads inherit it."""
    started: list[WorkerRuntime] = []

    def start() -> None:
        before = cpu.background_thread()
        try:
            started.append(make_worker(batch_helpers=batch_helpers).runtime)
        finally:
            cpu.set_thread_policy(before)

    starter = threading.Thread(target=start)
    starter.start()
    starter.join()
    (runtime,) = started
    wait_for("ticks", lambda: runtime.scheduler.ticks > 5)  # the tick thread sets its policy before its first
    tick, send = runtime._thread, runtime._sender
    assert tick is not None and tick.native_id is not None and send is not None and send.native_id is not None
    assert cpu.policy_of_thread(send.native_id) == os.SCHED_BATCH
    assert _prep_threads(runtime) == [(os.SCHED_BATCH, 0)]  # started with the runtime, not by its first job
    assert cpu.policy_of_thread(tick.native_id) == (os.SCHED_OTHER if batch_helpers else os.SCHED_BATCH)


def _in_a_thread(fn: Callable[[], object]) -> object:
    """fn's result, run on a thread of its own (whose policy dies with it, not this process's main thread's)."""
    out: list[object] = []
    t = threading.Thread(target=lambda: out.append(fn()))
    t.start()
    t.join()
    return out[0]


REALTIME_ALLOWED = hasattr(os, "SCHED_FIFO") and bool(_in_a_thread(lambda: cpu.realtime_thread(1)))


@pytest.mark.skipif(not REALTIME_ALLOWED, reason="this process may not run a thread real-time")
def test_a_real_time_policy_is_set_on_the_calling_thread_and_a_bad_priority_is_refused_naming_it(
    caplog: pytest.LogCaptureFixture,
) -> None:
    def granted() -> tuple[bool, int | None]:
        return cpu.realtime_thread(7), cpu.policy_of_thread(0)

    def refused() -> tuple[bool, int | None]:
        return cpu.realtime_thread(100), cpu.policy_of_thread(0)

    assert _in_a_thread(granted) == (True, os.SCHED_FIFO)
    assert _in_a_thread(refused) == (False, os.SCHED_OTHER)  # it keeps the policy it had
    assert "SCHED_FIFO 100" in caplog.text and "VRX_WORKER_REALTIME_PRIORITY=0" in caplog.text


@pytest.mark.skipif(not REALTIME_ALLOWED, reason="this process may not run a thread real-time")
def test_a_real_time_thread_runs_batch_inside_batch_while_then_gets_its_priority_back() -> None:
    def policy() -> tuple[int | None, int]:
        return cpu.policy_of_thread(0), os.sched_getparam(0).sched_priority

    def run() -> tuple[object, ...]:
        cpu.realtime_thread(6)
        with cpu.batch_while():
            inside = policy()
        return inside, policy()

    def batch() -> tuple[object, ...]:
        cpu.background_thread()
        with cpu.batch_while():
            inside = policy()
        return inside, policy()

    assert _in_a_thread(run) == ((os.SCHED_BATCH, 0), (os.SCHED_FIFO, 6))
    assert _in_a_thread(batch) == ((os.SCHED_BATCH, 0), (os.SCHED_BATCH, 0))  # nothing to give back


def _keepers_of(pid: int) -> list[int]:
    """The keepawake processes a process started (vrx_sim.worker.keepawake)."""
    found = []
    for entry in Path("/proc").iterdir():
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1]) if entry.name.isdigit() else -1
            if ppid == pid and b"vrx_sim.worker.keepawake" in (entry / "cmdline").read_bytes():
                found.append(int(entry.name))
        except (OSError, ValueError):
            continue  # gone meanwhile
    return found


def _policy_of(tid: int) -> tuple[int | None, int]:
    return cpu.policy_of_thread(tid), os.sched_getparam(tid).sched_priority


def _prep_threads(runtime: WorkerRuntime) -> list[tuple[int | None, int]]:
    """The policy and priority of the runtime's preparation thread (a pool of one)."""
    threads = [t.native_id for t in runtime._prep._threads]  # type: ignore[attr-defined]
    return [_policy_of(tid) for tid in threads if tid is not None]


@pytest.mark.skipif(not REALTIME_ALLOWED, reason="this process may not run a thread real-time")
def test_a_real_time_tick_thread_sleeps_between_ticks_and_puts_its_sessions_states_itself(
    make_worker: Callable[..., Worker], monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    switch_s = sys.getswitchinterval()
    compiled_under: list[tuple[int | None, int]] = []
    compile_world = runtime_module.shared_world

    def spy(robot: str, task: str, physics: PhysicsOptions | None = None) -> object:
        compiled_under.append((cpu.policy_of_thread(0), os.sched_getparam(0).sched_priority))
        return compile_world(robot, task, physics)

    monkeypatch.setattr(runtime_module, "shared_world", spy)
    worker = make_worker(capacity=2, realtime_priority=5)
    runtime = worker.runtime
    wait_for("ticks", lambda: runtime.scheduler.ticks > 5)
    tick = runtime._thread
    assert tick is not None and tick.native_id is not None
    assert cpu.policy_of_thread(tick.native_id) == os.SCHED_FIFO and runtime.realtime
    assert not runtime.scheduler.spin  # a yielding real-time thread would leave its core to nobody else
    assert sys.getswitchinterval() == pytest.approx(0.0005)  # a tick waiting for the GIL gets it within 0.5 ms
    handed: list[int] = []
    flush = runtime._flush_sends
    monkeypatch.setattr(runtime, "_flush_sends", lambda: (handed.append(len(runtime._batch)), flush()))
    with worker.client() as client:
        report = client.run_episode("push", seed=5, max_wall_s=40.0)
    assert report.status in ("succeeded", "failed"), report.summary()
    assert report.states >= 300 and report.dropped_frames <= report.states // 10, report.summary()
    assert handed and sum(handed) <= 1  # of every put and undeclaring, only the undeclaring went to the sender
    # The preparation thread runs real-time just below the ticks (it holds the GIL they wait for), except while
    # it compiles the episode's scene, new to this runtime: that took seconds of CPU.
    assert compiled_under == [(os.SCHED_BATCH, 0)]
    assert _prep_threads(runtime) == [(os.SCHED_FIFO, 4)]
    send = runtime._sender
    assert send is not None and send.native_id is not None
    tid = send.native_id  # it may be undeclaring the closed session's entities (under SCHED_BATCH) right now
    wait_for("the sending thread real-time", lambda: _policy_of(tid) == (os.SCHED_FIFO, 4), 5)
    load = query_load(worker.peer(), runtime.worker_id)
    assert load.realtime
    # Its load carries the kernel's cap on real-time threads, as this machine has it; its start warned if lifted.
    cap = cpu.realtime_cap_pct()
    assert (load.realtime_cap_pct if load.HasField("realtime_cap_pct") else None) == cap
    assert ("cap on real-time threads is lifted" in caplog.text) is (cap is None)
    runtime.close()
    assert sys.getswitchinterval() == pytest.approx(switch_s)  # the process's own interval again


@pytest.mark.skipif(not REALTIME_ALLOWED, reason="this process may not run a thread real-time")
@pytest.mark.parametrize(("workers_priority", "expected"), [("7", (os.SCHED_FIFO, 6)), ("1", (os.SCHED_FIFO, 1))])
def test_fake_headsets_run_real_time_just_below_real_time_workers(
    monkeypatch: pytest.MonkeyPatch, workers_priority: str, expected: tuple[int, int]
) -> None:
    monkeypatch.setenv("VRX_WORKER_REALTIME_PRIORITY", workers_priority)

    def policy() -> tuple[object, int | None, int]:
        return headsets_thread(), cpu.policy_of_thread(0), os.sched_getparam(0).sched_priority

    assert _in_a_thread(policy) == ((os.SCHED_OTHER, True), *expected)


def test_the_benchmark_starts_its_workers_as_deployed_unless_told_otherwise(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("VRX_WORKER_REALTIME_PRIORITY", "VRX_WORKER_REALTIME_ZENOH"):
        monkeypatch.delenv(name, raising=False)
    assert deployed_policy(True, via_zenoh=True) == {
        "VRX_WORKER_REALTIME_PRIORITY": "10",  # as infra/compose.yaml
        "VRX_WORKER_REALTIME_ZENOH": "true",
    }
    assert deployed_policy(True, via_zenoh=False)["VRX_WORKER_REALTIME_ZENOH"] == "false"  # a gateway on its cores
    assert deployed_policy(False, via_zenoh=True) == {
        "VRX_WORKER_REALTIME_PRIORITY": "0",
        "VRX_WORKER_REALTIME_ZENOH": "false",
    }
    monkeypatch.setenv("VRX_WORKER_REALTIME_ZENOH", "false")  # the caller's environment wins
    assert deployed_policy(True, via_zenoh=True)["VRX_WORKER_REALTIME_ZENOH"] == "false"
    with environment(deployed_policy(True, via_zenoh=True)):  # for the run only: a CLI invoked in-process
        assert os.environ["VRX_WORKER_REALTIME_PRIORITY"] == "10"
    assert "VRX_WORKER_REALTIME_PRIORITY" not in os.environ and os.environ["VRX_WORKER_REALTIME_ZENOH"] == "false"


@pytest.mark.skipif(not hasattr(os, "SCHED_BATCH"), reason="no SCHED_BATCH on this OS")
def test_fake_headsets_beside_fair_scheduled_workers_never_preempt_them(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("VRX_WORKER_REALTIME_PRIORITY", raising=False)

    def policy() -> tuple[object, int | None]:
        return headsets_thread(), cpu.policy_of_thread(0)

    assert _in_a_thread(policy) == ((os.SCHED_OTHER, False), os.SCHED_BATCH)


def test_a_process_refused_real_time_says_what_to_grant_and_ticks_under_the_fair_scheduler(tmp_path: Path) -> None:
    """The refusal a container without CAP_SYS_NICE gets: the probe (the workers' own call) without that
    capability (setpriv drops it from a process this one starts; that needs root)."""
    setpriv = shutil.which("setpriv")
    if os.geteuid() != 0 or setpriv is None:
        pytest.skip("dropping a capability from a process needs root and setpriv (util-linux)")
    env = {**os.environ, "VRX_WORKER_REALTIME_PRIORITY": "5"}
    drop = ["--bounding-set=-sys_nice", "--inh-caps=-sys_nice"]
    probe = [sys.executable, "-m", "vrx_sim.worker.wakeprobe", "--seconds", "0.3"]
    run = subprocess.run([setpriv, *drop, *probe], env=env, cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    line = json.loads(run.stdout.strip().splitlines()[-1])
    assert line["realtime"] is False and line["ticks"] >= 20
    assert "could not run the tick thread real-time" in run.stderr and "CAP_SYS_NICE" in run.stderr


def test_the_bare_deadline_probe_ticks_for_its_time_and_counts_late_starts_as_the_workers_do() -> None:
    line = wakeprobe.probe(0.5)
    assert 45 <= int(line["ticks"]) <= 52  # type: ignore[call-overload]  # 100 Hz, tick 0 due at the start
    assert 0 <= int(line["late_ticks"]) <= int(line["ticks"])  # type: ignore[call-overload]
    assert line["realtime"] is False and 0 <= float(line["late_pct"]) <= 100  # type: ignore[arg-type]
    assert 0 <= float(line["late_host_pct"]) <= float(line["late_pct"])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="1-99"):
        wakeprobe.probe(0.1, priority=120)
    # A tolerance of 0: a tick that starts even 1 ns after its deadline is late, and a wake-up from a sleep
    # always comes after it: all but (at most) tick 0, due at the start, are late.
    strict = _in_a_thread(lambda: wakeprobe.probe(0.3, tolerance_ms=0.0))
    assert int(strict["late_ticks"]) >= 0.9 * int(strict["ticks"]) > 0  # type: ignore[index]


@pytest.mark.skipif(not hasattr(os, "SCHED_BATCH"), reason="no SCHED_BATCH on this OS")
def test_the_bare_deadline_probe_ticks_under_the_fair_scheduler_as_fair_workers_do_however_it_started() -> None:
    """WakeProbe starts it SCHED_BATCH; without real-time it ticks SCHED_OTHER, as a worker's tick thread then."""

    def probe_from_batch() -> object:
        cpu.background_thread()
        return wakeprobe.probe(0.1)["policy"]

    assert _in_a_thread(probe_from_batch) == os.SCHED_OTHER


@pytest.mark.skipif(not REALTIME_ALLOWED, reason="this process may not run a thread real-time")
def test_the_bare_deadline_probe_leaves_real_time_once_it_has_ticked() -> None:
    """Its summary and its process's exit (70 ms measured) ran above the workers' ticks and made them late."""

    def probe_then_policy() -> tuple[object, int | None]:
        return wakeprobe.probe(0.1, priority=5)["realtime"], cpu.policy_of_thread(0)

    assert _in_a_thread(probe_then_policy) == (True, os.SCHED_BATCH)


@pytest.mark.skipif(not REALTIME_ALLOWED, reason="this process may not run a thread real-time")
def test_the_load_benchmark_starts_its_probe_without_its_own_real_time_policy() -> None:
    """A child inherits its parent thread's policy: the probe's start-up (imports) ran real-time beside the workers'
    helpers. The real-time headsets' thread starts it; it begins under SCHED_BATCH and goes real-time to tick."""

    def start_from_a_real_time_thread() -> tuple[int | None, int | None]:
        cpu.realtime_thread(3)
        probe = WakeProbe(5.0)
        probe.start()
        try:
            assert probe._proc is not None
            return cpu.policy_of_thread(probe._proc.pid), cpu.policy_of_thread(0)
        finally:
            probe.close()

    assert _in_a_thread(start_from_a_real_time_thread) == (os.SCHED_BATCH, os.SCHED_FIFO)


def test_the_load_benchmarks_probe_reports_its_late_share_or_says_why_it_has_none(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    probe = WakeProbe(0.3)
    assert all(math.isnan(x) for x in probe.late_pcts())  # never started: no baseline, nothing to wait for
    probe.start()
    late, host = probe.late_pcts()
    assert 0 <= host <= late <= 100
    monkeypatch.setenv("VRX_WORKER_LATE_TOLERANCE_MS", "-1")  # a setting the probe refuses, as a worker would
    broken = WakeProbe(0.3)
    broken.start()
    assert all(math.isnan(x) for x in broken.late_pcts())
    assert "probe failed" in caplog.text and "late_tolerance_ms" in caplog.text  # the reason, from its stderr


def test_scheduler_reports_backlog_and_stage_timings() -> None:
    sched = DeadlineScheduler(period_s=0.01, clock=lambda: 0, stages=("physics",))
    sched.start(0)
    assert sched.backlog(0) == 1 and sched.backlog(25_000_000) == 3
    info = sched.begin(25_000_000)
    assert info.late and info.lateness_ns == 25_000_000 and sched.next_deadline_ns == PERIOD_NS
    sched.add_stage("physics", 3000, calls=2)
    sched.add_stage("physics", 3000)
    assert sched.stats(25_000_000).stages_us["physics"] == pytest.approx(2.0)  # 6 us over 3 session-ticks


# ---- rendering ------------------------------------------------------------------------------------------------
def _inputs(n: int, seed: int = 3) -> list[input_pb2.OperatorInput | None]:
    session = SimSession(shared_world("panda", "push"), mode="controller")
    session.start_episode(seed)
    op = scripted_operator(session, seed)
    out = []
    for _ in range(n):
        msg = op.act(session.tick_count / 100)
        out.append(msg)
        if msg is not None:
            session.offer_input(msg)
        session.tick()
    return out


def test_session_state_has_current_float32_poses_and_echoes_the_applied_input() -> None:
    world = shared_world("panda", "push")
    inputs = _inputs(120)
    plain, rendered = SimSession(world), SimSession(world)
    for s in (plain, rendered):
        s.start_episode(3)
    state = state_pb2.SessionState()
    for msg in inputs:
        for s in (plain, rendered):
            if msg is not None:
                s.offer_input(msg)
        plain.tick()
        result = rendered.tick()
        state = session_state(rendered, result, stamp_ns=42)
    # rendering (mj_kinematics on the session's data) leaves the simulation bitwise unchanged
    assert np.array_equal(plain.data.qpos, rendered.data.qpos)
    assert np.array_equal(plain.data.qvel, rendered.data.qvel)
    nbody = world.model.nbody
    pos, quat = body_poses(state, nbody)
    assert pos.shape == (nbody, 3) and quat.shape == (nbody, 4)
    check = mujoco.MjData(world.model)
    check.qpos[:], check.mocap_pos[:], check.mocap_quat[:] = (
        plain.data.qpos,
        plain.data.mocap_pos,
        plain.data.mocap_quat,
    )
    mujoco.mj_kinematics(world.model, check)
    assert np.array_equal(pos, check.xpos.astype(np.float32))  # poses of qpos now, not of the last substep
    assert np.array_equal(quat, check.xquat.astype(np.float32))
    last = next(m for m in reversed(inputs) if m is not None)
    assert state.tick == 120 and state.sim_time == pytest.approx(1.2)
    assert state.input_seq == last.seq and state.input_stamp_ns == last.stamp_ns and state.state_stamp_ns == 42
    # the client's view from the state alone: the tool centre and cube where the simulation has them
    scene = RemoteScene(world, 3)
    scene.update(state)
    assert np.allclose(scene.tcp(), check.site_xpos[world.index.ee_site], atol=1e-5)
    assert np.allclose(scene.cube(), rendered.task.cube_pos(rendered.data), atol=1e-5)
    assert np.allclose(scene.target(), rendered.task.target)


def test_session_state_bytes_are_what_serialize_to_string_writes_for_the_same_state() -> None:
    world = shared_world("panda", "stack")
    sim = SimSession(world)
    sim.start_episode(4)

    def reference(result: TickResult | None, stamp_ns: int) -> bytes:
        mujoco.mj_kinematics(sim.model, sim.data)
        phase = result.phase if result is not None else 0
        inp = sim.gate.latest
        state = state_pb2.SessionState(
            tick=sim.tick_count,
            sim_time=float(sim.data.time),
            phase=phase,
            phase_name=sim.task.phases[phase],
            episode_time=sim.episode_time,
            success=result is not None and result.success,
            grasped=result is not None and result.grasped,
            input_seq=inp.seq if inp is not None else 0,
            input_stamp_ns=inp.stamp_ns if inp is not None else 0,
            state_stamp_ns=stamp_ns,
        )
        state.body_pos.extend(sim.data.xpos.astype(np.float32).ravel().tolist())
        state.body_quat.extend(sim.data.xquat.astype(np.float32).ravel().tolist())
        return state.SerializeToString()

    # the initial state (no result, no input, stamp 0), then ticks with inputs, negative stamps and outcomes
    assert session_state_bytes(sim, None, 0) == reference(None, 0)
    for i, stamp in enumerate([5, -3, 2**62, -(2**63)]):
        sim.offer_input(input_pb2.OperatorInput(seq=i + 1, stamp_ns=stamp))
        result = sim.tick()
        for outcome in (result, TickResult(result.tick, 3, True, True, False), TickResult(0, 0, False, False, True)):
            assert session_state_bytes(sim, outcome, stamp) == reference(outcome, stamp)


# ---- a worker on loopback ---------------------------------------------------------------------------------------
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def open_peer(connect: str) -> zenoh.Session:
    return zenoh.open(ZenohSettings(connect=[connect], listen=["tcp/127.0.0.1:0"]).config())


def port_open(endpoint: str) -> bool:
    host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
    try:
        with socket.create_connection((host, int(port)), timeout=0.5):
            return True
    except OSError:
        return False


@dataclass
class Worker:
    runtime: WorkerRuntime
    endpoint: str
    data_dir: Path
    peers: list[zenoh.Session]

    def peer(self) -> zenoh.Session:
        s = open_peer(self.endpoint)
        self.peers.append(s)
        return s

    def client(self, **kw: object) -> HeadsetClient:
        c = HeadsetClient(self.peer(), self.runtime.worker_id, timeout_s=WAIT_S, **kw)  # type: ignore[arg-type]
        return c


@pytest.fixture
def make_worker(tmp_path: Path) -> Iterator[Callable[..., Worker]]:
    made: list[tuple[Worker, zenoh.Session]] = []

    def make(capacity: int = 4, **settings: object) -> Worker:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        zs = zenoh.open(ZenohSettings(listen=[endpoint]).config())
        wid = f"test-{len(made)}-{os.getpid()}"
        runtime = WorkerRuntime(
            SimWorkerSettings(data_dir=tmp_path),
            zs,
            wid,
            capacity=capacity,
            worker_settings=WorkerSettings(worker_id=wid, **settings),  # type: ignore[arg-type]
        )
        runtime.start()
        w = Worker(runtime, endpoint, tmp_path / "trajectories", [])
        made.append((w, zs))
        return w

    yield make
    for w, zs in made:
        w.runtime.close()
        for p in w.peers:
            p.close()  # type: ignore[no-untyped-call]
        zs.close()  # type: ignore[no-untyped-call]


def wait_for(what: str, cond: Callable[[], object], timeout_s: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(0.02)


def scraped(url: str) -> dict[str, float]:
    """A /metrics page as {sample name (with its labels): value}."""
    reply = httpx.get(url, timeout=10)
    assert reply.status_code == 200, reply.text
    out: dict[str, float] = {}
    for family in text_string_to_metric_families(reply.text):
        for sample in family.samples:
            labels = ",".join(f"{k}={v}" for k, v in sorted(sample.labels.items()))
            out[f"{sample.name}{{{labels}}}" if labels else sample.name] = float(sample.value)
    return out


def test_a_worker_serves_its_health_its_readiness_and_prometheus_metrics(make_worker: Callable[..., Worker]) -> None:
    worker = make_worker(capacity=1)
    runtime = worker.runtime
    server = ObserveServer(runtime, "127.0.0.1", 0, spool=None)
    server.start()
    base = f"http://127.0.0.1:{server.port}"
    try:
        reply = httpx.get(f"{base}/healthz", timeout=10)
        assert reply.status_code == 200 and reply.json()["status"] == "ok"
        reply = httpx.get(f"{base}/readyz", timeout=10)
        assert reply.status_code == 200 and reply.json() == {
            "status": "ready",
            "worker_id": runtime.worker_id,
            "sessions": 0,
            "capacity": 1,
        }
        with worker.client() as client:
            started = client.start("push", seed=1)
            assert started.ok, started.error
            wait_for("a state", lambda: (st := client.latest_state()) is not None and st.tick > 20, 30)
            reply = httpx.get(f"{base}/readyz", timeout=10)  # its one place is taken
            assert reply.status_code == 503 and reply.json()["status"] == "full"
            m = scraped(f"{base}/metrics")
            assert m["vrx_worker_up"] == 1 and m["vrx_worker_sessions"] == 1 and m["vrx_worker_capacity"] == 1
            assert m[f"vrx_worker_info{{worker_id={runtime.worker_id}}}"] == 1
            assert m["vrx_worker_ticks_total"] >= m["vrx_worker_working_ticks_total"] >= 20
            assert 0 <= m["vrx_worker_late_ticks_total"] <= m["vrx_worker_working_ticks_total"]
            late_split = m["vrx_worker_late_ticks_host_total"] + m["vrx_worker_late_ticks_behind_total"]
            assert 0 <= late_split <= m["vrx_worker_late_ticks_total"]
            assert m["vrx_worker_episodes_started_total"] == 1 and m["vrx_worker_draining"] == 0
            assert m["vrx_worker_tick_stage_us{stage=physics}"] > 0  # read from the scheduler, as its stats log
            assert 0 < m["vrx_worker_session_tick_seconds"] < 0.1  # a session's tick, from the tick budget's window
            assert m["vrx_worker_realtime"] == float(runtime.realtime)
            assert "vrx_worker_spool_ready" not in m  # no spool given
            ended = client.end("test over")
            assert ended.ok, ended.error
        reply = httpx.get(f"{base}/nothing", timeout=10)
        assert reply.status_code == 404 and "/healthz" in reply.json()["error"]
        runtime.drain(0.0)
        reply = httpx.get(f"{base}/readyz", timeout=10)
        assert reply.status_code == 503 and reply.json()["status"] in ("draining", "stopped")
        assert runtime.wait(30)
        reply = httpx.get(f"{base}/healthz", timeout=10)  # the tick loop has stopped: restart the worker
        assert reply.status_code == 503 and reply.json()["status"] == "stopped"
        assert scraped(f"{base}/metrics")["vrx_worker_up"] == 0
    finally:
        server.stop()


def test_a_worker_process_whose_metrics_port_is_taken_says_which_setting_and_exits(tmp_path: Path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        env = {
            **os.environ,
            "VRX_ZENOH_LISTEN": f"tcp/127.0.0.1:{free_port()}",
            "VRX_WORKER_WORKER_ID": "taken-port",
            "VRX_WORKER_METRICS_PORT": str(port),
            "VRX_SIM_DATA_DIR": str(tmp_path),
        }
        run = subprocess.run(
            [sys.executable, "-m", "vrx_sim.worker"], env=env, capture_output=True, text=True, timeout=120
        )
    assert run.returncode == 2, run.stderr
    assert "VRX_WORKER_METRICS_PORT" in run.stderr and f":{port}" in run.stderr
    assert '"msg": "listening"' not in run.stderr  # it never started serving sessions


def test_fake_headset_completes_a_push_episode_end_to_end(make_worker: Callable[..., Worker]) -> None:
    gc.unfreeze()  # what other tests froze in this process: the freeze below must be the worker's
    worker = make_worker(capacity=2, tick_phase=0.25)
    with worker.client() as client:
        report = client.run_episode("push", seed=3, max_wall_s=40.0)
    # an outcome came back over the events key, states streamed, inputs were applied
    # the task's own outcome (real time on a loaded machine: a scripted person may fail, as people do), not the
    # client's time budget running out
    assert report.status in ("succeeded", "failed"), report.summary()
    assert report.states >= 300 and report.inputs_sent >= 200, report.summary()
    assert report.latency_ms and report.latency(50) < 1000.0
    assert report.dropped_frames <= report.states // 10
    kinds = [e.kind for e in client.events]
    assert kinds[0] == episode_pb2.EVENT_KIND_STARTED and kinds[-1] in protocol.OUTCOME_KINDS
    files = sorted(worker.data_dir.glob("push_controller_000003_*.mcap"))
    assert len(files) == 1
    traj = read_trajectory(files[0])
    assert traj.header.episode_id == report.episode_id and not traj.interrupted and not traj.truncated
    assert traj.outcome is not None and traj.outcome.status == report.status
    assert 0 <= len(traj) - 1 - report.last_tick <= 5  # the client saw the ticks up to (about) the last
    assert len(traj.inputs) > 0.5 * report.inputs_sent  # applied inputs are recorded (the newest per tick)
    st = worker.runtime.stats()
    assert st.ticks > 300 and st.stages_us["publish"] > 0
    load = query_load(worker.peer(), worker.runtime.worker_id)  # the counts behind its late share, for deltas
    assert load.working_ticks >= 300 and load.late_ticks <= load.working_ticks
    assert load.late_ticks_pct == pytest.approx(100 * load.late_ticks / load.working_ticks)
    assert load.late_ticks_host <= load.late_ticks and worker.runtime.scheduler.usage is not None  # Linux counts
    assert load.late_ticks_host + load.late_ticks_behind <= load.late_ticks  # the two parts never overlap
    # its ticks fell on its phase of the clock's 10 ms grid, 2.5 ms in, and its load says so
    assert load.HasField("tick_phase") and load.tick_phase == 0.25
    assert worker.runtime.scheduler.next_deadline_ns % PERIOD_NS == PERIOD_NS // 4
    assert gc.get_freeze_count() > 10_000  # what the worker loaded (modules, the world) is out of the collector's way


def test_a_worker_simulates_with_the_substeps_it_was_configured_with(
    make_worker: Callable[..., Worker], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("VRX_SIM_SUBSTEPS", "5")
    worker = make_worker(capacity=2)
    with worker.client() as client:
        assert client.start("push", seed=4).ok
        wait_for("a few ticks", lambda: (st := client.latest_state()) is not None and st.tick >= 10)
        state = client.latest_state()
        assert state is not None and state.sim_time == pytest.approx(state.tick * 0.01)  # 100 Hz ticks as ever
        assert client.end().ok
    (path,) = worker.data_dir.glob("push_controller_000004_*.mcap")
    header = read_trajectory(path).header
    assert (header.substeps, header.timestep) == (5, pytest.approx(0.002))
    assert worker.runtime.physics == PhysicsOptions(substeps=5)


def test_a_file_closing_held_up_by_the_disk_holds_up_no_open_nor_start(make_worker: Callable[..., Worker]) -> None:
    """The ends of closing files (fsync: most of a second when the journal is busy) queue apart from the opens and
    starts, in the order the episodes ended."""
    worker = make_worker(capacity=2)
    held, release, after = threading.Event(), threading.Event(), threading.Event()

    def a_stuck_fsync() -> None:
        held.set()
        release.wait(30.0)

    worker.runtime._finish_file(a_stuck_fsync)
    try:
        wait_for("the closing thread to be held up", held.is_set)
        with worker.client() as client:  # opens its session on the worker meanwhile
            reply = client.start("push", seed=2)
            assert reply.ok, reply.error
            wait_for("the episode's first state", lambda: client.latest_state() is not None)
            assert client.end().ok
        worker.runtime._finish_file(after.set)
        time.sleep(0.2)
        assert not after.is_set()  # behind the closing that waits on the disk
    finally:
        release.set()
    wait_for("the closings queued behind it", after.is_set)
    (path,) = worker.data_dir.glob("push_controller_000002_*.mcap")
    traj = read_trajectory(path)
    assert traj.outcome is not None and not traj.truncated


def test_an_episode_ending_while_the_disk_holds_its_writes_up_holds_up_no_tick(
    make_worker: Callable[..., Worker], tmp_path: Path
) -> None:
    """An episode's last writes (outcome, summary, footer) are waited for on the closing thread: the tick thread
    that ended it answers the end and goes on ticking the other sessions while the kernel holds the writes up."""
    worker = make_worker(capacity=2)
    fifo = tmp_path / "slow-disk"
    os.mkfifo(fifo)
    reader = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
    fd = os.open(fifo, os.O_WRONLY)  # a pipe's writer waits in the kernel once its buffer (64 kB) is full
    held = 200_000

    def read_all() -> None:
        os.set_blocking(reader, True)
        got = 0
        while got < held:
            got += len(os.read(reader, 1 << 16))

    release = threading.Thread(target=read_all, daemon=True)
    try:
        with worker.client() as first, worker.client() as second:
            for client, seed in ((first, 2), (second, 4)):
                reply = client.start("push", seed=seed)
                assert reply.ok, reply.error
                wait_for("the episode's first state", lambda c=client: c.latest_state() is not None)
            WRITE_BEHIND.write(fd, b"x" * held)  # the recorder's writes now queue behind one the kernel holds
            reply = first.end()
            assert reply.ok, reply.error
            ticks = worker.runtime.stats().ticks
            wait_for("the other session's ticks", lambda: worker.runtime.stats().ticks > ticks + 50, timeout_s=5.0)
            (path,) = worker.data_dir.glob("push_controller_000002_*.mcap")
            assert read_trajectory(path).truncated  # its last bytes still wait behind the held-up write
            release.start()
            wait_for("the file's last bytes", lambda: not release.is_alive() and not read_trajectory(path).truncated)
            traj = read_trajectory(path)
            assert traj.outcome is not None and traj.outcome.status == "ended"
    finally:
        if not release.is_alive() and not release.ident:
            release.start()
        release.join(timeout=10.0)
        os.close(fd)
        os.close(reader)


@pytest.mark.parametrize("tick_group", [5, 1])
def test_a_frame_pump_plays_recorded_inputs_for_headsets_end_to_end(
    make_worker: Callable[..., Worker], tick_group: int
) -> None:
    """The load benchmark's cheap headsets: recorded inputs, sent by one pump thread for both of them, drive
    their episodes as their own frame threads would (72 Hz each, consecutive sequence numbers); the two sessions
    ticked as one group or as a group each."""
    worker = make_worker(capacity=2, tick_group=tick_group)
    recording = record_inputs("push", seed=3)
    reports = []
    with FramePump() as pump, worker.client() as first, worker.client() as second:
        plays = [
            threading.Thread(target=lambda c=c: reports.append(c.run_episode("push", 3, recorded=recording, pump=pump)))
            for c in (first, second)
        ]
        for t in plays:
            t.start()
        for t in plays:
            t.join(timeout=60.0)
        hosted = [worker.runtime.sessions[c.session_id] for c in (first, second)]
    assert len(reports) == 2 and pump.failed == 0
    by_session = sorted(hosted, key=lambda h: h.session_id)
    for report, h in zip(sorted(reports, key=lambda r: r.session_id), by_session, strict=True):
        assert report.status in ("succeeded", "failed"), report.summary()  # the task's outcome, not a time-out
        assert report.inputs_sent == pytest.approx(FRAME_HZ * report.wall_s, rel=0.15), report.summary()
        assert h.accepted >= report.inputs_sent - 5  # every frame arrived in order (none stale or duplicated)
        assert report.latency_ms and report.states >= 100 and report.dropped_frames <= report.states // 10


def test_a_frame_pump_keeps_each_headset_at_its_rate_and_phase_and_stops_a_feed_at_once() -> None:
    sent: dict[str, list[tuple[int, int]]] = {"a": [], "b": [], "bad": []}

    def feed(name: str) -> Callable[[int], None]:
        def send(k: int) -> None:
            sent[name].append((k, time.perf_counter_ns()))
            if name == "bad" and k == 2:
                raise ConnectionError("publisher gone")

        return send

    with FramePump(frame_hz=50.0, slots=4) as pump:
        a = pump.play(feed("a"))
        t_a = time.perf_counter_ns()
        time.sleep(0.0075)  # a slot (5 ms) or two later
        b = pump.play(feed("b"))
        apart_ms = (time.perf_counter_ns() - t_a) / 1e6
        pump.play(feed("bad"))
        time.sleep(0.5)
        pump.stop(a)
        stopped_at = len(sent["a"])
        time.sleep(0.1)
    assert len(sent["a"]) == stopped_at  # nothing after stop returned
    for name, fed in (("a", a), ("b", b)):
        frames = [k for k, _ in sent[name]]
        # 0, 1, 2, ... each once, but for frames skipped where the machine held the pump up for a frame or more
        assert frames == sorted(set(frames)) and len(frames) + fed.skipped == fed.frames
        gaps = np.diff([t for _, t in sent[name]]) / 1e6
        assert np.median(gaps) == pytest.approx(20.0, abs=3.0)  # 50 Hz
    assert 22 <= len(sent["a"]) <= 28
    # a headset that starts a slot or more later keeps its own phase: its frames are not sent with a's
    offsets = [(tb - ta) / 1e6 % 20.0 for (_, ta), (_, tb) in zip(sent["a"][5:15], sent["b"][5:15], strict=True)]
    if apart_ms < 15.0:  # (not four slots, a whole period, apart: a machine that stalled the test that long)
        assert 2.5 < float(np.median(offsets)) < 17.5
    assert [k for k, _ in sent["bad"]] == [0, 1, 2] and pump.failed == 1  # a feed that raises stops, alone


def test_a_frame_pump_held_up_skips_the_frames_it_missed_instead_of_sending_them_in_a_burst() -> None:
    sent: list[tuple[int, int]] = []
    with FramePump(frame_hz=50.0, slots=1) as pump:
        fed = pump.play(lambda k: sent.append((k, time.perf_counter_ns())))
        time.sleep(0.1)
        with pump._lock:  # the pump's thread held up for 15 frames (as by a machine with no core for it)
            time.sleep(0.3)
        released = time.perf_counter_ns()
        time.sleep(0.2)
        pump.stop(fed)
    frames = [k for k, _ in sent]
    after = [k for k, t in sent if released <= t < released + 25_000_000]  # the held frame, one or two due then
    assert len(after) <= 3  # sent late one after the other, the 15 would all be in the first milliseconds
    assert fed.skipped >= 10 and frames == sorted(set(frames))
    assert len(frames) + fed.skipped == fed.frames  # every frame was either sent or skipped, once


def test_next_frame_skips_the_frames_whose_time_passed_by_a_whole_period() -> None:
    period = 0.01
    assert next_frame(0, 5.0, period, 5.004) == 1  # on time: the next one
    assert next_frame(0, 5.0, period, 5.0199) == 1  # frame 1 is late by less than a period: still sent
    assert next_frame(0, 5.0, period, 5.035) == 3  # frames 1 and 2 passed: 3 is due now
    assert next_frame(7, 5.0, period, 5.0) == 8  # a clock that reads earlier never goes back
    assert next_frame(3, 5.0, period, 5.0301) == 4


def test_late_share_is_that_of_the_working_ticks_between_two_loads_of_all_workers_together() -> None:
    def load(wid: str, working: int, late: int) -> worker_pb2.WorkerLoad:
        return worker_pb2.WorkerLoad(worker_id=wid, working_ticks=working, late_ticks=late)

    before = [load("a", 1000, 500), load("b", 0, 0)]
    after = [load("a", 1400, 510), load("b", 100, 30), load("c", 500, 0)]  # c started meanwhile
    assert late_share_pct(before, after) == pytest.approx(100 * (10 + 30 + 0) / (400 + 100 + 500))
    assert math.isnan(late_share_pct(after, after))  # nobody worked in between
    before[0].late_ticks_host, after[0].late_ticks_host, after[2].late_ticks_host = 400, 406, 0
    assert late_share_pct(before, after, "late_ticks_host") == pytest.approx(100 * 6 / 1000)


def test_serving_workers_fill_the_freest_workers_with_the_scene_and_say_when_places_run_out() -> None:
    loads = [
        worker_pb2.WorkerLoad(worker_id="a", sessions=1, capacity=3, scenes=["panda/push"]),
        worker_pb2.WorkerLoad(worker_id="b", sessions=0, capacity=3, scenes=["panda/push", "panda/stack"]),
        worker_pb2.WorkerLoad(worker_id="c", sessions=0, capacity=9, scenes=["panda/stack"]),
        worker_pb2.WorkerLoad(worker_id="d", sessions=0, capacity=9, scenes=["panda/push"], draining=True),
    ]
    assert serving_workers(loads, "panda/push", 5) == ["b", "a", "b", "a", "b"]
    with pytest.raises(RuntimeError, match=r"5 free places \(by their capacity and tick budget.*\), not 6"):
        serving_workers(loads, "panda/push", 6)
    with pytest.raises(RuntimeError, match="no live worker has the panda/place scene"):
        serving_workers(loads, "panda/place", 1)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="another process's CPU is read from Linux's /proc")
def test_process_cpu_measures_another_process_busy_or_idle_and_this_one() -> None:
    busy = subprocess.Popen([sys.executable, "-c", "import time\nt = time.time()\nwhile time.time() - t < 30: pass"])
    idle = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        time.sleep(0.5)  # both started
        meters = [ProcessCPU(busy.pid), ProcessCPU(idle.pid), ProcessCPU()]
        for m in meters:
            assert math.isnan(m.cores)  # nothing measured yet
            m.start()
        t = time.perf_counter()
        while time.perf_counter() - t < 1.0:  # this process busy too
            pass
        for m in meters:
            m.stop()
        first = [m.cores for m in meters]
        time.sleep(0.3)
        for m in meters:
            m.stop()  # the first stop counts
    finally:
        busy.kill()
        idle.kill()
        busy.wait()
        idle.wait()
    busy_cores, idle_cores, own_cores = first
    assert [m.cores for m in meters] == first
    assert 0.3 < busy_cores <= 1.05 and idle_cores < 0.05 and 0.3 < own_cores <= 1.05
    gone = ProcessCPU(busy.pid)  # reaped: nothing to read
    gone.start()
    gone.stop()
    assert math.isnan(gone.cores)


def test_machine_cpu_shares_come_from_the_stat_file_between_start_and_the_first_stop(tmp_path: Path) -> None:
    stat = tmp_path / "stat"

    def write(user: int, system: int, idle: int, iowait: int, steal: int, nice: int = 0) -> None:
        # user nice system idle iowait irq softirq steal guest guest_nice, then the per-core lines
        stat.write_text(
            f"cpu  {user} {nice} {system} {idle} {iowait} 0 0 {steal} 0 0\ncpu0 1 0 0 0 0 0 0 0 0 0\n"
        )  # fmt: skip

    write(100, 10, 1000, 5, 0, nice=7)
    meter = MachineCPU(stat)
    assert math.isnan(meter.busy_pct) and math.isnan(meter.steal_pct)  # nothing measured yet
    meter.start()
    # 240 ticks: 150 working, 40 niced (the keepers' spinning is idle time kept awake), 40 idle, 5 waiting for
    # I/O, 5 stolen
    write(100 + 120, 10 + 30, 1000 + 40, 5 + 5, 5, nice=7 + 40)
    meter.stop()
    assert meter.busy_pct == pytest.approx(62.5) and meter.steal_pct == pytest.approx(5 / 240 * 100)
    write(10_000, 10, 1000, 5, 0)
    meter.stop()  # the first stop counts
    assert meter.busy_pct == pytest.approx(62.5)
    missing = MachineCPU(tmp_path / "absent")
    missing.start()
    missing.stop()
    assert math.isnan(missing.busy_pct) and math.isnan(missing.steal_pct)


@pytest.mark.skipif(not Path("/proc/stat").exists(), reason="the machine's CPU is read from Linux's /proc")
def test_machine_cpu_sees_this_process_keep_a_core_busy() -> None:
    meter = MachineCPU()
    meter.start()
    t = time.perf_counter()
    while time.perf_counter() - t < 1.0:
        pass
    meter.stop()
    cores = os.cpu_count() or 1
    assert 100 / cores * 0.5 < meter.busy_pct <= 100 and 0 <= meter.steal_pct <= 100 - meter.busy_pct


def test_malformed_input_is_counted_and_the_session_carries_on(make_worker: Callable[..., Worker]) -> None:
    worker = make_worker()
    with worker.client() as client:
        reply = client.start("push", seed=1)
        assert reply.ok, reply.error
        client.send_raw(b"\xff\xff\xff")  # a truncated varint: no OperatorInput
        hosted = worker.runtime.sessions[client.session_id]
        wait_for("the malformed input to be counted", lambda: hosted.malformed == 1)
        for seq in (1, 2, 3):
            client.send_raw(input_pb2.OperatorInput(seq=seq, stamp_ns=seq).SerializeToString())
            wait_for(
                f"a state applying input {seq}",
                lambda seq=seq: (s := client.latest_state()) is not None and s.input_seq == seq,  # type: ignore[misc]
            )
        assert worker.runtime.malformed_inputs == 1 and hosted.accepted == 3
        end = client.end("test over")
        assert end.ok and end.episode_id == reply.episode_id, end.error
        again = client.end()
        assert not again.ok and "no episode" in again.error
    (path,) = worker.data_dir.glob("push_*.mcap")
    traj = read_trajectory(path)
    assert traj.outcome is not None and traj.outcome.status == "ended" and traj.outcome.reason == "test over"
    assert [m.seq for m in traj.inputs] == [1, 2, 3]


@pytest.mark.parametrize("phase", ["control", "physics", "task", "record"])
def test_a_session_whose_tick_raises_fails_alone_and_the_others_tick_on(
    make_worker: Callable[..., Worker], phase: str
) -> None:
    """A tick runs phase by phase across the sessions (their IK steps solved as one stack, their physics back
    to back, ...); a bug in one session's part of any phase ends its episode only."""
    worker = make_worker()
    with worker.client() as broken, worker.client() as fine:
        assert broken.start("push", seed=1).ok and fine.start("push", seed=2).ok
        sim = worker.runtime.sessions[broken.session_id].sim
        assert sim is not None

        def bug(*_args: object) -> None:
            raise RuntimeError(f"{phase} bug")

        owner, name = {
            "control": (sim.mapping, "plan"),
            "physics": (sim.mapping, "actuate"),
            "task": (sim.task, "step"),
            "record": (sim, "_record_tick"),
        }[phase]
        setattr(owner, name, bug)
        outcome = broken.wait_outcome(timeout_s=WAIT_S)
        assert outcome is not None and outcome.kind == episode_pb2.EVENT_KIND_FAILED
        assert outcome.detail == f"internal error: {phase} bug"
        state = fine.wait_state(lambda _s: True, timeout_s=WAIT_S)
        assert state is not None
        later = fine.wait_state(lambda s: s.tick > state.tick + 50, timeout_s=WAIT_S)
        assert later is not None and later.phase_name
        other = worker.runtime.sessions[fine.session_id].sim
        assert other is not None and other.active


def test_control_errors_name_what_is_wrong(make_worker: Callable[..., Worker]) -> None:
    worker = make_worker()
    with worker.client() as client:
        reply = client.start("juggle", seed=0)
        assert not reply.ok and "juggle" in reply.error and "push" in reply.error
        assert reply.seq == 1
        bad_robot = client.start("push", seed=0, robot="../../etc/passwd")
        assert not bad_robot.ok and "unknown robot" in bad_robot.error
        assert not client.reset().ok
        raw = next(iter(client.zenoh.get(keys.session_control(client.session_id), payload=b"\xff", timeout=WAIT_S)))
        assert raw.ok is not None
        assert "malformed" in episode_pb2.ControlReply.FromString(raw.ok.payload.to_bytes()).error
    assert not list(worker.data_dir.glob("*.mcap"))


def query_load(session: zenoh.Session, worker_id: str) -> worker_pb2.WorkerLoad:
    for reply in session.get(keys.worker_load(worker_id), timeout=WAIT_S):
        assert reply.ok is not None
        return worker_pb2.WorkerLoad.FromString(reply.ok.payload.to_bytes())
    raise AssertionError("no load reply")


def test_a_full_worker_refuses_a_new_session(make_worker: Callable[..., Worker]) -> None:
    worker = make_worker(capacity=1)
    first, second = worker.client(), worker.client()
    first.open()
    with pytest.raises(ClientError, match="full"):
        second.open()
    load = query_load(worker.peer(), worker.runtime.worker_id)
    assert load.worker_id == worker.runtime.worker_id and load.sessions == 1 and load.capacity == 1
    assert not load.draining and load.tick_rate_hz > 10  # ticking (100 Hz unless the machine is starved)
    assert 0 < load.tick_busy_pct < 50  # ticks with no episode to simulate: nearly all the time is left
    first.open()  # opening again is idempotent, not a second session
    first.close()
    wait_for("the session to close", lambda: not worker.runtime.sessions)
    second.open()
    second.close()


def test_a_worker_at_its_tick_budget_refuses_a_new_session_and_the_one_it_hosts_ticks_on(
    make_worker: Callable[..., Worker],
) -> None:
    # 0.5 % of a 10 ms tick is 50 us: less than any session's tick, so one running session fills the budget
    worker = make_worker(capacity=4, tick_budget_pct=0.5)
    runtime = worker.runtime
    first, second = worker.client(), worker.client()
    first.open()
    second.open()  # nothing has ticked yet: only the configured capacity holds
    assert query_load(worker.peer(), runtime.worker_id).capacity == 4
    second.close()
    wait_for("the second session to close", lambda: len(runtime.sessions) == 1)
    assert first.start("push", seed=4).ok
    wait_for("a measured session tick", lambda: query_load(worker.peer(), runtime.worker_id).session_tick_us > 0)
    third = worker.client()
    with pytest.raises(ClientError, match=r"tick budget holds 1 sessions .* VRX_WORKER_TICK_BUDGET_PCT=0.5"):
        third.open()
    load = query_load(worker.peer(), runtime.worker_id)
    assert load.sessions == 1 and load.capacity == 1 and load.session_tick_us > 50
    ticked = first.wait_state(lambda s: s.tick >= 50, timeout_s=WAIT_S)  # the hosted session carries on
    assert ticked is not None and ticked.tick >= 50
    first.end()
    first.close()


def test_drain_refuses_new_work_then_ends_running_episodes_and_closes_files(
    make_worker: Callable[..., Worker],
) -> None:
    worker = make_worker()
    runtime = worker.runtime
    client = worker.client()
    client.open()
    assert client.start("push", seed=2).ok
    runtime.drain(timeout_s=3.0)
    ticks_at_drain = runtime.stats().ticks
    with pytest.raises(ClientError, match="draining"):
        worker.client().open()
    assert query_load(worker.peer(), runtime.worker_id).draining
    wait_for("the episode to go on while draining", lambda: runtime.stats().ticks > ticks_at_drain + 20)
    assert runtime.sessions[client.session_id].running
    assert runtime.wait(WAIT_S), "the worker did not stop after its drain deadline"
    outcome = client.wait_outcome(timeout_s=WAIT_S)
    assert outcome is not None and outcome.kind == episode_pb2.EVENT_KIND_ENDED and outcome.detail == "worker draining"
    (path,) = worker.data_dir.glob("push_*.mcap")
    traj = read_trajectory(path)
    assert not traj.interrupted and not traj.truncated
    assert traj.outcome is not None and traj.outcome.reason == "worker draining" and len(traj) > 20
    assert not runtime.sessions


def live_workers(session: zenoh.Session) -> list[str]:
    return [str(r.ok.key_expr) for r in session.liveliness().get(keys.ALL_WORKERS, timeout=5) if r.ok is not None]


def test_liveliness_token_is_visible_until_the_worker_stops(make_worker: Callable[..., Worker]) -> None:
    worker = make_worker()
    observer = worker.peer()
    token = keys.worker_liveliness(worker.runtime.worker_id)
    wait_for("the worker's liveliness token", lambda: token in live_workers(observer))
    worker.runtime.close()
    wait_for("the token to go", lambda: token not in live_workers(observer))


RT_ONLY = pytest.mark.skipif(not REALTIME_ALLOWED, reason="this process may not run a thread real-time")


@pytest.mark.parametrize(
    ("priority", "realtime_zenoh", "zenoh_policy", "tick_threads"),
    [
        ("0", "true", (getattr(os, "SCHED_BATCH", None), 0), None),
        pytest.param("5", "false", (getattr(os, "SCHED_BATCH", None), 0), None, marks=RT_ONLY),
        pytest.param("5", "true", (getattr(os, "SCHED_FIFO", None), 4), "0", marks=RT_ONLY),
    ],
)
def test_worker_process_serves_until_sigterm_then_exits_cleanly(
    tmp_path: Path, priority: str, realtime_zenoh: str, zenoh_policy: tuple[int | None, int], tick_threads: str | None
) -> None:
    """Its Zenoh threads are helpers (SCHED_BATCH, vrx_sim.worker.cpu) unless the tick thread runs real-time and
    VRX_WORKER_REALTIME_ZENOH asks for them to run real-time too, one priority below it. Its ticks run on the tick
    thread alone, on any core, unless VRX_WORKER_REALTIME_TICK_THREADS asks for more ("0": one held on each core)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {
        **os.environ,
        "VRX_ZENOH_LISTEN": endpoint,
        "VRX_WORKER_WORKER_ID": "proc-worker",
        "VRX_WORKER_CAPACITY": "3",
        "VRX_WORKER_REALTIME_PRIORITY": priority,
        "VRX_WORKER_REALTIME_ZENOH": realtime_zenoh,
        "VRX_WORKER_METRICS_PORT": str(metrics_port := free_port()),
        "VRX_SIM_DATA_DIR": str(tmp_path),
        **({"VRX_WORKER_REALTIME_TICK_THREADS": tick_threads} if tick_threads is not None else {}),
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "vrx_sim.worker"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    observer: zenoh.Session | None = None
    try:
        wait_for("the worker process to listen", lambda: proc.poll() is None and port_open(endpoint), 60)
        observer = open_peer(endpoint)
        token = keys.worker_liveliness("proc-worker")
        wait_for("the worker process's token", lambda: token in live_workers(observer), 30)
        load = query_load(observer, "proc-worker")
        assert load.capacity == 3 and load.zenoh_realtime == (zenoh_policy[0] == getattr(os, "SCHED_FIFO", None))
        metrics = f"http://127.0.0.1:{metrics_port}"  # its health and metrics (VRX_WORKER_METRICS_PORT)
        assert httpx.get(f"{metrics}/healthz", timeout=10).status_code == 200
        scrape = scraped(f"{metrics}/metrics")
        assert scrape["vrx_worker_capacity"] == 3 and scrape["vrx_worker_spool_ready"] >= 0
        keepers: list[int] = []
        with HeadsetClient(observer, "proc-worker") as client:
            started = client.start("push", seed=2)
            assert started.ok, started.error
            wait_for("a state", lambda: (st := client.latest_state()) is not None and st.tick > 20, 30)
            if zenoh_policy[0] is not None:
                threads = {
                    int(t.name): (t / "comm").read_text() for t in Path(f"/proc/{proc.pid}/task").iterdir()
                }  # fmt: skip
                zenoh_threads = [
                    tid for tid, name in threads.items() if name.startswith(("tx-", "rx-", "net-", "acc-", "app-"))
                ]
                assert zenoh_threads
                assert {_policy_of(tid) for tid in zenoh_threads} == {zenoh_policy}
                others = [_policy_of(tid) for tid in threads if tid not in zenoh_threads]
                assert (os.SCHED_BATCH, 0) in others  # the main thread (and without real-time, every helper)
                fifo = sorted(prio for policy, prio in others if policy == getattr(os, "SCHED_FIFO", None))
                # real-time: the tick thread and, just below it, the preparation, sending, upload, logging, metrics
                # and write-behind threads (the last started by the preparation thread's first recording, with its
                # policy; and with real-time Zenoh, the threads Zenoh starts for a session, named after their
                # parent: "python")
                # The ticks: the tick thread alone, on any core; asked for, one thread a core the worker may use,
                # each held on its own (one, on any, for one core)
                fifo_policy = getattr(os, "SCHED_FIFO", None)
                cores = sorted(os.sched_getaffinity(proc.pid))
                per_core = tick_threads == "0" and len(cores) > 1
                ticks = [int(priority)] * (len(cores) if per_core else 1) if priority != "0" else []
                tickers = [tid for tid in threads if priority != "0" and _policy_of(tid) == (fifo_policy, ticks[0])]
                assert len(tickers) == len(ticks)
                if per_core:
                    assert sorted(os.sched_getaffinity(tid).pop() for tid in tickers) == cores
                elif tickers:
                    assert sorted(os.sched_getaffinity(tickers[0])) == cores  # not held on one
                helpers = [int(priority) - 1] * 6 if priority != "0" else []
                if zenoh_policy[0] == getattr(os, "SCHED_FIFO", None):
                    helpers += [int(priority) - 1] * (len(fifo) - len(helpers) - len(ticks))
                assert fifo == [*helpers, *ticks]
            # real-time, it keeps the cores it may use awake between ticks, but one (the host's headroom): a keeper
            # process each
            keepers = _keepers_of(proc.pid)
            assert sorted(os.sched_getaffinity(k).pop() for k in keepers) == (
                sorted(os.sched_getaffinity(proc.pid))[:-1] if priority != "0" else []
            )
            ended = client.end("test over")
            assert ended.ok, ended.error
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
        assert '"msg": "draining"' in err and '"msg": "exited"' in err  # JSON log lines
        wait_for("the token to go", lambda: token not in live_workers(observer))
        assert not _keepers_of(proc.pid) and not any(Path(f"/proc/{k}").exists() for k in keepers)
        # The episode went from the spool to the object store and was registered before the process exited.
        (record,) = LocalRegistry(tmp_path / "registry.sqlite").records()
        assert record.episode_id == started.episode_id and record.status == "ended"
        stored = tmp_path / "objects" / record.object_key
        assert stored.is_file() and hashlib.sha256(stored.read_bytes()).hexdigest() == record.sha256
        assert not any((tmp_path / "spool" / "ready").glob("*.mcap"))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if observer is not None:
            observer.close()  # type: ignore[no-untyped-call]


def test_a_compiled_scene_leaves_nothing_for_a_tick_thread_to_compile(tmp_path: Path) -> None:
    """In a fresh process (numba's dispatchers are per process): the state encoder's kernel is loaded by the
    scene's warm-up, not by the first state a tick thread encodes."""
    code = (
        "from vrx_sim.worker import render, runtime; from vrx_sim.world import shared_world; "
        "before = len(render._write_session_state.signatures); "
        "runtime.warm_up_scene(shared_world('panda', 'push')); "
        "print(before, len(render._write_session_state.signatures))"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    before, after = map(int, run.stdout.split())
    assert before == 0 and after >= 1


def test_session_state_says_when_the_cube_is_grasped() -> None:
    sim = SimSession(shared_world("panda", "place"))
    sim.start_episode(seed=3)
    operator = scripted_operator(sim, 3)
    result = None
    while sim.active and sim.tick_count < 1500:
        msg = operator.act(sim.tick_count / 100)
        if msg is not None:
            sim.offer_input(msg)
        result = sim.tick()
        if result.grasped:
            break
    assert result is not None and result.grasped, "the scripted operator grasps the cube within 15 s"
    assert session_state(sim, result).grasped
    assert not session_state(sim, None).grasped
