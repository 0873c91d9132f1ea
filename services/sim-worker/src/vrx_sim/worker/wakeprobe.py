"""The bare deadline: how late a thread with no work at all starts its 100 Hz ticks on this machine, right now.

`python -m vrx_sim.worker.wakeprobe --seconds S` runs one DeadlineScheduler whose ticks do nothing, under the
policy the workers' tick threads have (real-time where VRX_WORKER_REALTIME_PRIORITY says so, one priority above
theirs so that their ticks do not delay it; else the fair scheduler, as theirs), in a process of its own (no GIL
shared with anyone), and prints one JSON line: its ticks, the late ones (the workers' definition: started over
VRX_WORKER_LATE_TOLERANCE_MS after the deadline), their share and the worst lateness. The load benchmark runs it
beside the workers as the baseline of `late_ticks_pct`: what the machine itself (its kernel, its hypervisor,
everything else running) does to a deadline, whatever the tick's code. Measured here: no late tick with the cores
busy computing; with the load benchmark running, a real-time probe started 1.4-7 % of its ticks 1-5 ms late
while each episode file's 12 MB model was written in one call and fsynced (this kernel preempts no kernel code,
PREEMPT_NONE, and ticks at 250 Hz), 0.1-0.3 % since it is written in slices the kernel writes back as they go.
"""

from __future__ import annotations

import argparse
import json
import time

from vrx_sim.worker import cpu, schedstat
from vrx_sim.worker.scheduler import DeadlineScheduler
from vrx_sim.worker.settings import WorkerSettings

TICK_HZ = 100  # the workers' tick rate (PhysicsOptions.tick_hz)


def probe(seconds: float, priority: int = 0, tolerance_ms: float = 1.0) -> dict[str, object]:
    """Ticks with no work for `seconds` on the calling thread (real-time at `priority` if > 0 and granted)."""
    if not 0 <= priority <= 99:
        raise ValueError(f"a real-time priority is 1-99 (0: none), not {priority}")
    realtime = bool(priority) and cpu.realtime_thread(priority)
    if not realtime:  # the fair scheduler, as a worker's tick thread then has (started SCHED_BATCH: WakeProbe)
        cpu.deadline_thread()
    policy = cpu.policy_of_thread(0)
    scheduler = DeadlineScheduler(period_s=1.0 / TICK_HZ, tolerance_s=tolerance_ms / 1e3, usage=schedstat.reader())
    clock = time.perf_counter_ns
    stop_at = clock() + round(seconds * 1e9)
    scheduler.run(lambda _info: None, lambda: clock() >= stop_at)
    # Done ticking: what is left (the summary, the interpreter's exit: 70 ms measured) must not hold a core above
    # the workers' ticks, as it did at real-time priority.
    cpu.background_thread()
    st = scheduler.stats()
    return {
        "ticks": st.working_ticks,
        "late_ticks": st.late_ticks,
        "late_pct": round(st.late_pct, 3),
        "late_host_pct": round(st.late_host_pct, 3),
        "max_lateness_ms": round(st.max_lateness_ms, 3),
        "realtime": realtime,
        "policy": policy,  # the os.SCHED_* value it ticked under
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m vrx_sim.worker.wakeprobe", description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="how long to tick (default 10)")
    args = parser.parse_args(argv)
    if args.seconds <= 0:
        parser.error(f"--seconds must be positive, not {args.seconds}")
    ws = WorkerSettings(worker_id="wakeprobe")
    above = min(ws.realtime_priority + 1, 99) if ws.realtime_priority else 0  # the workers' ticks never delay it
    print(json.dumps(probe(args.seconds, above, ws.late_tolerance_ms)), flush=True)


if __name__ == "__main__":
    main()
