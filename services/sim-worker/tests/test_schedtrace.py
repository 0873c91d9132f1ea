"""The scheduler trace's reading (vrx_sim.worker.schedtrace) on records in the kernel's own format, and a real
recording where the kernel's tracer can be used (Linux, root)."""

from __future__ import annotations

import math
import os
import threading
import time
from pathlib import Path

import pytest

from vrx_sim.quantiles import percentile
from vrx_sim.worker import cpu, schedtrace
from vrx_sim.worker.schedtrace import Thread, summarize

HEADER = [
    "# tracer: nop\n",
    "#\n",
    "# entries-in-buffer/entries-written: 12/12   #P:2\n",
    "#           TASK-PID     CPU#  |||||  TIMESTAMP  FUNCTION\n",
]
TICK_A, TICK_B, TX, SLEEPER = 101, 202, 303, 404
THREADS = {
    TICK_A: Thread("worker:w0", "vrx-tick-w0"),
    TICK_B: Thread("worker:w1", "vrx-tick-w1"),
    TX: Thread("worker:w0", "tx-0"),
    SLEEPER: Thread("headsets", "vrobotix"),
}


def switch(ts: float, core: int, prev: int, state: str, nxt: int, prev_comm: str = "x") -> str:
    return (
        f"          {prev_comm}-{prev}     [{core:03d}] d..2.  {ts:.6f}: sched_switch: prev_comm={prev_comm} "
        f"prev_pid={prev} prev_prio=120 prev_state={state} ==> next_comm=y next_pid={nxt} next_prio=89\n"
    )


def waking(ts: float, core: int, by: int, pid: int) -> str:
    return (
        f"          z-{by}     [{core:03d}] d.h2.  {ts:.6f}: sched_waking: comm=tx-0 pid={pid} prio=90 target_cpu=000\n"
    )


def record() -> list[str]:
    """Over 10 ms on 2 cores: tick A runs 1-6 ms on core 0, tick B 4-9 ms on core 1 (2 ms of overlap); the
    transmit thread wakes at 4.5 ms, while both run, and gets core 0 when A sleeps at 6 ms (1.5 ms waited);
    a thread on its way to sleep is woken before it is out (a stale wake-up: no wait), then sleeps."""
    return [
        *HEADER,
        switch(100.000, 0, 0, "R", SLEEPER),
        switch(100.000, 1, 0, "R", 0),
        switch(100.001, 0, SLEEPER, "S", TICK_A),
        waking(100.0012, 0, TICK_A, SLEEPER),  # stale: it switched out asleep just before
        switch(100.004, 1, 0, "R", TICK_B),
        waking(100.0045, 1, TICK_B, TX),
        switch(100.006, 0, TICK_A, "S", TX),
        switch(100.0065, 0, TX, "S", 0),
        switch(100.009, 1, TICK_B, "S", 0, prev_comm="vrx tick b"),  # a name with a space
        switch(100.010, 0, 0, "R", 0),
    ]


def test_the_overlap_of_ticks_and_the_waits_behind_them_are_read_from_the_record() -> None:
    s = summarize(record(), THREADS)
    assert s["cores"] == 2 and s["traced_s"] == pytest.approx(0.010)
    assert s["ticks_overlap_pct"] == pytest.approx(20.0)  # 2 of 10 ms
    assert s["zenoh_wait_ms_p99"] == pytest.approx(1.5)
    # its one wait (1.5 ms) is under LONG_WAIT_MS: nothing to blame
    assert s["zenoh_long_waits"] == 0 and math.isnan(s["zenoh_waits_behind_ticks_pct"])
    rows = {r["thread"]: r for r in s["threads"]}
    assert rows["worker:w0/vrx-tick-w0"]["cpu_cores"] == pytest.approx(0.5)  # 5 of 10 ms
    assert rows["worker:w1/vrx-tick-w1"]["cpu_cores"] == pytest.approx(0.5)
    assert rows["worker:w0/tx-0"]["waits"] == 1 and rows["worker:w0/tx-0"]["wait_ms_max"] == pytest.approx(1.5)
    assert rows["headsets/vrobotix"]["waits"] == 0  # the stale wake-up is not a wait


def test_a_long_wait_while_every_core_ran_a_tick_is_blamed_on_the_ticks() -> None:
    lines = record()
    # the transmit thread wakes earlier, at 3.5 ms: 2.5 ms until 6 ms, of which 2 (4-6 ms) both cores ran ticks
    lines[lines.index(waking(100.0045, 1, TICK_B, TX))] = waking(100.0035, 0, TICK_A, TX)
    s = summarize(lines, THREADS)
    assert s["zenoh_long_waits"] == 1
    assert s["zenoh_waits_behind_ticks_pct"] == pytest.approx(80.0)
    assert s["zenoh_wait_ms_p99"] == pytest.approx(2.5)


def test_a_preempted_thread_waits_from_its_preemption() -> None:
    lines = [
        *HEADER,
        switch(5.000, 0, 0, "R", TX),
        switch(5.001, 0, TX, "R+", TICK_A),  # preempted, runnable
        switch(5.004, 0, TICK_A, "S", TX),  # 3 ms later back on the core
        switch(5.005, 0, TX, "S", 0),
    ]
    s = summarize(lines, THREADS, cores=1)
    assert s["cores"] == 1 and s["zenoh_wait_ms_p99"] == pytest.approx(3.0)
    assert s["zenoh_long_waits"] == 1 and s["zenoh_waits_behind_ticks_pct"] == pytest.approx(100.0)  # one core


