"""The kernel's record of who ran on each core during a load run: which threads waited for a core, and behind whom.

The load benchmark's figures say how late states were; the kernel's scheduler says why. `SchedTrace` records its
switches and wake-ups (tracefs, in an instance of its own: Linux, root) while the headsets play, and `summarize`
reads that record back:

- `ticks_overlap_pct`: the share of the traced time in which the tick threads of two or more workers ran at once.
  On a host with as many cores as workers nothing else runs then: neither Zenoh's I/O nor the headsets.
- `zenoh_wait_ms_p99`: the workers' Zenoh threads (tx-N, rx-N, ...), the p99 of their waits for a core, from
  their wake-up (or preemption) to their switch in.
- `zenoh_waits_behind_ticks_pct`: of the time those threads waited longer than LONG_WAIT_MS, the share in which
  every core ran a tick thread.

Threads are told apart by their process (a worker: its VRX_WORKER_WORKER_ID; the benchmark's own process: the
headsets) and their name: the workers name their tick threads `vrx-tick...` (cpu.name_thread). On this 2-core
machine at 40 operators over Zenoh, a good hour and a slow one (session tick 205 against 275 us): the ticks
overlapped 1.7 against 23 % of the time, and 68 % of the workers' Zenoh threads' waiting over 2 ms fell where
both cores ran ticks (docs/architecture.md).

The record takes BUFFER_MB of the kernel's memory, shared out among the cores; once full, the oldest events go
(`traced_s` says what it covered): on 2 cores at 40 operators a 30-s run recorded about a million events.
"""

from __future__ import annotations

import bisect
import contextlib
import json
import math
import os
import re
import shutil
import subprocess
import sys
from collections import defaultdict
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vrx_sim.quantiles import percentile

TRACEFS = Path("/sys/kernel/tracing")
EVENTS = ("sched/sched_switch", "sched/sched_waking")
BUFFER_MB = 256  # minutes of a 2-core machine at 40 operators (~33k events a second)
LONG_WAIT_MS = 2.0
TICK_THREAD_PREFIX = "vrx-tick"
ZENOH_THREAD = re.compile(r"^(tx|rx|net|acc|app)-\d+$")  # the runtimes of zenoh-python
THREADS_LISTED = 40


def _fields(text: str, keys: Iterable[str]) -> dict[str, str]:
    """The values of `keys` in an event's `key=value` text (a value ends at a space; names, which may hold
    spaces, are not asked for)."""
    out = {}
    for key in keys:
        at = text.find(f" {key}=")
        if at < 0:
            raise ValueError(f"no {key} in {text!r}")
        start = at + len(key) + 2
        end = text.find(" ", start)
        out[key] = text[start:] if end < 0 else text[start:end]
    return out


class TraceUnavailable(RuntimeError):
    """The kernel's tracer cannot be used here (not Linux, not root, no tracefs)."""


@dataclass(frozen=True)
class Thread:
    """A thread as the summary names it: its process's label and its own name."""

    process: str
    name: str

    @property
    def label(self) -> str:
        return f"{self.process}/{self.name}"

    @property
    def ticks(self) -> bool:
        return self.name.startswith(TICK_THREAD_PREFIX)

    @property
    def zenoh(self) -> bool:
        return self.process.startswith("worker:") and ZENOH_THREAD.match(self.name) is not None


def process_label(pid: int, headsets_pid: int | None = None, proc: Path = Path("/proc")) -> str:
    """`worker:<id>` for a sim-worker (its VRX_WORKER_WORKER_ID), `headsets` for the benchmark's process, `session`
    for the session service, else the process's name."""
    if pid == headsets_pid:
        return "headsets"
    try:
        cmdline = (proc / str(pid) / "cmdline").read_bytes().split(b"\0")
    except OSError:
        cmdline = []
    if b"vrx_sim.worker" in cmdline:
        try:
            env = (proc / str(pid) / "environ").read_bytes().split(b"\0")
        except OSError:
            env = []
        ids = [v.split(b"=", 1)[1].decode() for v in env if v.startswith(b"VRX_WORKER_WORKER_ID=")]
        return f"worker:{ids[0] if ids else pid}"
    if any(b"vrx_session" in part for part in cmdline):
        return "session"
    if b"-m" in cmdline[:-1]:  # python -m package.module: the module's last name (keepawake, wakeprobe)
        return cmdline[cmdline.index(b"-m") + 1].decode(errors="replace").rsplit(".", 1)[-1]
    try:
        return (proc / str(pid) / "comm").read_text().strip()
    except OSError:
        return f"pid {pid}"


