"""How a worker's threads share the CPU: the tick thread has deadlines, every other thread yields to it.

Under Linux's fair scheduler a thread that wakes up preempts the one running. A worker's Zenoh threads wake once
per operator input, its preparation and upload threads and anything else on the machine (fake headsets in the
load benchmark) wake as they please; at 40 operators on 2 cores each tick thread was preempted ~2000 times a
second, in the middle of its sessions, and each time went on with cold caches: a session tick cost 2.4x the CPU
of the same code running alone (596 us against 250 us per session tick, stage by stage).

A thread under SCHED_BATCH never preempts on waking: it runs when the tick thread sleeps, or at the scheduler's
tick. The worker's process starts SCHED_BATCH (every thread it starts inherits it: Zenoh's, the uploader, the
preparation thread), and the tick thread alone goes back to SCHED_OTHER. No privilege is needed for either, and
a batch thread is not starved. Where the policies do not exist (not Linux) nothing changes.

Where the deployment grants it (root, or CAP_SYS_NICE with an rtprio limit: see infra/compose.yaml), the tick
thread can run real-time instead (`realtime_thread`, VRX_WORKER_REALTIME_PRIORITY), as robot control loops do:
then no thread of the fair scheduler delays it at all, however many are runnable (at 40 operators on 2 cores
the share of its tick time it ran went from ~70 % to ~98 %). A real-time thread must sleep between ticks
(a yield lets only threads of its own priority run); it then leaves the cores to everyone else between ticks.
It is off by default: where the ticks take most of the cores, the threads it preempts (Zenoh's I/O, the
headsets') starve instead (p99 latency of 130-240 ms, when the ticks cost twice what they do now). Beside a
real-time tick thread, the helpers that take the GIL run real-time one priority below it (`helper_thread`): a
batch thread holding the GIL the tick thread waits for would wait itself behind every real-time thread.

Linux caps real-time threads (`realtime_cap_pct`): by default they may run 95 % of each second on a core
(kernel.sched_rt_runtime_us = 950000 of sched_rt_period_us = 1000000), and once a core's real-time threads have
used that, they all wait to the end of the second, up to 50 ms, while the fair scheduler's threads run. On this
2-core machine at 40 operators the real-time threads (two workers' ticks, their Zenoh threads, the benchmark's
headsets) take about 1.7 of the 2 cores, and in a slow spell a core's share went over the cap: the kernel logged
"sched: RT throttling activated", and both workers had ticks of 55-71 ms of which their tick threads ran 5-12 ms,
followed by a backlog (that run: 5.7 % late ticks, p99 input-to-state 42 ms). Lifting the cap
(kernel.sched_rt_runtime_us = -1) made it worse, not better: at 40 operators, seven alternating pairs, late ticks
averaged 0.50 % capped against 1.93 % lifted, with twice as many ticks waiting over 2 ms for their core. The worker
warns at start when its tick thread runs real-time with the cap lifted (infra/sysctl.d/90-vrobotix-worker.conf
sets the default back), and its load carries the cap, so that benchmark figures say which they were measured
under. Since Linux 6.12 a deadline server gives the fair scheduler's threads the same 5 % (50 ms of each second,
run at once at the end of a second that real-time threads filled): the keepers that hold the cores awake are
fair threads, and they step aside when starved, so that the server does not run them in a tick's middle
(vrx_sim.worker.keepawake).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

log = logging.getLogger(__name__)

PROC_SYS_KERNEL = Path("/proc/sys/kernel")


PR_SET_NAME = 15  # linux/prctl.h: the kernel keeps the name's first 15 bytes


def name_thread(name: str | None = None) -> bool:
    """Gives the calling thread `name` (None: its Python name; the first 15 bytes) as the kernel's name for it:
    the one `top -H`, `ps -L` and the scheduler's trace show (Python's thread names stay in Python).
    vrx_sim.worker.schedtrace tells the tick threads apart by it. Whether it was set (Linux only)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        wanted = (threading.current_thread().name if name is None else name).encode()
        return int(libc.prctl(PR_SET_NAME, wanted, 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def _apply(policy: int, priority: int = 0) -> Exception | None:
    """Sets the calling thread's policy (the OS call exists: the callers check); the refusal, None if granted."""
    try:
        os.sched_setscheduler(0, policy, os.sched_param(priority))
    except (OSError, OverflowError) as exc:  # e.g. a sandbox that forbids it: the thread keeps its policy
        return exc
    return None


def set_thread_policy(policy: int | None) -> bool:
    """The calling thread runs under `policy` (an os.SCHED_* value) from now on; None or no such OS call: no-op."""
    if policy is None or not hasattr(os, "sched_setscheduler"):
        return False
    refused = _apply(policy)
    if refused is not None:
        log.warning("could not set the CPU policy %s: %s", policy, refused)
    return refused is None


def background_thread() -> int | None:
    """The calling thread, and every thread it starts from now on, runs SCHED_BATCH: it never preempts the tick
    thread on waking. Returns the policy it had (for set_thread_policy), None where nothing changed."""
    before = policy_of_thread(0)
    batch = getattr(os, "SCHED_BATCH", None)
    return before if batch is not None and set_thread_policy(batch) else None


def priority_below(priority: int) -> int:
    """The real-time priority just below a tick thread's (1 at the least): for threads that must never delay a
    tick but must not wait behind the fair scheduler either (a worker's Zenoh threads, the benchmark's headsets)."""
    return max(1, priority - 1)


def helper_thread(tick_priority: int, what: str) -> bool:
    """Beside a real-time tick thread (tick_priority > 0), a helper thread that takes the GIL (a worker's
    preparation, sending and upload threads; its Zenoh threads where asked; the benchmark's headsets) runs
    real-time one priority below it; with tick_priority 0 it keeps its policy. Under SCHED_BATCH a helper holding
    the GIL waited behind every real-time thread of the machine while the woken tick thread waited for the GIL
    (priority inversion): most late ticks of real-time workers. Whether it was granted. A thread other than the
    main one also gets its Python name for the kernel (name_thread), so that traces and `top -H` tell it apart."""
    if threading.current_thread() is not threading.main_thread():
        name_thread()
    return bool(tick_priority) and realtime_thread(priority_below(tick_priority), what=what)


def realtime_thread(priority: int, what: str = "the tick thread") -> bool:
    """The calling thread runs SCHED_FIFO at `priority` (1-99) from now on. False where that is refused (no
    privilege, no such policy): it then keeps its policy, and the refusal is logged with what to grant."""
    fifo = getattr(os, "SCHED_FIFO", None)
    if fifo is None or not hasattr(os, "sched_setscheduler"):
        log.warning("no real-time policy on this OS: %s keeps its policy", what)
        return False
    refused = _apply(fifo, priority)
    if refused is not None:
        log.warning(
            "could not run %s real-time (SCHED_FIFO %s): %s; grant CAP_SYS_NICE and an rtprio limit "
            "(docker: cap_add SYS_NICE, ulimits rtprio) or set VRX_WORKER_REALTIME_PRIORITY=0",
            what,
            priority,
            refused,
        )
    return refused is None


@contextlib.contextmanager
def batch_while() -> Iterator[None]:
    """The calling thread runs SCHED_BATCH inside the block, then gets its policy and priority back: for long CPU
    work (compiling a scene, seconds) of a thread that otherwise runs real-time and would hold a core that long."""
    getparam = getattr(os, "sched_getparam", None)
    before = policy_of_thread(0)
    batch = getattr(os, "SCHED_BATCH", None)
    if getparam is None or before is None or batch is None or before == batch:
        yield
        return
    priority = getparam(0).sched_priority
    lowered = _apply(batch) is None
    try:
        yield
    finally:
        if lowered:
            refused = _apply(before, priority)
            if refused is not None:
                log.warning("could not give a thread its CPU policy %s back: %s", before, refused)


def deadline_thread() -> bool:
    """The calling thread runs SCHED_OTHER again (it preempts batch threads when it wakes for its deadline)."""
    return set_thread_policy(getattr(os, "SCHED_OTHER", None))


def policy_of_thread(tid: int) -> int | None:
    """The scheduling policy of a thread (os.SCHED_*; 0: the calling thread), None where it cannot be read."""
    getter = getattr(os, "sched_getscheduler", None)
    if getter is None:
        return None
    try:
        return int(getter(tid))
    except OSError:
        return None


def cap_pct(runtime_us: int, period_us: int) -> float | None:
    """The share of each period real-time threads may run, in percent, from kernel.sched_rt_runtime_us and
    kernel.sched_rt_period_us; None for no cap (a runtime of -1, or one that covers the whole period)."""
    if period_us <= 0:
        raise ValueError(f"a real-time period of {period_us} us: the kernel's is positive")
    if runtime_us < 0 or runtime_us >= period_us:
        return None
    return 100.0 * runtime_us / period_us


def realtime_cap_pct(proc_sys_kernel: Path = PROC_SYS_KERNEL) -> float | None:
    """The kernel's cap on this machine's real-time threads (`cap_pct` of its two settings; see the module
    docstring); None where there is none or it cannot be read (not Linux, a sandbox hiding /proc/sys)."""
    try:
        runtime = int((proc_sys_kernel / "sched_rt_runtime_us").read_text())
        period = int((proc_sys_kernel / "sched_rt_period_us").read_text())
        return cap_pct(runtime, period)
    except (OSError, ValueError):
        return None
