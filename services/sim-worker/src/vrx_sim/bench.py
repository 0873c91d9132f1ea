"""Benchmark of the simulation core: the full session tick against the bare MuJoCo step of the same scene.

Both are measured in the same run, on the same states: N sessions tick together (as a worker process runs
them, phase by phase: their IK steps solved as one stack, their physics, their task logic, their recording)
for a window of ticks, with scripted operators feeding inputs (their own cost is not counted: people are not
simulated in production); after each round of ticks, N bare MjData that started from the sessions' states step
once with the very controls the sessions applied, so contacts and solver work match tick for tick, and a
machine whose speed drifts during the run (shared machines do, by 2x) drifts both sides of the ratio alike.

By default the window is the sessions' whole episodes (from the end of the warm-up to the last episode's end):
the cost of a tick changes with the phase (the bare step of the reach is a third of the transport's, with the
cube in the gripper), and a worker hosts sessions in every phase. The worst second of the run (ratio of the
window of tick_hz ticks with the highest one, the reach as a rule) is reported beside the mean.

Back to back, each round finds MuJoCo's code, the kernels and the sessions' data in the caches the round before
left. A worker's core sleeps out the rest of every period instead, and a tick then costs up to twice as much
(docs/architecture.md). Paced (`paced=True`), each session round starts on a grid of the tick period and each
bare round half a period after it, so both sides wake from a sleep as a worker's tick does; the ratio then
compares like with like, and `sessions_per_core` is what a core that sleeps between ticks sustains for the
simulation alone (a worker adds its inputs, rendering and publishing, ~35 us a session, and shares its cores).
`paced_rounds_pct` says how many rounds began on their deadline (the others found the one before still
running: too many sessions for half a period, and those ran back to back)."""

from __future__ import annotations

import copy
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import mujoco
import numpy as np

from vrx_sim.collect import scripted_operator
from vrx_sim.scene import PhysicsOptions
from vrx_sim.session import SimSession, TickTimings, tick_many
from vrx_sim.world import shared_world


@dataclass(frozen=True)
class SimBenchResult:
    task: str
    mode: str
    sessions: int
    ticks_per_session: int | None  # None: whole episodes
    raw_tick_us: float  # bare mj_step x substeps, same scene, same controls
    session_tick_us: float  # input gate + mapping + IK + physics + task + recording
    ratio: float
    sessions_per_core: float  # 100 Hz sessions one core sustains at the measured session tick cost
    control_us: float
    physics_us: float
    task_us: float
    record_us: float
    worst_second_ratio: float  # the ratio of the second of ticks (tick_hz rounds) where it was highest
    episodes_ended: int  # sessions whose episode ended within the window (all of them for whole episodes)
    lockstep: bool = True  # the bare steps ended in the sessions' states (the baseline did the same physics)
    substeps: int = PhysicsOptions.substeps  # physics steps a tick, on both sides
    paced: bool = False  # rounds on the tick period's grid, sleeping between them as a worker does
    paced_rounds_pct: float | None = None  # paced: the rounds (either side) that began on their deadline

    def to_json(self) -> dict[str, object]:
        return {k: round(v, 2) if isinstance(v, float) else v for k, v in asdict(self).items()}