def threads_now(headsets_pid: int | None = None, proc: Path = Path("/proc")) -> dict[int, Thread]:
    """Every thread of the machine now, by id."""
    out: dict[int, Thread] = {}
    for pdir in proc.iterdir():
        if not pdir.name.isdigit():
            continue
        label: str | None = None
        try:
            tasks = list((pdir / "task").iterdir())
        except OSError:
            continue
        for tdir in tasks:
            try:
                name = (tdir / "comm").read_text().strip()
            except OSError:
                continue
            if label is None:
                label = process_label(int(pdir.name), headsets_pid, proc)
            out[int(tdir.name)] = Thread(label, name)
    return out


def _overlap(intervals: list[tuple[float, float]], starts: list[float], a: float, b: float) -> float:
    """How much of [a, b] the sorted, disjoint intervals cover."""
    i = max(0, bisect.bisect_right(starts, a) - 1)
    covered = 0.0
    while i < len(intervals) and intervals[i][0] < b:
        covered += max(0.0, min(intervals[i][1], b) - max(intervals[i][0], a))
        i += 1
    return covered


@dataclass
class _Reader:
    """The state of one pass over the record, in time order."""

    threads: Mapping[int, Thread]
    cores: int
    running: dict[int, int] = field(default_factory=dict)  # core -> thread id
    since: dict[int, float] = field(default_factory=dict)  # core -> when it switched in
    waiting: dict[int, float] = field(default_factory=dict)  # thread id -> since when runnable
    cpu_s: defaultdict[int, float] = field(default_factory=lambda: defaultdict(float))
    waits: defaultdict[int, list[float]] = field(default_factory=lambda: defaultdict(list))
    long_waits: list[tuple[float, float]] = field(default_factory=list)  # (start, end) of the Zenoh threads'
    ticking: int = 0  # tick threads on a core now
    overlap_since: float | None = None
    all_since: float | None = None
    overlap_s: float = 0.0
    all_ticks: list[tuple[float, float]] = field(default_factory=list)  # every core ran a tick thread
    first: float | None = None
    last: float = 0.0
    events: int = 0

    def _is_tick(self, tid: int) -> bool:
        thread = self.threads.get(tid)
        return thread is not None and thread.ticks

    def _ticking_changed(self, ts: float, before: int) -> None:
        now = self.ticking
        if before < 2 <= now:
            self.overlap_since = ts
        elif now < 2 <= before and self.overlap_since is not None:
            self.overlap_s += ts - self.overlap_since
            self.overlap_since = None
        if before < self.cores <= now:
            self.all_since = ts
        elif now < self.cores <= before and self.all_since is not None:
            self.all_ticks.append((self.all_since, ts))
            self.all_since = None

    def switch(self, ts: float, core: int, f: Mapping[str, str]) -> None:
        prev, nxt, state = int(f["prev_pid"]), int(f["next_pid"]), f["prev_state"]
        before = self.ticking
        if core in self.running:
            was = self.running[core]
            self.cpu_s[was] += ts - self.since[core]
            if self._is_tick(was):
                self.ticking -= 1
        if prev and state.startswith("R"):  # preempted: waits from now
            self.waiting.setdefault(prev, ts)
        else:
            self.waiting.pop(prev, None)  # asleep: a wake-up seen while it was still on its way out is stale
        self.running[core], self.since[core] = nxt, ts
        if self._is_tick(nxt):
            self.ticking += 1
        self._ticking_changed(ts, before)
        if nxt and (start := self.waiting.pop(nxt, None)) is not None:
            self.waits[nxt].append(ts - start)
            thread = self.threads.get(nxt)
            if thread is not None and thread.zenoh and (ts - start) * 1e3 >= LONG_WAIT_MS:
                self.long_waits.append((start, ts))

    def waking(self, ts: float, f: Mapping[str, str]) -> None:
        pid = int(f["pid"])
        if pid not in self.running.values():
            self.waiting.setdefault(pid, ts)

    def feed(self, line: str) -> None:
        head, sep, rest = line.partition(": sched_")
        if not sep:
            return
        tokens = head.split()  # ... [core] flags timestamp (a task's name may hold spaces: read from the end)
        try:
            ts, core = float(tokens[-1]), int(tokens[-3].strip("[]"))
        except (IndexError, ValueError):
            return
        if self.first is None:
            self.first = ts
        self.last = ts
        self.events += 1
        if rest.startswith("switch: "):
            self.switch(ts, core, _fields(rest, ("prev_pid", "prev_state", "next_pid")))
        elif rest.startswith("waking: "):
            self.waking(ts, _fields(rest, ("pid",)))

    def summary(self) -> dict[str, Any]:
        span = self.last - (self.first if self.first is not None else self.last)
        if self.overlap_since is not None:
            self.overlap_s += self.last - self.overlap_since
        if self.all_since is not None:
            self.all_ticks.append((self.all_since, self.last))
        starts = [a for a, _ in self.all_ticks]
        long_s = sum(b - a for a, b in self.long_waits)
        behind = sum(_overlap(self.all_ticks, starts, a, b) for a, b in self.long_waits)
        zenoh = [w for tid, ws in self.waits.items() if (t := self.threads.get(tid)) and t.zenoh for w in ws]
        rows = []
        for tid, spent in sorted(self.cpu_s.items(), key=lambda kv: -kv[1])[:THREADS_LISTED]:
            thread = self.threads.get(tid, Thread("?", "idle" if tid == 0 else f"tid {tid}"))
            ws = [w * 1e3 for w in self.waits.get(tid, [])]
            rows.append(
                {
                    "thread": thread.label,
                    "tid": tid,
                    "cpu_cores": round(spent / span, 4) if span else math.nan,
                    "waits": len(ws),
                    "wait_ms_p50": round(percentile(ws, 50), 3),
                    "wait_ms_p99": round(percentile(ws, 99), 3),
                    "wait_ms_max": round(max(ws), 3) if ws else math.nan,
                }
            )
        return {
            "traced_s": round(span, 3),
            "events": self.events,
            "cores": self.cores,
            "ticks_overlap_pct": round(100.0 * self.overlap_s / span, 3) if span else math.nan,
            "zenoh_wait_ms_p99": round(percentile([w * 1e3 for w in zenoh], 99), 3),
            "zenoh_long_waits": len(self.long_waits),
            "zenoh_waits_behind_ticks_pct": round(100.0 * behind / long_s, 1) if long_s else math.nan,
            "threads": rows,
        }


