"""One operator's simulation session: input gate -> control mapping -> physics -> task -> recorder, at 100 Hz.

The worker process calls tick() on its schedule; a session never sleeps or reads clocks itself, so the same code
runs in real time behind Zenoh, as fast as possible in `vrobotix collect`, and under test.
"""

from __future__ import annotations

import logging
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from vrx.v1 import episode_pb2, input_pb2
from vrx_schemas.trajectory import EpisodeHeader, EpisodeOutcome
from vrx_sim.control.ik import IKProblem, IKSolver, solve_many
from vrx_sim.control.inputs import InputGate
from vrx_sim.control.mapping import Actuators, ControlConfig, ControlMapping
from vrx_sim.errors import ConfigurationError, InputRejected, PhysicsError, attempt
from vrx_sim.files import FileDigest
from vrx_sim.physics import CheckedStepper, clear_warnings
from vrx_sim.protowire import as_uint8
from vrx_sim.recording import TrajectoryWriter
from vrx_sim.recording.ticks import sim_arrays
from vrx_sim.tasks.base import TaskStep
from vrx_sim.world import World

log = logging.getLogger("vrx_sim.session")

SUCCESS_HOLD_S = 0.5  # the success condition must hold this long: a cube sliding through the zone is no success


@dataclass
class TickTimings:
    """Nanoseconds spent per stage of the ticks so far (the worker exports them; the benchmark reads them)."""

    ticks: int = 0
    control_ns: int = 0  # input mapping and IK
    physics_ns: int = 0
    task_ns: int = 0
    record_ns: int = 0

    def mean_us(self) -> dict[str, float]:
        n = max(self.ticks, 1)
        return {
            "control_us": self.control_ns / n / 1e3,
            "physics_us": self.physics_ns / n / 1e3,
            "task_us": self.task_ns / n / 1e3,
            "record_us": self.record_ns / n / 1e3,
        }


class TickResult(NamedTuple):
    """The outcome of one tick (a named tuple, as TaskStep: one is made every tick of every session)."""

    tick: int
    phase: int
    grasped: bool
    success: bool
    done: bool


def _sim_options(world: World) -> dict[str, object]:
    opt = world.model.opt
    return {
        "timestep": float(opt.timestep),
        "cone": int(opt.cone),
        "impratio": float(opt.impratio),
        "integrator": int(opt.integrator),
        "iterations": int(opt.iterations),
        "ls_iterations": int(opt.ls_iterations),
        "noslip_iterations": int(opt.noslip_iterations),
        "gravity": [float(g) for g in opt.gravity],
    }