def test_a_wake_up_of_a_thread_still_on_its_core_is_not_the_start_of_a_wait() -> None:
    # the transmit thread ran on core 1 before the record began: a wake-up reaches it on its way to sleep
    unseen = [
        waking(7.000, 0, 0, TX),
        switch(7.001, 1, TX, "S", 0),  # asleep: that wake-up was stale
        waking(7.005, 0, 0, TX),
        switch(7.006, 1, 0, "R", TX),  # 1 ms after the wake-up that woke it
        switch(7.007, 1, TX, "S", 0),
    ]
    # seen on core 0, woken there (stale), then preempted: it waits from its preemption
    seen = [
        switch(7.010, 0, 0, "R", TX),
        waking(7.011, 1, 0, TX),
        switch(7.012, 0, TX, "R+", TICK_A),
        switch(7.015, 0, TICK_A, "S", TX),
        switch(7.016, 0, TX, "S", 0),
    ]
    for events, waited_ms in ((unseen, 1.0), (seen, 3.0)):
        rows = {r["thread"]: r for r in summarize([*HEADER, *events], THREADS)["threads"]}
        assert rows["worker:w0/tx-0"]["waits"] == 1
        assert rows["worker:w0/tx-0"]["wait_ms_max"] == pytest.approx(waited_ms)


def test_threads_are_told_apart_by_process_and_name() -> None:
    assert Thread("worker:w0", "vrx-tick-w0").ticks and not Thread("worker:w0", "tx-0").ticks
    assert Thread("worker:w0", "rx-12").zenoh and Thread("worker:w0", "net-0").zenoh
    assert not Thread("headsets", "tx-0").zenoh  # the headsets' own Zenoh threads are not the workers'
    assert not Thread("worker:w0", "python").zenoh
    me = schedtrace.process_label(os.getpid(), headsets_pid=os.getpid())
    assert me == "headsets"
    assert schedtrace.headline(None) == dict.fromkeys(
        ("ticks_overlap_pct", "zenoh_wait_ms_p99", "zenoh_waits_behind_ticks_pct")
    )


def test_a_thread_named_for_the_kernel_shows_under_that_name() -> None:
    if not cpu.name_thread("probe"):  # not Linux
        pytest.skip("thread names for the kernel are Linux's")
    seen: list[str] = []

    def run() -> None:
        assert cpu.name_thread("vrx-tick-a-very-long-worker-id")
        seen.append(Path(f"/proc/self/task/{threading.get_native_id()}/comm").read_text().strip())

    t = threading.Thread(target=run)
    t.start()
    t.join()
    assert seen == ["vrx-tick-a-very"]  # the kernel keeps 15 bytes


def test_a_real_recording_names_the_threads_that_ran(tmp_path: Path) -> None:
    if reason := schedtrace.unavailable():
        pytest.skip(reason)
    trace = schedtrace.SchedTrace(tmp_path / "t.txt")
    stop = threading.Event()

    def ticking() -> None:  # 2 ms of work, then a sleep, as a tick thread
        cpu.name_thread("vrx-tick-test")
        while not stop.is_set():
            end = time.perf_counter() + 0.002
            while time.perf_counter() < end:
                pass
            time.sleep(0.003)

    t = threading.Thread(target=ticking)
    t.start()
    try:
        time.sleep(0.05)
        trace.start()
        time.sleep(0.5)
        trace.stop()
    finally:
        stop.set()
        t.join()
    assert not trace.instance.exists()  # its tracefs instance is gone with the recording
    s = trace.summary()
    rows = {r["thread"]: r for r in s["threads"]}
    tick = rows["headsets/vrx-tick-test"]  # this process stands for the headsets' by default
    assert 0.1 < tick["cpu_cores"] < 0.8 and tick["waits"] >= 50  # ~40 % busy, ~100 wake-ups
    assert s["traced_s"] == pytest.approx(0.5, abs=0.2) and s["events"] > 100


def test_a_tracer_that_refuses_the_trace_is_named_in_the_error(tmp_path: Path) -> None:
    if os.geteuid() != 0:
        pytest.skip("the trace needs root")
    # a folder laid out as tracefs but without the scheduler's events (a kernel built without them)
    (tmp_path / "instances").mkdir()
    trace = schedtrace.SchedTrace(tmp_path / "t.txt", tracefs=tmp_path)
    with pytest.raises(schedtrace.TraceUnavailable, match=r"refused the trace .*sched_switch"):
        trace.start()
    trace.stop()  # never started: nothing to stop, nothing read
    assert not trace.stopped


def test_wait_percentiles_interpolate_as_the_load_lines_others_do() -> None:
    # two preemptions of the transmit thread, 1 and 3 ms: the p50 is between them (2 ms), as np.percentile has
    # it for the load line's latencies, not the nearest rank's 3 ms
    lines = [
        *HEADER,
        switch(5.000, 0, 0, "R", TX),
        switch(5.001, 0, TX, "R+", TICK_A),
        switch(5.002, 0, TICK_A, "S", TX),
        switch(5.003, 0, TX, "R+", TICK_A),
        switch(5.006, 0, TICK_A, "S", TX),
        switch(5.007, 0, TX, "S", 0),
    ]
    s = summarize(lines, THREADS, cores=1)
    row = {r["thread"]: r for r in s["threads"]}["worker:w0/tx-0"]
    assert row["waits"] == 2 and row["wait_ms_p50"] == pytest.approx(2.0)
    assert s["zenoh_wait_ms_p99"] == pytest.approx(percentile([1.0, 3.0], 99)) == pytest.approx(2.98)
