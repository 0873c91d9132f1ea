"""Keeps a worker's cores awake between its real-time ticks: one process per core that spins when nothing else
would run there.

A real-time tick thread sleeps between ticks (see vrx_sim.worker.cpu), and a core with nothing left to run goes
idle. On a virtual machine an idle core is handed back to the host, which runs other work on it; when the tick's
timer fires, the host has to give the core back first, and the tick then runs on caches and branch predictors the
other work has filled. On this 2-core machine, 20 sessions ticked every 10 ms by one thread held on one core:
284-305 us a session tick sleeping between ticks, 202 us ticked back to back, and 202 us sleeping beside a keeper
on that core; a bare 100 Hz deadline's wake-ups came over 1 ms late 1.7-2.7 % of the time, 0.4-0.8 % beside
keepers (40 operators over Zenoh: tick busy 51 % instead of 57-63 %).

A keeper runs SCHED_IDLE (below every other thread of the machine: any of them that wakes takes the core at once)
and nice 19 (its time shows as "nice" in /proc/stat, apart from the work), held on its core, and ends with the
process that started it (PR_SET_PDEATHSIG; it also checks its parent now and then). One keeper a core is enough
however many workers share the machine: a keeper holds an exclusive lock named after its core, and a second one
for that core waits on the lock, spinning only once the first is gone. The cost: the kept cores show 100 % busy
to the host, which is why the deployment asks for them (VRX_WORKER_KEEP_CORES_AWAKE, on where the ticks run
real-time).

Not every core is kept awake: `kept_cores` leaves VRX_WORKER_KEEP_AWAKE_HEADROOM_CORES (1) of them out. The host
does a virtual machine's disk and network work (its device emulation) on the machine's own CPU allowance; with
every virtual core spinning, that work went over the allowance, and the host then held the whole machine, every
core at once, until its next 100 ms accounting period. Measured on this 2-core machine, a program that reads the
clock in a loop beside another spinning core and 20 MB/s of fsynced 4 MB files (about what 40 operators' episodes
write): stalls over 2 ms 0.7-4.1 % of the time, each 10-30 ms, all ending together on a 100 ms grid; beside an
idle core instead, none. Traced under the load benchmark (sched_switch), the long ticks were these stalls: both
cores silent for 20-30 ms, then every timer at once; with one keeper the machine's steal fell from 1.2-1.6 % to
0.1-0.9 % (four alternating pairs).

A keeper that was starved steps aside (`Starvation`, `STEP_ASIDE_S`). Since Linux 6.12 the fair scheduler's threads
get a deadline server on each core (by default 50 ms of each 1 s period, deferred): when they ran less than that in
a period while real-time threads held the core, the server runs them at the end of it, the whole rest at once, and
no real-time thread preempts it. A keeper is always runnable, so on a core that real-time work filled beyond 95 %
for a second it got those 50 ms in one piece, and a tick thread held on that core waited them out in the middle of
its tick: at 40 operators over Zenoh (kernel 7.3), ticks of 50-66 ms of which the tick thread ran 6-12 ms and
waited 38-57 ms runnable, about once a second in a slow spell. Traced (sched_switch), the core ran the keeper all
that time. Shortening the real-time period (kernel.sched_rt_period_us 100000, which bounds the older real-time
throttle at 5 ms) left them as they were, and with the keepers off there were none.

So a keeper steps aside for STEP_ASIDE_S (one server period: it wakes into a fresh one) once it finds it waited
STARVED_GAP_NS for its core, or got under STARVED_SHARE of it over the trailing 950 ms (less than the server's
runtime: the server would run it), or, where the worker holds a tick thread on its core (not by default: see
RUN_MAX_NS), went on running RUN_MAX_NS while that thread did not wake (`Heartbeats`: the thread counts its
wake-ups, at least one a deadline, in a file both map). The server then finds nothing of the keeper's to run, and
the core's other fair threads, which block after a few ms of work, are all it runs. The last rule is for a run of
the server that began as the keeper woke from stepping aside, its history gone: traced, the server ran a keeper
43-50 ms from the moment it woke, and with the rule at most 12 ms.

`python -m vrx_sim.worker.keepawake --core N [--parent PID]` is one keeper; `KeepAwake` starts and stops one per
core for a worker process.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import fcntl
import logging
import mmap
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from vrx_sim.worker.processes import terminate_all

log = logging.getLogger(__name__)

PR_SET_PDEATHSIG = 1  # linux/prctl.h
CHECK_EVERY = 1 << 12  # loop turns between two looks at the clocks and the parent (about 0.1 ms of spinning)
STARVED_GAP_NS = 20_000_000  # this long between two looks: the keeper waited for its core (a tick takes < 10 ms)
# The fair deadline server's defaults (debugfs sched/fair_server): 50 ms of each 1 s, deferred to 950 ms into it.
SERVER_RUNTIME_NS, SERVER_PERIOD_NS = 50_000_000, 1_000_000_000
SHARE_WINDOW_NS = SERVER_PERIOD_NS - SERVER_RUNTIME_NS  # the trailing window the keeper's share is taken over
MARK_EVERY_NS = 10_000_000  # the window slides in steps of this
STARVED_SHARE = (SERVER_RUNTIME_NS + MARK_EVERY_NS) / SHARE_WINDOW_NS  # 6.3 %: the server's runtime and a step
MIN_SPAN_NS = 100_000_000  # the share is judged over at least this much time since the keeper (re)started
STEP_ASIDE_S = SERVER_PERIOD_NS / 1e9  # a starved keeper sleeps one server period: it wakes into a fresh one
# A real-time worker's tick threads, where it holds one on each core (VRX_WORKER_REALTIME_TICK_THREADS 0 or more
# than 1; by default one thread runs the ticks, on any core, and nothing beats), wake at each of its deadlines
# (10 ms apart), and each wake-up is a beat of that core's `Heartbeats` slot: a keeper that went on running this
# long while the thread on its core had no beat is being run by the server, which no real-time thread preempts.
RUN_MAX_NS = 12_000_000


class Heartbeats:
    """One counter a core, in a file that a worker and its keepers both map: the worker's tick thread held on a core
    counts its wake-ups there (`beat`), and the keeper of that core reads them (`read`). A few bytes in the page
    cache: a beat is one store, a read one load."""

    def __init__(self, path: Path, cores: int | None = None) -> None:
        """cores: create the file with that many counters (at 0); None: map an existing one."""
        self.path = path
        if cores is not None:
            path.write_bytes(bytes(8 * max(cores, 1)))
        with path.open("r+b") as f:
            self._map = mmap.mmap(f.fileno(), 0)
        self._slots = memoryview(self._map).cast("q")

    def __len__(self) -> int:
        return len(self._slots)

    def beat(self, core: int) -> None:
        self._slots[core] += 1

    def read(self, core: int) -> int:
        return int(self._slots[core])


@dataclass
class Starvation:
    """Tells a keeper that it has been starved, from its looks at the wall clock and at its own CPU time.

    Starved: the look came STARVED_GAP_NS or more after the one before (the keeper waited that long, runnable,
    while real-time threads had the core: the deadline server may be running it now), or over the trailing
    window (SHARE_WINDOW_NS, the server's period less its runtime; MIN_SPAN_NS at least) it ran under
    STARVED_SHARE of the time, or (with run_max_ns, beside a tick thread held on its core) it went on running
    run_max_ns while that thread, once it had beaten at all, had no heartbeat (a thread that never beats, its
    real-time refused or not started yet, leaves the keeper spinning). The server runs the fair threads at once
    only at the end of a period in which they got less than its runtime: a keeper that got that much in the
    window before a look has used it up, so the server has nothing to run it with; one that did not steps aside
    at its first look, a tenth of a millisecond into the server's run. The last rule bounds a run that the
    others miss to run_max_ns: one that began as the keeper woke from stepping aside, its history gone (traced
    here: the server ran a keeper 43-50 ms from the moment it woke, the other fair threads it ran preempting it
    now and then). `restart` begins anew (after a sleep: the time asleep is no starvation)."""

    gap_ns: int = STARVED_GAP_NS
    share: float = STARVED_SHARE
    window_ns: int = SHARE_WINDOW_NS
    mark_every_ns: int = MARK_EVERY_NS
    min_span_ns: int = MIN_SPAN_NS
    run_max_ns: int = 0  # 0: no such rule (no tick thread held on the keeper's core)
    _last_ns: int = field(default=0, init=False)
    _beats: int = field(default=0, init=False)  # the heartbeats of the core's tick thread at the last look
    _running_since: int = field(default=0, init=False)  # the look that saw the last of them
    # (wall ns, CPU ns) every mark_every_ns over the window: the window's start is the oldest one
    _marks: deque[tuple[int, int]] = field(default_factory=deque, init=False)

    def __post_init__(self) -> None:
        self.restart(0, 0)

    def restart(self, now_ns: int, cpu_ns: int, beats: int = 0) -> None:
        self._last_ns = self._running_since = now_ns
        self._beats = beats
        self._marks.clear()
        self._marks.append((now_ns, cpu_ns))

    def look(self, now_ns: int, cpu_ns: int, beats: int = 0) -> bool:
        """Whether the keeper, looking at its clocks (and the heartbeats of its core's tick thread) now, was
        starved; either way the next look counts from here."""
        gap, self._last_ns = now_ns - self._last_ns, now_ns
        if gap >= self.gap_ns:
            self.restart(now_ns, cpu_ns, beats)
            return True
        if beats != self._beats:
            self._beats, self._running_since = beats, now_ns
        elif self.run_max_ns and beats and now_ns - self._running_since >= self.run_max_ns:
            self.restart(now_ns, cpu_ns, beats)
            return True
        marks = self._marks
        if now_ns - marks[-1][0] >= self.mark_every_ns:
            marks.append((now_ns, cpu_ns))
            while len(marks) > 1 and now_ns - marks[1][0] >= self.window_ns:
                marks.popleft()
        start_ns, start_cpu = marks[0]
        span = now_ns - start_ns
        return span >= self.min_span_ns and cpu_ns - start_cpu < self.share * span


def kept_cores(allowed: Iterable[int], headroom: int) -> list[int]:
    """The cores to keep awake out of those allowed: all but `headroom` of them, the lowest numbered (the same on
    every worker of a machine, so that their keepers meet on the same locks). The cores left out go idle when
    nothing runs there, and the host does the machine's disk and network work in that time (see the module)."""
    if headroom < 0:
        raise ValueError(f"headroom must be 0 or more cores, not {headroom}")
    cores = sorted(set(allowed))
    return cores[: max(len(cores) - headroom, 0)]


def lock_path(core: int, folder: Path | None = None) -> Path:
    """The lock the keeper of `core` holds: one keeper a core on this machine (its temporary folder)."""
    return (folder or Path(tempfile.gettempdir())) / f"vrx-keepawake-cpu{core}.lock"


def cpu_quota(cgroups: Path = Path("/sys/fs/cgroup"), membership: Path = Path("/proc/self/cgroup")) -> float | None:
    """The cores a CPU quota of this process's cgroup allows (cgroup v2 cpu.max, v1 cpu.cfs_quota_us), None
    where there is none or it cannot be read. A keeper's spinning counts against a quota: with one, the cores
    are not kept awake (the ticks' own time would be throttled)."""

    def first(*candidates: Path) -> str | None:
        for path in candidates:
            with contextlib.suppress(OSError):
                return path.read_text().strip()
        return None

    try:
        lines = membership.read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        parts = line.split(":", 2)
        if len(parts) != 3:
            continue
        _, controllers, group = parts
        rel = group.lstrip("/")
        if controllers == "":  # v2: "0::/path"
            text = first(cgroups / rel / "cpu.max", cgroups / "cpu.max")
            if text is not None:
                quota, _, period = text.partition(" ")
                with contextlib.suppress(ValueError, ZeroDivisionError):
                    return None if quota == "max" else int(quota) / int(period or 100000)
                return None
        elif "cpu" in controllers.split(","):  # v1: "N:cpu,cpuacct:/path"
            base = cgroups / ("cpu" if (cgroups / "cpu").exists() else controllers)
            quota_text = first(base / rel / "cpu.cfs_quota_us", base / "cpu.cfs_quota_us")
            period_text = first(base / rel / "cpu.cfs_period_us", base / "cpu.cfs_period_us")
            if quota_text is not None and period_text is not None:
                with contextlib.suppress(ValueError, ZeroDivisionError):
                    return None if int(quota_text) < 0 else int(quota_text) / int(period_text)
                return None
    return None


def _die_with(parent: int) -> None:
    """This process gets SIGKILL when the thread that started it ends (Linux; elsewhere the parent check)."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent:  # the parent was gone before the prctl took effect
        raise SystemExit(0)


def lowest_priority() -> None:
    """The calling process runs nice 19 and SCHED_IDLE: only when nothing else of the machine wants its core."""
    os.nice(19 - os.nice(0))
    idle = getattr(os, "SCHED_IDLE", None)
    if idle is not None:
        os.sched_setscheduler(0, idle, os.sched_param(0))


def keep(
    core: int,
    parent: int,
    folder: Path | None = None,
    step_aside_s: float = STEP_ASIDE_S,
    heartbeats: Path | None = None,
) -> None:
    """Spin on `core` until `parent` is gone (never returns while it lives), sleeping step_aside_s whenever it
    finds it was starved (`Starvation`; heartbeats: the file whose counter for `core` the tick thread held there
    counts its wake-ups in, for the rule of RUN_MAX_NS)."""
    _die_with(parent)
    lowest_priority()
    os.sched_setaffinity(0, {core})
    with lock_path(core, folder).open("a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # another worker's keeper has this core: wait for it to go
        getppid, wall, cpu = os.getppid, time.monotonic_ns, time.thread_time_ns
        beats = Heartbeats(heartbeats) if heartbeats is not None else None
        if beats is not None and core >= len(beats):
            raise SystemExit(f"{heartbeats} has no counter for core {core}")

        def beat() -> int:
            return beats.read(core) if beats is not None else 0

        starvation = Starvation(run_max_ns=RUN_MAX_NS if beats is not None else 0)
        starvation.restart(wall(), cpu(), beat())
        while True:
            for _ in range(CHECK_EVERY):
                pass
            if getppid() != parent:
                return
            if starvation.look(wall(), cpu(), beat()) and step_aside_s > 0:
                time.sleep(step_aside_s)
                starvation.restart(wall(), cpu(), beat())


class KeepAwake:
    """One keeper process a core, for the worker process that makes this (stop() ends them; so does its death)."""

    def __init__(
        self,
        cores: Iterable[int],
        folder: Path | None = None,
        step_aside_s: float = STEP_ASIDE_S,
        heartbeats: bool = False,
    ) -> None:
        """heartbeats: the worker holds a tick thread on each of the cores and counts its wake-ups in
        `self.heartbeats` (`Heartbeats.beat`), and each keeper watches its core's (`Starvation`, RUN_MAX_NS)."""
        if step_aside_s < 0:
            raise ValueError(f"a keeper steps aside for 0 s or more, not {step_aside_s}")
        self.cores = sorted(set(cores))
        self.folder = folder
        self.step_aside_s = step_aside_s
        self.heartbeats: Heartbeats | None = None
        if heartbeats and self.cores:
            path = (folder or Path(tempfile.gettempdir())) / f"vrx-keepawake-beats-{os.getpid()}-{id(self):x}"
            self.heartbeats = Heartbeats(path, max(self.cores) + 1)
        self.procs: list[subprocess.Popen[bytes]] = []

    def start(self) -> None:
        if not self.cores:
            return
        here = str(os.getpid())
        for core in self.cores:
            cmd = [sys.executable, "-m", "vrx_sim.worker.keepawake", "--core", str(core), "--parent", here]
            if self.folder is not None:
                cmd += ["--folder", str(self.folder)]
            if self.step_aside_s != STEP_ASIDE_S:
                cmd += ["--step-aside-s", repr(self.step_aside_s)]
            if self.heartbeats is not None:
                cmd += ["--heartbeats", str(self.heartbeats.path)]
            self.procs.append(subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL))
        log.info("keeping cores awake between ticks", extra={"cores": self.cores})

    def stop(self) -> None:
        terminate_all(self.procs, 5.0)
        self.procs = []
        if self.heartbeats is not None:
            self.heartbeats.path.unlink(missing_ok=True)  # the mapping stays valid for the worker's threads

    def __enter__(self) -> KeepAwake:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m vrx_sim.worker.keepawake", description=__doc__.split("\n")[0])
    parser.add_argument("--core", type=int, required=True, help="the core to keep awake")
    parser.add_argument("--parent", type=int, default=None, help="end when this process is gone (default: parent)")
    parser.add_argument("--folder", type=Path, default=None, help="where the per-core locks are (default: tmp)")
    parser.add_argument(
        "--step-aside-s",
        type=float,
        default=STEP_ASIDE_S,
        help=f"how long to sleep once starved (default {STEP_ASIDE_S}; 0: never step aside)",
    )
    parser.add_argument(
        "--heartbeats",
        type=Path,
        default=None,
        help="the file the tick thread held on this core counts its wake-ups in (starved: none for "
        f"{RUN_MAX_NS / 1e6:.0f} ms while this keeper ran)",
    )
    args = parser.parse_args(argv)
    allowed = os.sched_getaffinity(0)
    if args.core not in allowed:
        parser.error(f"core {args.core} is not one this process may use: {sorted(allowed)}")
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    if not args.step_aside_s >= 0:
        parser.error(f"--step-aside-s must be 0 or more seconds, not {args.step_aside_s}")
    parent = args.parent if args.parent is not None else os.getppid()
    keep(args.core, parent, args.folder, args.step_aside_s, args.heartbeats)


if __name__ == "__main__":
    main()