class SimSession:
    def __init__(
        self,
        world: World,
        mode: str = "controller",
        control: ControlConfig | None = None,
        operator_id: str = "anonymous",
        out_dir: Path | None = None,
        campaign_id: str = "",
        flush_interval_ticks: int = 50,
        on_closed: Callable[[Path, FileDigest | None], object] | None = None,
        finisher: Callable[[Callable[[], None]], object] | None = None,
    ) -> None:
        self.world = world
        self.mode = mode
        self.operator_id = operator_id
        self.campaign_id = campaign_id
        self.out_dir = out_dir
        self.flush_interval_ticks = flush_interval_ticks
        # e.g. the spool's commit: a closed file is ready for upload. It gets the file's checksum where the
        # recorder knows it (a closed file), so that nobody reads the file again to learn it; None for an aborted one.
        self.on_closed = on_closed
        # Runs the slow end of closing a file (its fsync, then on_closed) elsewhere, e.g. on a worker's background
        # thread: an fsync of a file of megabytes stalls for milliseconds, which a 100 Hz tick thread cannot.
        # None: inline.
        # The file itself is complete (outcome, summary, footer) when end_episode returns, either way.
        self.finisher = finisher
        self.model = world.model
        self.data = mujoco.MjData(world.model)
        self._stepper = CheckedStepper(world.model, self.data)
        self._substeps = world.physics.substeps
        self.task = world.new_task()
        self.gate = InputGate()
        config = control or ControlConfig.for_mode(mode)
        ix = world.index
        low, high = ix.ctrl_low[ix.arm_ctrl], ix.ctrl_high[ix.arm_ctrl]
        ik = IKSolver(world.robot, world.ik_model) if config.arm != "handle" else None
        self.mapping = ControlMapping(world.robot, config, low, high, ik)  # it clips the arm's commands
        self._ctrl = self.data.ctrl  # a view: MuJoCo's buffer stays where it is
        arm, grip = np.asarray(ix.arm_ctrl, dtype=np.int64), np.asarray(ix.gripper_ctrl, dtype=np.int64)
        self._actuators = Actuators(arm, grip, ix.ctrl_low[grip].astype(float), ix.ctrl_high[grip].astype(float))
        self.mapping.dt = 1.0 / world.physics.tick_hz
        self.writer: TrajectoryWriter | None = None
        self.header: EpisodeHeader | None = None
        self.outcome: EpisodeOutcome | None = None
        self.path: Path | None = None
        self.tick_count = 0
        self._success_since: float | None = None
        self._was_grasped = False
        self._phase = 0
        self.timings = TickTimings()
        self._recorded_seq = -1
        data = self.data  # views of the recorded state: MjData's buffers stay where they are
        self._state_arrays = sim_arrays(
            (data.qpos, data.qvel, data.act, data.ctrl, data.mocap_pos.reshape(-1), data.mocap_quat.reshape(-1))
        )
        # The task's phase names as UTF-8, for the compiled writers of the recording and the rendered state.
        self.phase_names_utf8 = [as_uint8(name.encode()) for name in self.task.phases]
        self._tick_hz = world.physics.tick_hz

    # ---- lifecycle ---------------------------------------------------------------------------------------
    @property
    def active(self) -> bool:
        return self.header is not None and self.outcome is None

    @property
    def episode_time(self) -> float:
        return self.tick_count / self.world.physics.tick_hz

    def start_episode(self, seed: int, episode_id: str | None = None) -> EpisodeHeader:
        if self.active:
            raise ConfigurationError("an episode is running: end it before starting another")
        w = self.world
        mujoco.mj_resetData(self.model, self.data)
        clear_warnings(self.data)
        self.data.qpos[:] = w.home_qpos()
        self.data.ctrl[:] = w.home_ctrl()
        params = self.task.reset(self.model, self.data, seed)
        mujoco.mj_forward(self.model, self.data)
        self.mapping.reset(np.array(w.robot.home, dtype=float))
        self.gate.reset()
        self.tick_count = 0
        self._success_since = None
        self._was_grasped = False
        self._phase = 0
        self.outcome = None
        self.header = EpisodeHeader(
            episode_id=episode_id or uuid.uuid4().hex,
            robot=w.robot.name,
            task=w.task_name,
            seed=seed,
            control_mode=self.mode,
            operator_id=self.operator_id,
            tick_hz=w.physics.tick_hz,
            substeps=w.physics.substeps,
            timestep=w.physics.timestep,
            mujoco_version=mujoco.__version__,
            model_sha256=w.model_sha256,
            sim_options=_sim_options(w),
            task_params={
                **params,
                "target": self.task.target.tolist(),
                "cube": self.task.cube_name,
                "control": self.mapping.config.__dict__,
            },
            campaign_id=self.campaign_id,
            robot_description=w.robot.text,
        )
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            self.path = self.out_dir / f"{w.task_name}_{self.mode}_{seed:06d}_{self.header.episode_id[:8]}.mcap"
            self.writer = TrajectoryWriter(
                self.path, self.header, w.model_mjb_zst, w.model_xml, flush_interval_ticks=self.flush_interval_ticks
            )
            self._record_tick(None)  # tick 0: the initial state, before any input
            self._event(episode_pb2.EVENT_KIND_STARTED, f"seed={seed}")
        return self.header

    def offer_input(self, msg: input_pb2.OperatorInput, wire: bytes | None = None) -> bool:
        """Queue an operator input for the next tick. Refused inputs are counted and recorded as events. `wire`:
        the bytes msg was parsed from, where it came over the wire: they are recorded as they came."""
        try:
            return self.gate.offer(msg, wire)
        except InputRejected as exc:
            if self.active:
                self._event(episode_pb2.EVENT_KIND_INPUT_REJECTED, exc.reason)
            return False

    def tick(self) -> TickResult:
        """One control tick: the newest input mapped (IK), physics, task logic, recording."""
        return tick_many([self])[0]

    def _plan(self) -> IKProblem | None:
        if not self.active:
            raise ConfigurationError("no episode is running: call start_episode first")
        return self.mapping.plan(self.gate.latest)

    def actuate(self, arm_q: np.ndarray | None, control_ns: int = 0) -> None:
        """The tick's command (the arm joints that `control_many` solved, None where IK has no part) into the
        actuators' controls; `control_ns`: the time control_many spent on this session."""
        clock = time.perf_counter_ns
        t0 = clock()
        self.mapping.actuate(arm_q, self._ctrl, self._actuators)
        self.timings.control_ns += control_ns + clock() - t0

    def step_physics(self) -> TickResult | None:
        """The physics substeps of this tick. None when the tick goes on to `task_step` and `record_tick`; the
        tick's result where the physics failed, which ended the episode. `advance_many` steps all its sessions'
        physics back to back (MuJoCo's code and the model stay in the cache between them), then runs each one's
        task step."""
        clock = time.perf_counter_ns
        t1 = clock()
        try:
            self._stepper.step(self._substeps, self.tick_count + 1)
        except PhysicsError as exc:
            self.end_episode("failed", f"physics: {exc.reason}")
            return TickResult(self.tick_count, self._phase, False, False, True)
        self.timings.physics_ns += clock() - t1
        self.tick_count += 1
        return None

    def task_step(self) -> TaskStep:
        """Task logic on the new state: phase, grasp, success (and how long it has held), failure."""
        t2 = time.perf_counter_ns()
        step = self.task.step(self.model, self.data)
        self._track_events(step.phase, step.grasped)
        if step.success:
            self._success_since = self._success_since if self._success_since is not None else self.episode_time
        else:
            self._success_since = None
        self.timings.task_ns += time.perf_counter_ns() - t2
        return step

    def record_tick(self, step: TaskStep) -> TickResult:
        """The tick recorded, and the episode's end conditions checked: the last part of a tick."""
        t3 = time.perf_counter_ns()
        self._record_tick(self.gate.latest, step.phase, step.grasped, step.success)
        tm = self.timings
        tm.ticks += 1
        tm.record_ns += time.perf_counter_ns() - t3
        done = False
        if self._success_since is not None and self.episode_time - self._success_since >= SUCCESS_HOLD_S:
            self.end_episode("succeeded", "success condition held")
            done = True
        elif step.failure is not None:
            self.end_episode("failed", step.failure)
            done = True
        elif self.episode_time >= self.task.time_limit_s:
            self.end_episode("failed", f"time limit of {self.task.time_limit_s:.0f} s reached")
            done = True
        return TickResult(self.tick_count, step.phase, step.grasped, step.success, done)

    def end_episode(self, status: str = "ended", reason: str = "ended by operator") -> EpisodeOutcome:
        if not self.active:
            raise ConfigurationError("no episode is running")
        success = status == "succeeded"
        self.outcome = EpisodeOutcome(
            status=status,
            reason=reason,
            ticks=self.tick_count,
            duration_s=self.episode_time,
            success=success,
            grasped=self.task.grasp_succeeded,
        )
        kind = {"succeeded": episode_pb2.EVENT_KIND_SUCCEEDED, "failed": episode_pb2.EVENT_KIND_FAILED}.get(
            status, episode_pb2.EVENT_KIND_ENDED
        )
        self._event(kind, reason)
        writer, self.writer = self.writer, None
        finisher = self.finisher
        if writer is None:
            pass
        elif finisher is None:
            writer.close(self.outcome)
            self._closed(digest=writer.digest)
        else:
            # The file's last bytes are handed over; the wait for them (seconds, when the disk's journal stalls),
            # the fsync and the commit are the finisher's (the worker's closing thread), not the tick thread's.
            writer.end(self.outcome)
            path = self.path
            assert path is not None

            def finish() -> None:
                try:
                    writer.settle()
                except OSError:
                    # What reached the disk is handed over all the same, without the checksum its writer took:
                    # the uploader reads the file itself (a cut-short file registers as interrupted).
                    log.exception("writing a trajectory failed", extra={"path": str(path)})
                    self._closed(path)
                    return
                self._closed(path, writer.digest)

            finisher(finish)
        return self.outcome

    def abort(self) -> None:
        """Stop without an outcome (the process is going down): the file stays readable as interrupted."""
        if self.writer is not None:
            self.writer.abort()
            self.writer = None
            self._closed()
        self.outcome = EpisodeOutcome.interrupted(self.tick_count, self.episode_time, reason="aborted")

    # ---- internals ---------------------------------------------------------------------------------------
    def _closed(self, path: Path | None = None, digest: FileDigest | None = None) -> None:
        path = path or self.path
        if self.on_closed is not None and path is not None:
            self.on_closed(path, digest)

    def _track_events(self, phase: int, grasped: bool) -> None:
        if grasped != self._was_grasped:
            self._event(episode_pb2.EVENT_KIND_GRASPED if grasped else episode_pb2.EVENT_KIND_RELEASED, "")
            self._was_grasped = grasped
        if phase != self._phase:
            self._event(episode_pb2.EVENT_KIND_PHASE, self.task.phases[phase])
            self._phase = phase

    def _event(self, kind: int, detail: str) -> None:
        if self.writer is None:
            return
        ev = episode_pb2.EpisodeEvent(tick=self.tick_count, time=self.episode_time, kind=kind, detail=detail)  # type: ignore[arg-type]
        self.writer.write_event(time.time_ns(), ev)

    def _record_tick(
        self,
        inp: input_pb2.OperatorInput | None,
        phase: int = 0,
        grasped: bool = False,
        success: bool = False,
    ) -> None:
        writer = self.writer
        if writer is None:
            return
        fresh = None  # each input is recorded once, on the first tick that applies it
        if inp is not None and inp.seq != self._recorded_seq:
            self._recorded_seq = inp.seq
            wire = self.gate.latest_wire  # inp is the gate's latest
            fresh = as_uint8(wire if wire is not None else inp.SerializeToString())
        tick = self.tick_count
        writer.write_sim_tick(
            time.time_ns(), tick, self.data.time, self._state_arrays, phase, self.phase_names_utf8[phase], grasped,
            success, tick / self._tick_hz, inp.seq if inp is not None else 0, fresh,
        )  # fmt: skip


