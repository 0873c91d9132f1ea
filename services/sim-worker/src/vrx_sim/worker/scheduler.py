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
over 1 ms late, 0.3 % of the first of two threads, one per core.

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

    def begin(self, now_ns: int, working: bool = True) -> TickInfo:
        """Account for the start of the next tick at now_ns and advance the deadline by exactly one period.

        Called early (before the deadline) it still runs the tick: the caller decides when to wait. An idle tick
        (working=False) that is behind re-anchors the deadlines at now_ns instead of catching up."""
        if self.t0_ns is None:
            self.start(now_ns)
        if not working and now_ns - self.next_deadline_ns > self.tolerance_ns:
            self.next_deadline_ns = self._anchor(now_ns)
        deadline = self.next_deadline_ns
        lateness = now_ns - deadline
        late = working and lateness > self.tolerance_ns
        self.working_ticks += working
        if late:
            self.late_ticks += 1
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

    def end(self, info: TickInfo, now_ns: int, cpu_ns: int | None = None) -> None:
        """Account for the end of a tick at now_ns; cpu_ns: the tick thread's CPU time during it (None: all)."""
        busy = now_ns - info.started_ns
        cpu = busy if cpu_ns is None else min(cpu_ns, busy)
        self.busy_ns += busy
        self.max_busy_ns = max(self.max_busy_ns, busy)
        if busy > self.long_tick_ns and len(self.long_ticks) < LONG_TICKS_KEPT:
            late = (info.started_ns - info.deadline_ns) / 1e6
            self.long_ticks.append(LongTick(info.index, round(late, 3), round(busy / 1e6, 3), round(cpu / 1e6, 3)))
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
        n = self.ticks
        stages = {name: (tot / calls / 1e3 if calls else 0.0) for name, (tot, calls) in list(self._stages.items())}
        return SchedulerStats(
            ticks=n,
            late_ticks=self.late_ticks,
            late_pct=100.0 * self.late_ticks / self.working_ticks if self.working_ticks else 0.0,
            working_ticks=self.working_ticks,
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
        now = self.clock()
        spin = self.spin and working
        while (wait := self.wait_ns(now)) > 0:
            if spin:
                self.yield_cpu()  # releases the GIL: the worker's other threads run meanwhile
            else:
                self.sleep(wait / NS_PER_S)
            now = self.clock()
        return self._run_tick(tick, now, working)

    def _run_tick(self, tick: Callable[[TickInfo], object], now_ns: int, working: bool) -> TickInfo:
        """Begin the next tick at now_ns, run it, end it with the thread's CPU time during it."""
        info = self.begin(now_ns, working)
        cpu0 = self.cpu_clock()
        tick(info)
        self.end(info, self.clock(), self.cpu_clock() - cpu0)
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
    ) -> None:
        """One of several threads that run the same ticks (see the module's doc): each sleeps to the next deadline
        on its own, the first one awake runs the tick under `lock`, the others find it started (its deadline has
        moved on) and sleep to the next. stop() and working() are asked under the lock, before each tick; once
        one thread sees stop() true, every other one returns too. Sleeping only: a spinning thread would hold a
        core for nothing."""
        clock = self.clock
        while not self._shared_stop:
            wait = self.wait_ns(clock())
            if wait > 0:
                self.sleep(wait / NS_PER_S)
                continue
            with lock:
                if self._shared_stop or stop():
                    self._shared_stop = True
                    return
                now = clock()
                if self.wait_ns(now) > 0:
                    continue  # another thread ran this tick while this one waited for the lock
                self._run_tick(tick, now, working())
