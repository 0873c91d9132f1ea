"""Deadline scheduler: one 100 Hz tick for every session of a process, without drift, skips or silent lateness.

Tick k is due at t0 + k * period (each deadline is the previous one plus the period, never "now + period"), so
a slow tick does not shift the ones after it and 100 ticks take one second of wall time over any stretch. A tick
that starts more than `tolerance` after its deadline is counted late; when the loop is behind (a slow tick, a
GC pause, a loaded machine), the due ticks run back to back until it has caught up: ticks are never skipped,
so simulated time and wall time stay equal and every input is applied in the tick it was due.

With a phase (a fraction of the period), the deadlines lie on a grid of the clock itself: every tick is due at a
time t with t mod period = phase * period. Processes of one host read the same monotonic clock, so workers given
the phases 0, 1/n, ... take turns: their ticks start apart instead of meeting by chance on the same cores.

A tick with no work (the caller says so: no session running) is idle: nothing is simulated in it, so an idle tick
that finds the loop behind does not make it catch up (the deadlines are re-anchored at that moment, on the grid
when there is a phase), and idle ticks are neither counted late nor counted in the late percentage (which is the
share of working ticks that started late: what operators see).

How much of a tick's wall time the tick thread was running (`oncpu_pct`, from the thread's CPU clock) tells
what made it long: near 100 the tick's own work; below, the thread waited meanwhile: preempted by other threads
of the machine (more runnable threads than cores) or waiting for the GIL that another thread of the process
held, time no change to the tick's own code wins back.

Several threads can run the same ticks (`run_shared`), each sleeping on a core of its own: the first one awake
at a deadline runs the tick. On a virtual machine a core's timer now and then wakes its thread milliseconds late
(the host ran something else on that core meanwhile); the cores are seldom late together. A bare 100 Hz deadline
on this 2-core machine, idle and beside 40 operators: 1.7-2.4 % of the wake-ups of a thread held on one core came
over 1 ms late, 0.3 % of the first of two threads, one per core. Racing for every tick, though, the threads run
the ticks on either core by chance, on the caches the last tick left on the other one: a worker's default is its
tick thread alone (VRX_WORKER_REALTIME_TICK_THREADS, docs/architecture.md).

Where the kernel counts it (`usage`, vrx_sim.worker.schedstat), each late tick is told apart by what made it
late. The hypervisor's: the tick thread's virtual CPU was not running while the thread was. A tick during
which the thread never switched out yet ran less than its wall time had that much stolen; a sleep that woke late
with no more switches than its sleeps (no wait for the GIL or a lock) and without waiting on the run queue for
the rest overslept by the host. That time is the loop's host debt until a tick starts on time again, and a late
tick whose lateness the debt covers (within the tolerance) is late by the host (`late_host_ticks`): without the
stolen time it would have started on time. The rest are the process's own and this machine's: its long ticks,
waits for the GIL, other threads preempting it. A lower bound: time stolen while the thread also switched is
not counted. Of the rest, those that started behind (`late_behind_ticks`: the tick before them ended past their
deadline) are the catch-up of a long tick; the others woke late. At 40 operators here, 56 of 80 late ticks
were behind: one long tick makes the two or three after it late. A kernel trace of such runs showed the long
ticks preempted for 4-10 ms by fair-scheduled kernel threads (kdamond, kworkers, the VM's agent) once the
real-time threads had run 93-94 % of a core's second: the kernel's real-time cap giving them their share. In
the host's slow spells the real-time threads filled 93-98 % of both cores, and the cap held all of them on a
core for ~50 ms once a second: a long tick with one switch and ~50 ms queued, then its catch-up.

The logic is separate from time: the clocks (integer nanoseconds) and the sleep are passed in, so tests drive
the scheduler with fake clocks and production uses time.perf_counter_ns, time.thread_time_ns and time.sleep.
"""

from __future__ import annotations

import os
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

NS_PER_S = 1_000_000_000

Clock = Callable[[], int]  # monotonic nanoseconds
Sleep = Callable[[float], None]  # seconds
Usage = Callable[[], tuple[int, int]]  # the calling thread's (ns it waited runnable, times it was switched in)