def summarize(lines: Iterable[str], threads: Mapping[int, Thread], cores: int | None = None) -> dict[str, Any]:
    """What a record says (see the module docstring), from its text (tracefs's `trace`, in time order) and the
    threads it names; cores: the machine's (None: from the record's header, `#P:N`)."""
    reader: _Reader | None = None
    for line in lines:
        if line.startswith("#"):
            if cores is None and (m := re.search(r"#P:(\d+)", line)):
                cores = int(m.group(1))
            continue
        if reader is None:
            reader = _Reader(threads, cores or os.cpu_count() or 1)
        reader.feed(line)
    return (reader or _Reader(threads, cores or os.cpu_count() or 1)).summary()


def unavailable(tracefs: Path = TRACEFS) -> str | None:
    """Why the tracer cannot be used here (None: it can). Mounts tracefs where it is not mounted yet, as perf does."""
    if not sys.platform.startswith("linux"):
        return "the kernel's scheduler trace needs Linux"
    if os.geteuid() != 0:
        return "the kernel's scheduler trace needs root (tracefs)"
    if not (tracefs / "instances").is_dir():
        mount = shutil.which("mount")
        if mount is not None:
            subprocess.run([mount, "-t", "tracefs", "nodev", str(tracefs)], capture_output=True, check=False)
    if not (tracefs / "instances").is_dir():
        return f"no tracefs at {tracefs}: mount it (mount -t tracefs nodev {tracefs})"
    return None