def run_sim_bench(
    task: str = "stack",
    mode: str = "controller",
    sessions: int = 30,
    ticks: int | None = None,
    warmup: int = 50,
    seed: int = 0,
    robot: str = "panda",
    physics: PhysicsOptions | None = None,
    paced: bool = False,
) -> SimBenchResult:
    world = shared_world(robot, task, physics)
    model, substeps = world.model, world.physics.substeps
    tmp = tempfile.TemporaryDirectory(prefix="vrx-bench-")
    runs = []
    for i in range(sessions):
        s = SimSession(world, mode=mode, operator_id="bench", out_dir=Path(tmp.name) / str(i))
        s.start_episode(seed + i)
        op = scripted_operator(s, seed + i)
        runs.append((s, op))
    dt = 1.0 / world.physics.tick_hz
    pacer = _Pacer(round(dt * 1e9)) if paced else None

    # Bare MuJoCo in lockstep: one MjData per session, from the session's state when measuring starts, stepped
    # with the controls the session applied, right after each round of session ticks. Contacts and solver work
    # then match tick for tick, and a machine that slows down mid-run slows both sides alike.
    # The copies are whole (mj_copyData): the bodies asleep in a session are asleep in its copy too, which
    # mj_setState's integration state does not carry.
    datas: list[mujoco.MjData] = []

    windows: list[list[int]] = []  # per second of rounds: session ns, bare ns

    def rounds(count: int, measure: bool) -> tuple[int, int, int]:
        spent = raw = n_ticks = 0
        if measure:
            datas[:] = [copy.copy(s.data) for s, _ in runs]
        for r in range(count):
            ticking = [(k, s) for k, (s, _) in enumerate(runs) if s.active]
            if not ticking:
                break
            # Inputs as a worker gets them: messages parsed from the bytes a headset sent (not timed: the
            # headset serialised them, the worker's receive loop parsed them).
            acts = [(s, runs[k][1].act(s.tick_count * dt)) for k, s in ticking]
            inputs = [(s, msg, msg.SerializeToString()) for s, msg in acts if msg is not None]
            if pacer is not None:
                pacer.wait(0)
            t0 = time.perf_counter_ns()
            for s, msg, wire in inputs:
                s.offer_input(msg, wire)
            tick_many([s for _, s in ticking])
            round_ns = time.perf_counter_ns() - t0
            spent += round_ns
            if not measure:
                continue
            if r % world.physics.tick_hz == 0:
                windows.append([0, 0])
            windows[-1][0] += round_ns
            n_ticks += len(ticking)
            ctrls = [(datas[k], s.data.ctrl.copy()) for k, s in ticking]
            if pacer is not None:
                pacer.wait(1)
            t0 = time.perf_counter_ns()
            for d, ctrl in ctrls:
                d.ctrl[:] = ctrl
                mujoco.mj_step(model, d, substeps)
            bare_ns = time.perf_counter_ns() - t0
            raw += bare_ns
            windows[-1][1] += bare_ns
        return spent, raw, n_ticks

    rounds(warmup, measure=False)
    if pacer is not None:
        pacer.kept = pacer.waits = 0  # the measured rounds only
    for s, _ in runs:
        s.timings = TickTimings()
    running = sum(s.active for s, _ in runs)
    # Whole episodes unless told otherwise: every episode ends by its task's time limit.
    whole = int(max(s.task.time_limit_s for s, _ in runs) * world.physics.tick_hz) + 1
    spent, raw, n_ticks = rounds(ticks if ticks is not None else whole, measure=True)
    ended = running - sum(s.active for s, _ in runs)
    # The bare steps did the sessions' very physics: they end in the same states (a session that ended stopped
    # both, after the tick that ended it).
    lockstep = all(np.array_equal(d.qpos, s.data.qpos) for d, (s, _) in zip(datas, runs, strict=True))
    stage = {
        k: sum(s.timings.mean_us()[k] * s.timings.ticks for s, _ in runs) / n_ticks
        for k in ("control_us", "physics_us", "task_us", "record_us")
    }
    for s, _ in runs:
        if s.active:
            s.end_episode("ended", "benchmark over")
    tmp.cleanup()
    raw_us = raw / n_ticks / 1e3
    session_us = spent / n_ticks / 1e3
    return SimBenchResult(
        task=task,
        mode=mode,
        sessions=sessions,
        ticks_per_session=ticks,
        raw_tick_us=raw_us,
        session_tick_us=session_us,
        ratio=session_us / raw_us,
        sessions_per_core=1e6 / (world.physics.tick_hz * session_us),
        worst_second_ratio=max(w[0] / w[1] for w in windows if w[1]),
        episodes_ended=ended,
        lockstep=lockstep,
        substeps=substeps,
        paced=paced,
        paced_rounds_pct=100.0 * pacer.kept / pacer.waits if pacer is not None and pacer.waits else None,
        **stage,
    )


class _Pacer:
    """Rounds on a grid of the period: `wait(0)` sleeps until the next round's start, `wait(1)` until half a
    period after that start. A wait that finds its deadline passed does not sleep, and a round that starts late
    moves the grid on from then (no catching up: the benchmark measures cost, not timing)."""

    def __init__(self, period_ns: int) -> None:
        self.period_ns = period_ns
        self.next_ns = time.perf_counter_ns()  # the next round's start
        self.start_ns = self.next_ns  # this round's start
        self.kept = self.waits = 0

    def wait(self, slot: int) -> None:
        due = self.next_ns if slot == 0 else self.start_ns + self.period_ns // 2
        now = time.perf_counter_ns()
        self.waits += 1
        if due > now:
            self.kept += 1
            time.sleep((due - now) / 1e9)
        if slot == 0:
            self.start_ns = max(due, now)
            self.next_ns = self.start_ns + self.period_ns
