"""What the kernel counts of the calling thread: how long it waited runnable and how often it was switched in.

/proc/thread-self/schedstat holds three numbers (Linux, CONFIG_SCHED_INFO): the thread's time on a CPU, its time
runnable on a run queue while another thread had the core (ns) and how many times it was switched in. Read at a
tick's start and end, they tell where the wall time the thread did not run went (`DeadlineScheduler`):

- switched in again: it slept (the GIL, a lock, I/O) or was preempted by another thread of this machine, the
  latter for the time it waited on the run queue;
- never switched out, yet its CPU clock ran slower than the wall clock: its virtual CPU was not running at all.
  The hypervisor ran something else on that core (steal time; a kernel with PARAVIRT_TIME_ACCOUNTING keeps it
  out of the thread's CPU clock, and with IRQ_TIME_ACCOUNTING off, as here, nothing else is kept out). On this
  2-core virtual machine at 40 operators: ticks of 106 ms of which the tick thread ran 6 ms without a single
  switch, in the same 20 ms window as /proc/stat's steal counter of that core jumping by 100 ms.

A read costs ~2.3 us (one pread of a file descriptor each thread keeps open). Where the file does not exist (not
Linux, a kernel without it), `reader()` is None and nothing is attributed.
"""

from __future__ import annotations

import os
import threading
from typing import NamedTuple

PATH = "/proc/thread-self/schedstat"


class ThreadStat(NamedTuple):
    waited_ns: int  # time runnable but not running, since the thread started
    switches: int  # times it was switched in, since the thread started


def parse(text: bytes) -> ThreadStat:
    """The counters of one schedstat line ("<on-CPU ns> <run-queue ns> <switches>")."""
    fields = text.split()
    if len(fields) < 3:
        raise ValueError(f"a schedstat line has three numbers, not {text!r}")
    return ThreadStat(int(fields[1]), int(fields[2]))


class ThreadSchedstat:
    """Callable: the calling thread's counters. Each thread opens the file once and keeps it (the file is that of
    the thread that opens it); the descriptors go with the process."""

    def __init__(self, path: str = PATH) -> None:
        self.path = path
        self._local = threading.local()

    def __call__(self) -> ThreadStat:
        fd = getattr(self._local, "fd", None)
        if fd is None:
            fd = self._local.fd = os.open(self.path, os.O_RDONLY | os.O_CLOEXEC)
        return parse(os.pread(fd, 128, 0))


def reader(path: str = PATH) -> ThreadSchedstat | None:
    """A reader of the calling threads' counters, None where the kernel has none to read."""
    stat = ThreadSchedstat(path)
    try:
        stat()
    except (OSError, ValueError):
        return None
    return stat