def warm_up(world: World) -> tuple[SimSession, TickResult]:
    """Computes what the first episode of a world would otherwise compute lazily, on whichever thread starts it:
    the compressed model attachment and its hash, the IK model, the compiled IK kernels (numba compiles or
    loads them at first use), the task's code paths. A worker runs this when it compiles a scene, so that no
    tick thread waits on it (in a worker it was a quarter of the CPU of its first seconds, holding the GIL).
    Returns the session it ticked and the tick's result, for what the caller warms up beyond the session."""
    _ = world.model_mjb_zst, world.model_sha256
    session = SimSession(world)
    session.start_episode(0)
    (result,) = tick_many([session])
    return session, result


def control_many(sessions: Sequence[SimSession]) -> tuple[list[np.ndarray | Exception | None], int]:
    """The first half of a tick of each session: inputs mapped, and the IK steps of all of them solved together
    (`solve_many`: a few numpy calls for the whole stack instead of a few per session). Returns each session's
    arm joints (None where IK does not drive the arm) and the nanoseconds this took per session; pass both to
    each session's `advance`. A session whose part raised (no episode running, a bug) gets its exception
    instead, the others their steps: should the stacked solve raise, each step is solved alone."""
    clock = time.perf_counter_ns
    t0 = clock()
    plans: list[IKProblem | Exception | None] = []
    for s in sessions:
        try:
            plans.append(s._plan())
        except Exception as exc:
            plans.append(exc)
    problems = [p for p in plans if isinstance(p, tuple)]
    solved: list[np.ndarray | Exception]
    try:
        solved = list(solve_many(problems))
    except Exception:
        solved = []
        for problem in problems:
            try:
                solved.append(solve_many([problem])[0])
            except Exception as exc:
                solved.append(exc)
    answers = iter(solved)
    out = [next(answers) if isinstance(p, tuple) else p for p in plans]
    return out, (clock() - t0) // max(len(sessions), 1)