def check(tracefs: Path = TRACEFS) -> None:
    """TraceUnavailable, saying why, where the tracer cannot be used here (`unavailable`)."""
    if reason := unavailable(tracefs):
        raise TraceUnavailable(reason)


class SchedTrace:
    """Records the scheduler's switches and wake-ups on every core from start() to the first stop(), into `out`
    (text), in a tracefs instance of its own (other tracing on the machine goes on untouched); `summary()` then
    reads it back, naming the threads that were there at stop(), and writes what it says next to it (.json)."""

    def __init__(self, out: Path, headsets_pid: int | None = None, tracefs: Path = TRACEFS) -> None:
        check(tracefs)
        self.out = out
        self.headsets_pid = headsets_pid if headsets_pid is not None else os.getpid()
        self.instance = tracefs / "instances" / f"vrx-sched-{os.getpid()}"
        self.threads: dict[int, Thread] = {}
        self._on = False
        self._stopped = False

    @property
    def stopped(self) -> bool:
        """Recorded and stopped: the trace is in `out`."""
        return self._stopped

    def _write(self, name: str, value: str) -> None:
        (self.instance / name).write_text(value)

    def start(self) -> None:
        """Starts recording; TraceUnavailable, with nothing left behind, where the kernel refuses (no memory for
        the buffer, a kernel without the scheduler's events)."""
        cores = os.cpu_count() or 1
        try:
            if self.instance.exists():
                self.instance.rmdir()
            self.instance.mkdir()
            self._write("buffer_size_kb", str(max(4096, BUFFER_MB * 1024 // cores)))
            for event in EVENTS:
                self._write(f"events/{event}/enable", "1")
        except OSError as exc:
            with contextlib.suppress(OSError):
                self.close()
            raise TraceUnavailable(f"the kernel's tracer refused the trace in {self.instance}: {exc}") from exc
        self.threads = threads_now(self.headsets_pid)  # the threads that may end before stop()
        self._write("tracing_on", "1")
        self._on = True

    def stop(self) -> None:
        if not self._on or self._stopped:
            return
        self._stopped = True
        self._write("tracing_on", "0")
        self.threads.update(threads_now(self.headsets_pid))
        with (self.instance / "trace").open("rb") as src, self.out.open("wb") as dst:
            shutil.copyfileobj(src, dst, 1 << 20)
        self.close()

    def close(self) -> None:
        """Removes the instance (its buffer goes with it)."""
        if self.instance.exists():
            with contextlib.suppress(OSError):
                self._write("tracing_on", "0")
            self.instance.rmdir()  # tracefs removes an instance's files with it
        self._on = False

    def summary(self) -> dict[str, Any]:
        if not self._stopped:
            raise RuntimeError("the trace is read after stop()")
        with self.out.open(encoding="utf-8", errors="replace") as lines:
            said = summarize(lines, self.threads)
        self.out.with_suffix(".json").write_text(json.dumps(said, indent=1) + "\n")
        return said


def headline(summary: Mapping[str, Any] | None) -> dict[str, float | None]:
    """The figures of a summary that the benchmark's line carries (None each: no trace)."""
    keys = ("ticks_overlap_pct", "zenoh_wait_ms_p99", "zenoh_waits_behind_ticks_pct")
    if summary is None:
        return dict.fromkeys(keys)
    return {k: (None if (v := summary.get(k)) is None or not math.isfinite(v) else float(v)) for k in keys}