@dataclass(frozen=True)
class TickInfo:
    """What the tick function is told about the tick it runs."""

    index: int  # 0, 1, 2, ... without gaps
    deadline_ns: int  # when it was due
    started_ns: int  # when it started
    late: bool  # started after deadline + tolerance

    @property
    def lateness_ns(self) -> int:
        return self.started_ns - self.deadline_ns


@dataclass(frozen=True)
class SchedulerStats:
    """A snapshot of the counters (what the worker exports and its load reply carries)."""

    ticks: int
    late_ticks: int
    late_pct: float  # of working ticks
    late_host_ticks: int  # of the late ticks, those the host's stolen time made late (see the module's doc)
    late_host_pct: float  # those, of working ticks
    late_behind_ticks: int  # of the late ticks not the host's, those that started behind: the tick before ran past
    late_behind_pct: float  # their deadline (the rest woke late: another thread held the core, or the GIL)
    stolen_ms: float  # wall time of the ticks and wake-ups the host took from the tick threads, since start
    working_ticks: int
    tick_rate_hz: float  # measured from the tick starts of the last rate window (one second)
    busy_pct: float  # of the last rate window's wall time, the share spent inside ticks (100: none left between)
    oncpu_pct: float  # of the last rate window's tick time, the share the tick thread ran (the rest: it waited)
    backlog: int  # ticks due now and not yet run (0 when on time)
    max_backlog: int  # the most ticks that were overdue behind a starting tick (0: never more than one late)
    max_lateness_ms: float
    mean_tick_us: float  # time spent in the tick function per tick
    max_tick_us: float
    stages_us: dict[str, float] = field(default_factory=dict)  # mean per recorded call of each stage

    def to_json(self) -> dict[str, object]:
        out: dict[str, object] = {}
        for k, v in self.__dict__.items():
            if isinstance(v, dict):
                out[k] = {s: round(x, 2) for s, x in v.items()}
            else:
                out[k] = round(v, 3) if isinstance(v, float) else v
        return out


_YIELD_CPU: Callable[[], None] = getattr(os, "sched_yield", lambda: time.sleep(0))  # releases the GIL either way


def host_overslept_ns(lateness_ns: int, waited_ns: int, switches: int, sleeps: int) -> int:
    """Of a tick that started lateness_ns after its deadline on waking from `sleeps` sleeps (waited_ns on the run
    queue and switched in `switches` times meanwhile), the lateness the host took: none without a sleep (the loop
    was behind), or when the thread was switched in more often than it slept (it waited for the GIL or a lock: the
    process's own); else the part its wait on the run queue (another thread of this machine had the core) does
    not explain: its timer fired late, its virtual CPU not running."""
    if lateness_ns <= 0 or sleeps <= 0 or switches > sleeps:
        return 0
    return max(0, lateness_ns - waited_ns)


LONG_TICKS_KEPT = 64  # long ticks kept between two reports (the caller's); later ones show in the stats alone


@dataclass(frozen=True)
class LongTick:
    """A tick that took longer than the scheduler's `long_tick_s`: its own duration and how much of it the tick
    thread ran (near all of it: its own work was slow; much less: it waited, preempted, for the GIL or in the
    kernel)."""

    index: int
    late_ms: float  # how long after its deadline it started
    busy_ms: float
    oncpu_ms: float
    switches: int | None = None  # times the thread was switched in during it (None: not counted)
    queued_ms: float | None = None  # of busy_ms, the time it waited runnable (another thread had its core)
    stolen_ms: float = 0.0  # of busy_ms, the time its virtual CPU was not running (no switch: steal)


