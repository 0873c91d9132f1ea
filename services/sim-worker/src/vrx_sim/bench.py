"""Benchmark of the simulation core: the full session tick against the bare MuJoCo step of the same scene.

Both are measured in the same run, on the same states: N sessions tick together (as a worker process
runs them: their IK steps solved as one stack, then each one's physics, task and recording) for a window
of ticks, with scripted operators feeding inputs (their own cost is not counted: people are
not simulated in production); then the same N initial states are stepped with bare mj_step and the very
controls the sessions applied, so contacts and solver work match tick for tick.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import mujoco
import numpy as np

from vrx_sim.collect import scripted_operator
from vrx_sim.session import SimSession, TickTimings, tick_many
from vrx_sim.world import shared_world


@dataclass(frozen=True)
class SimBenchResult:
    task: str
    mode: str
    sessions: int
    ticks_per_session: int
    raw_tick_us: float  # bare mj_step x substeps, same scene, same controls
    session_tick_us: float  # input gate + mapping + IK + physics + task + recording
    ratio: float
    sessions_per_core: float  # 100 Hz sessions one core sustains at the measured session tick cost
    control_us: float
    physics_us: float
    task_us: float
    record_us: float

    def to_json(self) -> dict[str, object]:
        return {k: round(v, 2) if isinstance(v, float) else v for k, v in asdict(self).items()}


def run_sim_bench(
    task: str = "stack",
    mode: str = "controller",
    sessions: int = 30,
    ticks: int = 300,
    warmup: int = 50,
    seed: int = 0,
    robot: str = "panda",
) -> SimBenchResult:
    world = shared_world(robot, task)
    model, substeps = world.model, world.physics.substeps
    tmp = tempfile.TemporaryDirectory(prefix="vrx-bench-")
    runs = []
    for i in range(sessions):
        s = SimSession(world, mode=mode, operator_id="bench", out_dir=Path(tmp.name) / str(i))
        s.start_episode(seed + i)
        op = scripted_operator(s, seed + i)
        runs.append((s, op))
    dt = 1.0 / world.physics.tick_hz

    def round_robin(count: int, record: bool) -> tuple[int, list[np.ndarray], list[list[np.ndarray]]]:
        spent = 0
        starts = [mujoco_state(s) for s, _ in runs]
        ctrls: list[list[np.ndarray]] = [[] for _ in runs]
        for _ in range(count):
            ticking = [(k, s) for k, (s, _) in enumerate(runs) if s.active]
            inputs = [(s, runs[k][1].act(s.tick_count * dt)) for k, s in ticking]
            t0 = time.perf_counter_ns()
            for s, msg in inputs:
                if msg is not None:
                    s.offer_input(msg)
            tick_many([s for _, s in ticking])
            spent += time.perf_counter_ns() - t0
            if record:
                for k, s in ticking:
                    ctrls[k].append(s.data.ctrl.copy())
        return spent, starts, ctrls

    round_robin(warmup, record=False)
    for s, _ in runs:
        s.timings = TickTimings()
    spent, starts, ctrls = round_robin(ticks, record=True)
    n_ticks = sum(len(c) for c in ctrls)
    stage = {
        k: sum(s.timings.mean_us()[k] * s.timings.ticks for s, _ in runs) / n_ticks
        for k in ("control_us", "physics_us", "task_us", "record_us")
    }
    for s, _ in runs:
        if s.active:
            s.end_episode("ended", "benchmark over")
    tmp.cleanup()

    # Bare MuJoCo on the same states and controls, round-robin over as many MjData.
    datas = [mujoco.MjData(model) for _ in runs]
    for d, state in zip(datas, starts, strict=True):
        mujoco.mj_setState(model, d, state, mujoco.mjtState.mjSTATE_INTEGRATION)
    raw = 0
    for t in range(max(len(c) for c in ctrls)):
        for d, c in zip(datas, ctrls, strict=True):
            if t >= len(c):
                continue
            t0 = time.perf_counter_ns()
            d.ctrl[:] = c[t]
            mujoco.mj_step(model, d, substeps)
            raw += time.perf_counter_ns() - t0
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
        **stage,
    )


def mujoco_state(session: SimSession) -> np.ndarray:
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    state = np.empty(mujoco.mj_stateSize(session.model, spec))
    mujoco.mj_getState(session.model, session.data, state, spec)
    return state