def advance_many(sessions: Sequence[SimSession]) -> list[TaskStep | TickResult | Exception]:
    """A tick of every session up to its recording, phase by phase across the sessions: their IK steps solved
    together (`control_many`), their commands, their physics back to back, then their task logic. Each
    phase's code and data stay in the cache from one session to the next (13-15 % less time a tick than
    session by session). Returns each session's task step, to pass to its `record_tick`; or its result where
    the physics ended its episode; or the exception its tick raised, so that a session that fails does so
    alone."""
    if not sessions:
        return []
    arm_qs, control_ns = control_many(sessions)
    # Every command first, then every physics step: MuJoCo's code stays in the cache from one session's
    # step to the next (a kernel call between two steps costs 3-4x its own time, and slows the next step).
    actuated = [
        q if isinstance(q, Exception) else attempt(s.actuate, q, control_ns)
        for s, q in zip(sessions, arm_qs, strict=True)
    ]
    stepped = [
        a if isinstance(a, Exception) else attempt(s.step_physics) for s, a in zip(sessions, actuated, strict=True)
    ]
    return [attempt(s.task_step) if step is None else step for s, step in zip(sessions, stepped, strict=True)]


def tick_many(sessions: Sequence[SimSession]) -> list[TickResult]:
    """One tick of each session (`advance_many`, then each one's recording): the same as calling each one's
    tick(), faster. Raises the first error of any session's tick."""
    results: list[TickResult] = []
    for s, step in zip(sessions, advance_many(sessions), strict=True):
        if isinstance(step, Exception):
            raise step
        results.append(s.record_tick(step) if isinstance(step, TaskStep) else step)
    return results