class DeadlineScheduler:
    def __init__(
        self,
        period_s: float = 0.01,
        tolerance_s: float = 0.001,
        clock: Clock = time.perf_counter_ns,
        sleep: Sleep = time.sleep,
        cpu_clock: Clock = time.thread_time_ns,
        rate_window_s: float = 1.0,
        stages: Iterable[str] = (),
        spin: bool = False,
        yield_cpu: Callable[[], None] = _YIELD_CPU,
        phase: float | None = None,
        long_tick_s: float = 0.02,
        usage: Usage | None = None,
    ) -> None:
        if period_s <= 0:
            raise ValueError(f"period must be positive, not {period_s}")
        if phase is not None and not 0.0 <= phase < 1.0:
            raise ValueError(f"a phase is a fraction of the period, 0 <= phase < 1, not {phase}")
        self.period_ns = round(period_s * NS_PER_S)
        self.phase_ns = None if phase is None else round(phase * self.period_ns) % self.period_ns
        self.tolerance_ns = round(tolerance_s * NS_PER_S)
        self.clock = clock
        self.sleep = sleep
        self.cpu_clock = cpu_clock
        self.rate_window_ns = round(rate_window_s * NS_PER_S)
        self.long_tick_ns = round(long_tick_s * NS_PER_S)
        self.long_ticks: list[LongTick] = []  # the ticks over long_tick_s, for the caller to report and clear
        self.usage = usage  # the kernel's counters of the calling thread (None: late ticks are not told apart)
        # Between working ticks, yield the CPU in a loop instead of sleeping: on the virtual machines measured
        # here a tick after a pause costs more than back to back, least after yielding (one session every 10 ms:
        # 220 us back to back, 423 yielding, 515 spinning in Python, 562 sleeping; five: 243, 213, 308, 341).
        # Idle ticks (no episode running) still sleep.
        self.spin = spin
        self.yield_cpu = yield_cpu
        self.t0_ns: int | None = None
        self.next_deadline_ns = 0
        self.ticks = 0
        self.working_ticks = 0
        self.late_ticks = 0
        self.late_host_ticks = 0
        self.late_behind_ticks = 0
        self.stolen_ns = 0
        self._host_debt_ns = 0  # stolen time since a tick last started on time
        self._last_end_ns: int | None = None
        self.max_backlog = 0
        self.max_lateness_ns = 0
        self.busy_ns = 0
        self.max_busy_ns = 0
        self.tick_rate_hz = 0.0
        self.busy_pct = 0.0
        self.oncpu_pct = 0.0
        self._starts: deque[int] = deque()
        # (end, busy ns, on-CPU ns) of the ticks that ended in the rate window
        self._busy: deque[tuple[int, int, int]] = deque()
        self._window_busy_ns = 0
        self._window_cpu_ns = 0
        # Stage timings: name -> [total ns, calls]. Pre-declared stages keep the dict from growing while another
        # thread copies it.
        self._stages: dict[str, list[int]] = {name: [0, 0] for name in stages}
        self._shared_stop = False  # run_shared: a thread saw stop() true, the others return too

    # ---- pure logic: everything takes `now` --------------------------------------------------------------
    def start(self, now_ns: int | None = None) -> None:
        """Tick 0 is due now (or at now_ns); with a phase, at the first time of the grid from then on."""
        now = self.clock() if now_ns is None else now_ns
        self.t0_ns = now if self.phase_ns is None else now + (self.phase_ns - now) % self.period_ns
        self.next_deadline_ns = self.t0_ns

    def _anchor(self, now_ns: int) -> int:
        """The deadline an idle tick at now_ns re-anchors to: now, or the grid's last time up to now."""
        return now_ns if self.phase_ns is None else now_ns - (now_ns - self.phase_ns) % self.period_ns

    @property
    def started(self) -> bool:
        return self.t0_ns is not None

    def wait_ns(self, now_ns: int) -> int:
        """How long until the next tick is due (0: due now or overdue)."""
        return max(0, self.next_deadline_ns - now_ns)

    def backlog(self, now_ns: int) -> int:
        """Ticks due at now_ns and not yet started."""
        if now_ns < self.next_deadline_ns:
            return 0
        return (now_ns - self.next_deadline_ns) // self.period_ns + 1

    def begin(self, now_ns: int, working: bool = True, overslept_ns: int = 0) -> TickInfo:
        """Account for the start of the next tick at now_ns and advance the deadline by exactly one period.

        Called early (before the deadline) it still runs the tick: the caller decides when to wait. An idle tick
        (working=False) that is behind re-anchors the deadlines at now_ns instead of catching up. overslept_ns:
        how much of the wait before it the host took (`host_overslept_ns`)."""
        if self.t0_ns is None:
            self.start(now_ns)
        if not working and now_ns - self.next_deadline_ns > self.tolerance_ns:
            self.next_deadline_ns = self._anchor(now_ns)
        deadline = self.next_deadline_ns
        lateness = now_ns - deadline
        behind = self._last_end_ns is not None and self._last_end_ns > deadline + self.tolerance_ns
        if not behind:
            self._host_debt_ns = 0  # the loop was not behind: whatever made this tick late, it happened now
        self._host_debt_ns += overslept_ns
        self.stolen_ns += overslept_ns
        late = working and lateness > self.tolerance_ns
        self.working_ticks += working
        if late:
            self.late_ticks += 1
            host = lateness - self._host_debt_ns <= self.tolerance_ns
            self.late_host_ticks += host
            self.late_behind_ticks += behind and not host
            self.max_backlog = max(self.max_backlog, self.backlog(now_ns) - 1)
        self.max_lateness_ns = max(self.max_lateness_ns, lateness)
        info = TickInfo(self.ticks, deadline, now_ns, late)
        self.ticks += 1
        self.next_deadline_ns = deadline + self.period_ns
        starts = self._starts
        starts.append(now_ns)
        horizon = now_ns - self.rate_window_ns
        while starts and starts[0] <= horizon:
            starts.popleft()
        span = starts[-1] - starts[0]
        self.tick_rate_hz = (len(starts) - 1) * NS_PER_S / span if span > 0 else 0.0
        return info

    def end(
        self,
        info: TickInfo,
        now_ns: int,
        cpu_ns: int | None = None,
        switches: int | None = None,
        queued_ns: int | None = None,
    ) -> None:
        """Account for the end of a tick at now_ns; cpu_ns: the tick thread's CPU time during it (None: all);
        switches: the times it was switched in during it (None: not counted; 0: whatever it did not run of the
        tick, the host took); queued_ns: the time it waited runnable meanwhile (None: not counted)."""
        busy = now_ns - info.started_ns
        cpu = busy if cpu_ns is None else min(cpu_ns, busy)
        stolen = busy - cpu if switches == 0 else 0
        self.stolen_ns += stolen
        self._host_debt_ns += stolen
        self._last_end_ns = now_ns
        self.busy_ns += busy
        self.max_busy_ns = max(self.max_busy_ns, busy)
        if busy > self.long_tick_ns and len(self.long_ticks) < LONG_TICKS_KEPT:
            late = (info.started_ns - info.deadline_ns) / 1e6
            self.long_ticks.append(
                LongTick(
                    info.index,
                    round(late, 3),
                    round(busy / 1e6, 3),
                    round(cpu / 1e6, 3),
                    switches,
                    None if queued_ns is None else round(queued_ns / 1e6, 3),
                    round(stolen / 1e6, 3),
                )
            )
        ends = self._busy
        ends.append((now_ns, busy, cpu))
        self._window_busy_ns += busy
        self._window_cpu_ns += cpu
        horizon = now_ns - self.rate_window_ns
        while ends[0][0] <= horizon:
            _, gone_busy, gone_cpu = ends.popleft()
            self._window_busy_ns -= gone_busy
            self._window_cpu_ns -= gone_cpu
        assert self.t0_ns is not None
        window = min(self.rate_window_ns, now_ns - self.t0_ns)
        self.busy_pct = min(100.0, 100.0 * self._window_busy_ns / window) if window > 0 else 0.0
        self.oncpu_pct = 100.0 * self._window_cpu_ns / self._window_busy_ns if self._window_busy_ns > 0 else 100.0

    def add_stage(self, name: str, ns: int, calls: int = 1) -> None:
        """Add time spent in one stage of a tick (per session: calls counts the sessions it covered)."""
        entry = self._stages.get(name)
        if entry is None:
            entry = self._stages[name] = [0, 0]
        entry[0] += ns
        entry[1] += calls

    def stats(self, now_ns: int | None = None) -> SchedulerStats:
        """Counters as of now (thread-safe enough to call from another thread: it only reads)."""
        now = self.clock() if now_ns is None else now_ns
        n, working = self.ticks, self.working_ticks

        def share(count: int) -> float:  # of the working ticks
            return 100.0 * count / working if working else 0.0

        stages = {name: (tot / calls / 1e3 if calls else 0.0) for name, (tot, calls) in list(self._stages.items())}
        return SchedulerStats(
            ticks=n,
            late_ticks=self.late_ticks,
            late_pct=share(self.late_ticks),
            late_host_ticks=self.late_host_ticks,
            late_host_pct=share(self.late_host_ticks),
            late_behind_ticks=self.late_behind_ticks,
            late_behind_pct=share(self.late_behind_ticks),
            stolen_ms=self.stolen_ns / 1e6,
            working_ticks=working,
            tick_rate_hz=self.tick_rate_hz,
            busy_pct=self.busy_pct,
            oncpu_pct=self.oncpu_pct,
            backlog=self.backlog(now) if self.started else 0,
            max_backlog=self.max_backlog,
            max_lateness_ms=max(self.max_lateness_ns, 0) / 1e6,
            mean_tick_us=self.busy_ns / n / 1e3 if n else 0.0,
            max_tick_us=self.max_busy_ns / 1e3,
            stages_us=stages,
        )

    # ---- with time ------------------------------------------------------------------------------------------
    def run_once(self, tick: Callable[[TickInfo], object], working: bool = True) -> TickInfo:
        """Wait for the next deadline (not at all when behind), then run one tick (idle: see begin)."""
        if self.t0_ns is None:
            self.start()
        before = self._usage_now()
        now = self.clock()
        spin = self.spin and working
        sleeps = 0
        while (wait := self.wait_ns(now)) > 0:
            if spin:
                self.yield_cpu()  # releases the GIL: the worker's other threads run meanwhile
            else:
                self.sleep(wait / NS_PER_S)
                sleeps += 1
            now = self.clock()
        return self._run_tick(tick, now, working, before, sleeps)

    def _usage_now(self) -> tuple[int, int] | None:
        """The kernel's counters of the calling thread now (`usage`); None where they are not read."""
        return self.usage() if self.usage is not None else None

    def _run_tick(
        self,
        tick: Callable[[TickInfo], object],
        now_ns: int,
        working: bool,
        before: tuple[int, int] | None = None,
        sleeps: int = 0,
    ) -> TickInfo:
        """Begin the next tick at now_ns, run it, end it with the thread's CPU time during it; with `usage`, with
        what the kernel counted of the thread during the wait (from `before`, over `sleeps` sleeps) and the tick."""
        start = self._usage_now()
        overslept = 0
        if working and before is not None and start is not None:
            lateness = now_ns - self.next_deadline_ns
            overslept = host_overslept_ns(lateness, start[0] - before[0], start[1] - before[1], sleeps)
        info = self.begin(now_ns, working, overslept)
        cpu0 = self.cpu_clock()
        tick(info)
        end_ns, cpu, end = self.clock(), self.cpu_clock() - cpu0, self._usage_now()
        if start is not None and end is not None:
            queued, switched = end
            self.end(info, end_ns, cpu, switched - start[1], queued - start[0])
        else:
            self.end(info, end_ns, cpu)
        return info

    def run(
        self, tick: Callable[[TickInfo], object], stop: Callable[[], bool], working: Callable[[], bool] = lambda: True
    ) -> None:
        """Run ticks until stop() is true (checked before each tick); working() says whether the next one has work."""
        while not stop():
            self.run_once(tick, working())

    def stop_shared(self) -> None:
        """Every thread in run_shared returns (at its next wake-up) without another tick."""
        self._shared_stop = True

    def run_shared(
        self,
        tick: Callable[[TickInfo], object],
        stop: Callable[[], bool],
        working: Callable[[], bool],
        lock: threading.Lock,
        beat: Callable[[], object] | None = None,
    ) -> None:
        """One of several threads that run the same ticks (see the module's doc): each sleeps to the next deadline
        on its own, the first one awake runs the tick under `lock`, the others find it started (its deadline has
        moved on) and sleep to the next. stop() and working() are asked under the lock, before each tick; once
        one thread sees stop() true, every other one returns too. Sleeping only: a spinning thread would hold a
        core for nothing. beat: called each time the thread wakes (the keeper of its core watches those)."""
        clock = self.clock
        before, sleeps = self._usage_now(), 0
        while not self._shared_stop:
            wait = self.wait_ns(clock())
            if wait > 0:
                self.sleep(wait / NS_PER_S)
                sleeps += 1
                if beat is not None:
                    beat()
                continue
            with lock:
                if self._shared_stop or stop():
                    self._shared_stop = True
                    return
                now = clock()
                if self.wait_ns(now) <= 0:  # else another thread ran this tick while this one waited for the lock
                    self._run_tick(tick, now, working(), before, sleeps)
            before, sleeps = self._usage_now(), 0
