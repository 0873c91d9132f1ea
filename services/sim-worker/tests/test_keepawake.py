"""The keepers that hold a real-time worker's cores awake between ticks (vrx_sim.worker.keepawake): real
processes, their policy, nice value, core and CPU time read back from Linux."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from vrx_sim.worker.keepawake import (
    MARK_EVERY_NS,
    MIN_SPAN_NS,
    RUN_MAX_NS,
    SHARE_WINDOW_NS,
    STARVED_GAP_NS,
    STARVED_SHARE,
    Heartbeats,
    KeepAwake,
    Starvation,
    cpu_quota,
    kept_cores,
    lock_path,
)

pytestmark = pytest.mark.skipif(
    not hasattr(os, "SCHED_IDLE") or not Path("/proc/self/stat").exists(), reason="Linux scheduling and /proc"
)
CORE = min(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 0


def cpu_s(pid: int) -> float:
    """The CPU time a process has run (user + system), from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


def wait_for(what: str, cond: Callable[[], bool], timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def spins(pid: int, seconds: float = 1.0) -> float:
    """The share of a core the process ran over `seconds`."""
    before = cpu_s(pid)
    time.sleep(seconds)
    return (cpu_s(pid) - before) / seconds


def test_a_keeper_spins_on_its_core_below_everything_else_and_ends_with_its_parent(tmp_path: Path) -> None:
    parent = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from pathlib import Path; from vrx_sim.worker.keepawake import KeepAwake\n"
            f"k = KeepAwake([{CORE}], Path({str(tmp_path)!r})); k.start()\n"
            "print(k.procs[0].pid, flush=True); time.sleep(600)",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert parent.stdout is not None
        keeper = int(parent.stdout.readline())
        wait_for("the keeper to take the lowest priority", lambda: os.sched_getscheduler(keeper) == os.SCHED_IDLE)
        assert os.getpriority(os.PRIO_PROCESS, keeper) == 19  # its time shows as "nice" in /proc/stat
        assert os.sched_getaffinity(keeper) == {CORE}
        assert spins(keeper) > 0.2  # it runs whenever nothing else wants the core
        assert lock_path(CORE, tmp_path).exists()
        parent.kill()  # no chance to stop it: the keeper goes with it all the same
        parent.wait()
        wait_for("the keeper to end with its parent", lambda: not alive(keeper), 10)
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()


def test_one_keeper_spins_per_core_and_a_second_takes_over_when_the_first_is_gone(tmp_path: Path) -> None:
    first, second = KeepAwake([CORE], tmp_path), KeepAwake([CORE], tmp_path)
    try:
        first.start()
        (a,) = first.procs
        wait_for("the first keeper to spin", lambda: a.poll() is None and spins(a.pid, 0.3) > 0.2)
        second.start()
        (b,) = second.procs
        wait_for("the second keeper to reach its lock", lambda: os.sched_getscheduler(b.pid) == os.SCHED_IDLE)
        time.sleep(0.5)  # its start-up over
        assert spins(b.pid) < 0.05  # it waits on the core's lock: the machine spins once a core
        first.stop()
        assert a.returncode == -signal.SIGTERM or a.returncode == 0
        wait_for("the second keeper to spin", lambda: spins(b.pid, 0.3) > 0.2)
    finally:
        first.stop()
        second.stop()
    assert b.poll() is not None and not alive(b.pid)


def test_a_starved_keeper_steps_aside_and_comes_back(tmp_path: Path) -> None:
    """Held off its core longer than STARVED_GAP_NS (here: stopped, as a core full of real-time work holds it),
    the keeper sleeps instead of spinning on when it gets the core back, then spins again."""
    with KeepAwake([CORE], tmp_path, step_aside_s=1.5) as keepers:
        (keeper,) = keepers.procs
        wait_for("the keeper to spin", lambda: spins(keeper.pid, 0.3) > 0.2)
        os.kill(keeper.pid, signal.SIGSTOP)
        time.sleep(2 * STARVED_GAP_NS / 1e9)
        os.kill(keeper.pid, signal.SIGCONT)
        time.sleep(0.1)
        assert spins(keeper.pid, 1.0) < 0.05  # asleep: a deadline server finds nothing of it to run
        wait_for("the keeper to spin again", lambda: spins(keeper.pid, 0.3) > 0.2, 10)
    with KeepAwake([CORE], tmp_path, step_aside_s=0.0) as keepers:  # 0: it never steps aside
        (keeper,) = keepers.procs
        wait_for("the keeper to spin", lambda: spins(keeper.pid, 0.3) > 0.2)
        os.kill(keeper.pid, signal.SIGSTOP)
        time.sleep(2 * STARVED_GAP_NS / 1e9)
        os.kill(keeper.pid, signal.SIGCONT)
        assert spins(keeper.pid, 0.5) > 0.2
    with pytest.raises(ValueError, match="a keeper steps aside for 0 s or more, not -1"):
        KeepAwake([CORE], tmp_path, step_aside_s=-1)


def test_starvation_is_a_long_wait_for_the_core_or_a_small_share_of_it() -> None:
    ms = 1_000_000

    def looks(s: Starvation, t: int, cpu: int, share: float, count: int) -> tuple[list[bool], int, int]:
        """`count` looks a millisecond apart, the keeper running `share` of each; the answers, the clocks after."""
        out = []
        for _ in range(count):
            t, cpu = t + ms, cpu + round(share * ms)
            out.append(s.look(t, cpu))
        return out, t, cpu

    s = Starvation()
    s.restart(0, 0)
    # Half its core (real-time work has the other half), then 7 %: never starved.
    answers, t, cpu = looks(s, 0, 0, 0.5, 3000)
    assert not any(answers)
    answers, t, cpu = looks(s, t, cpu, 0.07, 3000)
    assert not any(answers)
    assert not s.look(t + STARVED_GAP_NS - 1, cpu)  # held off just under the gap
    t += STARVED_GAP_NS - 1
    assert s.look(t + STARVED_GAP_NS, cpu + 10_000)  # held off the gap: starved at once
    t += STARVED_GAP_NS
    # 5 % of its core: starved once the window spans MIN_SPAN_NS, not before.
    s.restart(t, cpu)
    answers, t, cpu = looks(s, t, cpu, 0.05, MIN_SPAN_NS // ms)
    assert answers[-1] and not any(answers[:-1])
    # The window slides: 20 % of the core for 500 ms, then 1 %. Of the trailing 950 ms the keeper ran 190 ms less
    # 0.19 ms per ms since the change: under STARVED_SHARE (60 ms) 684 ms after it, within a mark's step.
    s.restart(t, cpu)
    _, t, cpu = looks(s, t, cpu, 0.2, 500)
    answers, t, cpu = looks(s, t, cpu, 0.01, 800)
    first = answers.index(True)
    assert 684 - MARK_EVERY_NS // ms <= first + 1 <= 684 + MARK_EVERY_NS // ms
    # One that got the server's runtime in the window has used it up: the server does not run it, nor does the
    # rule take the whole core for starvation.
    s.restart(0, 0)
    answers, t, cpu = looks(s, 0, 0, 0.07, SHARE_WINDOW_NS // ms)
    answers2, t, cpu = looks(s, t, cpu, 1.0, 100)
    assert not any(answers) and not any(answers2)
    assert 0.05 < STARVED_SHARE < 0.07


def test_a_keeper_whose_tick_thread_stops_beating_steps_aside(tmp_path: Path) -> None:
    """With heartbeats, a keeper that goes on running while the tick thread held on its core does not wake (the
    kernel's deadline server is running the keeper, which no real-time thread preempts) steps aside; one whose
    thread beats every 5 ms spins on."""
    with KeepAwake([CORE], tmp_path, heartbeats=True) as keepers:
        (keeper,) = keepers.procs
        beats = keepers.heartbeats
        assert beats is not None and len(beats) == CORE + 1 and beats.read(CORE) == 0
        stop = threading.Event()

        def tick_thread() -> None:  # wakes every 5 ms, as a worker's tick threads do at their deadlines
            while not stop.wait(0.005):
                beats.beat(CORE)

        ticker = threading.Thread(target=tick_thread, daemon=True)
        ticker.start()
        try:
            wait_for("the keeper to spin", lambda: spins(keeper.pid, 0.3) > 0.2)
            assert spins(keeper.pid, 1.0) > 0.2
            assert Heartbeats(beats.path).read(CORE) == beats.read(CORE) > 100  # what the keeper maps
        finally:
            stop.set()
            ticker.join()
        wait_for("the keeper to step aside", lambda: spins(keeper.pid, 0.5) < 0.1, 10)
        path = beats.path
    assert not path.exists()  # stop() removed it


def test_a_keeper_beside_a_tick_thread_steps_aside_once_it_ran_without_a_heartbeat_too_long() -> None:
    ms = 1_000_000
    s = Starvation(run_max_ns=RUN_MAX_NS)
    s.restart(0, 0, 0)
    t = cpu = beats = 0
    for k in range(1, 10_000):  # looks 0.1 ms apart for a second, the core's tick thread waking every 10 ms
        t, cpu = t + ms // 10, cpu + ms // 20
        beats += k % 100 == 0
        assert not s.look(t, cpu, beats)
    answers = []  # then no heartbeat
    for _ in range(2 * RUN_MAX_NS // (ms // 10)):
        t, cpu = t + ms // 10, cpu + ms // 10
        answers.append(s.look(t, cpu, beats))
    first = answers.index(True)
    assert RUN_MAX_NS - 10 * ms <= (first + 1) * (ms // 10) <= RUN_MAX_NS  # run_max_ns after the last beat
    plain = Starvation()  # the rule is off unless asked for: the whole core, no beats, is no starvation
    assert not any(plain.look(k * ms, k * ms) for k in range(1, 100))
    # Asked for, it arms with the first beat: beside a tick thread that never beats (real-time refused, or not
    # started yet) the keeper spins on.
    unbeaten = Starvation(run_max_ns=RUN_MAX_NS)
    assert not any(unbeaten.look(k * ms // 10, k * ms // 10, 0) for k in range(1, 10 * 100))


def test_no_cores_no_keepers_and_a_core_out_of_reach_is_refused() -> None:
    none = KeepAwake([])
    none.start()
    assert none.procs == []
    beyond = max(os.sched_getaffinity(0)) + 1
    run = subprocess.run(
        [sys.executable, "-m", "vrx_sim.worker.keepawake", "--core", str(beyond)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 2 and f"core {beyond} is not one this process may use" in run.stderr


def test_the_kept_cores_leave_the_headroom_out_the_same_on_every_worker() -> None:
    assert kept_cores({3, 1, 0, 2}, 1) == [0, 1, 2]  # the lowest: two workers' keepers meet on the same locks
    assert kept_cores([1, 0], 0) == [0, 1] and kept_cores([1, 0], 1) == [0]
    assert kept_cores([0], 1) == [] and kept_cores([0, 1], 5) == []
    with pytest.raises(ValueError, match="headroom must be 0 or more cores, not -1"):
        kept_cores([0, 1], -1)


def test_a_cgroup_cpu_quota_is_read_from_cgroup_v2_and_v1(tmp_path: Path) -> None:
    def files(membership: str, texts: dict[str, str]) -> tuple[Path, Path]:
        root = tmp_path / str(len(list(tmp_path.iterdir())))
        for rel, text in texts.items():
            (root / rel).parent.mkdir(parents=True, exist_ok=True)
            (root / rel).write_text(text)
        (root / "self_cgroup").write_text(membership)
        return root, root / "self_cgroup"

    assert cpu_quota(*files("0::/svc\n", {"svc/cpu.max": "150000 100000\n"})) == 1.5  # cpus: 1.5
    assert cpu_quota(*files("0::/svc\n", {"svc/cpu.max": "max 100000\n"})) is None
    assert cpu_quota(*files("0::/\n", {"cpu.max": "200000 100000\n"})) == 2.0  # a container's own namespace
    v1 = "4:memory:/x\n1:cpu,cpuacct:/docker/abc\n"
    limited = {"cpu/docker/abc/cpu.cfs_quota_us": "50000", "cpu/docker/abc/cpu.cfs_period_us": "100000"}
    assert cpu_quota(*files(v1, limited)) == 0.5
    assert cpu_quota(*files(v1, {"cpu/cpu.cfs_quota_us": "-1", "cpu/cpu.cfs_period_us": "100000"})) is None
    assert cpu_quota(tmp_path / "none", tmp_path / "no_membership") is None
    assert cpu_quota(*files("garbage\n0::/svc\n", {"svc/cpu.max": "lots 0\n"})) is None  # unreadable: none
