"""The paper's evaluation metrics (Sec. IV-F), computed from recorded trajectories, and the report table.

Per episode (``episode_metrics``), from one trajectory file as ``read_trajectory`` returns it:

* **Task success**: ``outcome.success``. A trajectory without an outcome record (interrupted: the recorder was
  aborted or killed, or the file was cut) counts as a failed trial. A file that holds the outcome record but
  lost its summary or footer still holds every tick (the writer closes the last chunk before the outcome), so
  its outcome stands.
* **Grasp success**: ``outcome.grasped`` (the cube was pinched by both fingers and lifted) for tasks that
  grasp; ``None`` for tasks without grasping (push), shown as N/A. Interrupted trajectories: ``False``.
* **Completion time**: the episode time of the first tick of the final success streak (the session ends a
  succeeded episode once success has held for ``SUCCESS_HOLD_S``; that hold is not part of the task). Failed,
  ended or interrupted episodes: their duration.
* **Cube error**: Euclidean distance, in cm, between the manipulated cube's position at the last recorded tick
  and ``header.task_params["target"]``.
* **RMSE cube.a**: ``sqrt(1/N sum_i |a_i|^2)`` over the N tick intervals of the recording, with ``a_i`` the
  cube's linear acceleration (m/s^2).
* **RMSE joint.a**: ``sqrt(1/(N*J) sum_i sum_j qdd_ij^2)`` over the same intervals and the J arm joints of the
  robot description (rad/s^2; gripper fingers excluded).

How accelerations are obtained: by finite differences of the recorded 100 Hz velocities,
``a_i = (v_{i+1} - v_i) / dt_i`` with ``dt_i = (tick_{i+1} - tick_i) / header.tick_hz`` (one tick interval,
1/tick_hz, for every consecutive pair the recorder writes). The cube's linear velocity is ``qvel[dof:dof+3]``
of its free joint, which MuJoCo expresses in the world frame; the arm's joint velocities are the ``qvel``
entries at the arm joints' dof addresses. This is the mean acceleration over each 10 ms tick (what the
recording resolves), not MuJoCo's ``qacc`` of the last substep, which is noisier and not recorded; it needs no
re-simulation and is exact for velocities that change linearly within a tick.

Dof addresses come from the compiled model the trajectory carries. Models are loaded once per
``header.model_sha256`` (a small LRU cache), and the derived addresses are cached per (model, cube, robot), so
metrics over a 50-episode campaign load the model once.
"""

from __future__ import annotations

import functools
import hashlib
import math
import threading
from collections import Counter, OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
from rich.table import Table

from vrx_sim.recording import Trajectory
from vrx_sim.robots.description import RobotDescription, recorded_description
from vrx_sim.tasks import TASKS
from vrx_sim.world import model_from_mjb

_MODEL_CACHE_SIZE = 4


@dataclass(frozen=True)
class EpisodeMetrics:
    """The paper's metrics of one recorded episode (see the module docstring for definitions)."""

    task: str
    mode: str
    seed: int
    episode_id: str
    success: bool  # outcome.success; False for interrupted trajectories
    grasp_success: bool | None  # None for tasks without grasping (push); else outcome.grasped
    completion_s: float  # to the first tick of the final success streak; else the episode duration
    cube_error_cm: float  # |final cube position - target|, cm
    rms_cube_acc: float  # m/s^2
    rms_joint_acc: float  # rad/s^2
    duration_s: float
    interrupted: bool
    robot: str = ""  # the robot description's name (its metrics are never pooled with another robot's)


@dataclass(frozen=True)
class MetricsSummary:
    """Metrics of all episodes of one (robot, task, mode): rates are fractions 0..1, the rest means over
    episodes. The JSON line carries task and mode (`collect` runs one robot); `vrobotix report` names the robot
    where a folder holds several."""

    task: str
    mode: str
    episodes: int
    success_rate: float
    grasp_success_rate: float | None  # None for tasks without grasping
    completion_s: float  # mean over all episodes, as the paper's collection time per trial
    cube_error_cm: float
    rms_cube_acc: float
    rms_joint_acc: float
    robot: str = ""

    def to_json(self) -> dict[str, object]:
        return {
            "task": self.task,
            "mode": self.mode,
            "episodes": self.episodes,
            "success_rate": _round(self.success_rate, 4),
            "grasp_success_rate": None if self.grasp_success_rate is None else _round(self.grasp_success_rate, 4),
            "completion_s": _round(self.completion_s, 3),
            "cube_error_cm": _round(self.cube_error_cm, 3),
            "rms_cube_acc": _round(self.rms_cube_acc, 4),
            "rms_joint_acc": _round(self.rms_joint_acc, 4),
        }


def _round(value: float, digits: int) -> float | None:
    """Rounded for JSON; a non-finite value (not valid JSON) becomes None."""
    return round(float(value), digits) if math.isfinite(value) else None


# ---- model addresses -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Addresses:
    cube_qpos: int  # first of the cube free joint's 7 qpos (x, y, z, quaternion)
    cube_dof: int  # first of its 6 dofs (linear velocity in the world frame, then angular)
    arm_dof: np.ndarray[Any, np.dtype[np.intp]]


_models: OrderedDict[str, mujoco.MjModel] = OrderedDict()
_addresses: dict[tuple[str, str, tuple[str, ...]], _Addresses] = {}
_lock = threading.Lock()


@functools.cache
def _description(robot: str, text: str) -> RobotDescription:
    return recorded_description(robot, text)


def _model(traj: Trajectory) -> mujoco.MjModel:
    """The trajectory's compiled model, loaded once per model hash (checked against the bytes on load)."""
    sha = traj.header.model_sha256
    with _lock:
        if (model := _models.get(sha)) is not None:
            _models.move_to_end(sha)
            return model
    if not traj.model_mjb:
        raise ValueError(f"episode {traj.header.episode_id}: the trajectory carries no model (cut before it)")
    actual = hashlib.sha256(traj.model_mjb).hexdigest()
    if actual != sha:
        raise ValueError(
            f"episode {traj.header.episode_id}: the model attachment's sha256 {actual[:12]}… does not match "
            f"header.model_sha256 {sha[:12]}…"
        )
    model = model_from_mjb(traj.model_mjb)
    with _lock:
        _models[sha] = model
        while len(_models) > _MODEL_CACHE_SIZE:
            _models.popitem(last=False)
    return model


def _free_joint(model: mujoco.MjModel, body_name: str) -> int:
    try:
        body = model.body(body_name)
    except KeyError:
        raise ValueError(f"the model has no body {body_name!r} (task_params['cube'])") from None
    first, count = int(body.jntadr[0]), int(body.jntnum[0])
    for j in range(first, first + count):
        if int(model.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_FREE):
            return j
    raise ValueError(f"body {body_name!r} has no free joint")


def _arm_dofs(model: mujoco.MjModel, desc: RobotDescription) -> np.ndarray[Any, np.dtype[np.intp]]:
    dofs = []
    for name in desc.arm_joints:
        try:
            j = int(model.joint(name).id)
        except KeyError:
            raise ValueError(f"the model has no arm joint {name!r} of robot {desc.name!r}") from None
        if int(model.jnt_type[j]) not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
            raise ValueError(f"arm joint {name!r} is not a hinge or slide joint")
        dofs.append(int(model.jnt_dofadr[j]))
    return np.array(dofs, dtype=np.intp)


def _addresses_of(traj: Trajectory, cube: str) -> _Addresses:
    header = traj.header
    desc = _description(header.robot, header.robot_description)
    key = (header.model_sha256, cube, desc.arm_joints)
    with _lock:
        found = _addresses.get(key)
    if found is not None:
        return found
    model = _model(traj)
    joint = _free_joint(model, cube)
    found = _Addresses(
        cube_qpos=int(model.jnt_qposadr[joint]),
        cube_dof=int(model.jnt_dofadr[joint]),
        arm_dof=_arm_dofs(model, desc),
    )
    with _lock:
        _addresses[key] = found
    return found


def clear_model_cache() -> None:
    """Forgets loaded models and addresses (the caches are bounded; this is for tests and long runs)."""
    with _lock:
        _models.clear()
        _addresses.clear()


# ---- per episode -----------------------------------------------------------------------------------------


def _accelerations(
    velocity: np.ndarray[Any, np.dtype[np.float64]], dt: np.ndarray[Any, np.dtype[np.float64]]
) -> np.ndarray[Any, np.dtype[np.float64]]:
    """Finite-difference accelerations (v[i+1] - v[i]) / dt[i] of velocity rows (T, k): shape (T-1, k)."""
    acc: np.ndarray[Any, np.dtype[np.float64]] = np.diff(velocity, axis=0) / dt[:, None]
    return acc


def _completion_s(traj: Trajectory, success: bool, duration_s: float) -> float:
    """Episode time of the first tick of the last run of success ticks; the duration if not a success."""
    if not success:
        return duration_s
    flags = [s.success for s in traj.statuses]
    last = len(flags) - 1
    while last >= 0 and not flags[last]:
        last -= 1
    if last < 0:
        return duration_s  # a success without any success tick recorded: nothing better to report
    first = last
    while first > 0 and flags[first - 1]:
        first -= 1
    return float(traj.statuses[first].episode_time)


def _task_param(traj: Trajectory, key: str) -> Any:
    try:
        return traj.header.task_params[key]
    except KeyError:
        raise ValueError(f"episode {traj.header.episode_id}: header.task_params has no {key!r}") from None


def episode_metrics(traj: Trajectory) -> EpisodeMetrics:
    """The paper's metrics of one trajectory (definitions and the acceleration method: module docstring).

    Raises ValueError for a trajectory with fewer than two recorded ticks (no acceleration is defined), whose
    header lacks ``task_params["cube"]``/``["target"]``, or whose model does not have the cube or arm joints.
    """
    header = traj.header
    if len(traj) < 2:
        raise ValueError(f"episode {header.episode_id}: {len(traj)} recorded tick(s); metrics need at least two")
    if header.tick_hz <= 0:
        raise ValueError(f"episode {header.episode_id}: tick_hz is {header.tick_hz}")
    cube = str(_task_param(traj, "cube"))
    target = np.asarray(_task_param(traj, "target"), dtype=np.float64)
    if target.shape != (3,):
        raise ValueError(f"episode {header.episode_id}: task_params['target'] is not a 3-vector: {target!r}")
    where = _addresses_of(traj, cube)

    ticks = traj.tick.astype(np.int64)
    dt = np.diff(ticks).astype(np.float64) / header.tick_hz
    if (dt <= 0).any():
        raise ValueError(f"episode {header.episode_id}: recorded ticks are not strictly increasing")
    cube_acc = _accelerations(traj.qvel[:, where.cube_dof : where.cube_dof + 3], dt)
    joint_acc = _accelerations(traj.qvel[:, where.arm_dof], dt)
    final = traj.qpos[-1, where.cube_qpos : where.cube_qpos + 3]

    outcome = traj.effective_outcome
    success = bool(outcome.success)
    task = TASKS.get(header.task)
    uses_grasp = task.uses_grasp if task is not None else True
    grasp: bool | None = bool(outcome.grasped) if uses_grasp else None
    duration_s = float(outcome.duration_s)
    return EpisodeMetrics(
        task=header.task,
        mode=header.control_mode,
        seed=header.seed,
        episode_id=header.episode_id,
        success=success,
        grasp_success=grasp,
        completion_s=_completion_s(traj, success, duration_s),
        cube_error_cm=float(np.linalg.norm(final - target)) * 100.0,
        rms_cube_acc=float(np.sqrt(np.mean(np.sum(cube_acc * cube_acc, axis=1)))),  # sqrt(mean_i |a_i|^2)
        rms_joint_acc=float(np.sqrt(np.mean(joint_acc * joint_acc))) if joint_acc.size else 0.0,
        duration_s=duration_s,
        interrupted=traj.interrupted,
        robot=header.robot,
    )


# ---- aggregation -----------------------------------------------------------------------------------------


def summarize(metrics: Sequence[EpisodeMetrics]) -> MetricsSummary:
    """Aggregates the episodes of one (robot, task, mode); ValueError when empty or when they mix them."""
    if not metrics:
        raise ValueError("no episodes to summarize")
    cells = Counter((m.robot, m.task, m.mode) for m in metrics)
    if len(cells) > 1:
        mix = ", ".join(
            f"{robot + ': ' if robot else ''}{task}/{mode} ({n})" for (robot, task, mode), n in sorted(cells.items())
        )
        raise ValueError(f"episodes of several robot/task/mode cells cannot be summarized together: {mix}")
    (robot, task, mode), n = next(iter(cells.items()))
    grasps = [m.grasp_success for m in metrics if m.grasp_success is not None]
    if grasps and len(grasps) != n:
        raise ValueError(f"{task}/{mode}: grasp success is known for {len(grasps)} of {n} episodes")
    return MetricsSummary(
        robot=robot,
        task=task,
        mode=mode,
        episodes=n,
        success_rate=sum(m.success for m in metrics) / n,
        grasp_success_rate=sum(grasps) / n if grasps else None,
        completion_s=float(np.mean([m.completion_s for m in metrics])),
        cube_error_cm=float(np.mean([m.cube_error_cm for m in metrics])),
        rms_cube_acc=float(np.mean([m.rms_cube_acc for m in metrics])),
        rms_joint_acc=float(np.mean([m.rms_joint_acc for m in metrics])),
    )


def several_robots(summaries: Sequence[MetricsSummary]) -> bool:
    """Whether the summaries are of more than one robot: the table and report's JSON lines then name them."""
    return len({s.robot for s in summaries}) > 1


def _cell(value: float | None, fmt: str) -> str:
    if value is None:
        return "N/A"
    return format(value, fmt) if math.isfinite(value) else "N/A"


def report_table(summaries: Sequence[MetricsSummary], title: str | None = None) -> Table:
    """The paper's table layout: one row per metric, one column per (task, mode) in the order given; the
    columns name their robot too where the summaries are of more than one."""
    table = Table(title=title)
    table.add_column("Metric", style="bold")
    robots = several_robots(summaries)
    for s in summaries:
        robot = f"{s.robot}\n" if robots else ""
        table.add_column(f"{robot}{s.task}\n{s.mode}\n(n={s.episodes})", justify="right")
    rows: list[tuple[str, list[str]]] = [
        ("Task Success Rate %", [_cell(100.0 * s.success_rate, ".1f") for s in summaries]),
        (
            "Grasp Success Rate %",
            [_cell(None if s.grasp_success_rate is None else 100.0 * s.grasp_success_rate, ".1f") for s in summaries],
        ),
        ("Completion Time (s)", [_cell(s.completion_s, ".1f") for s in summaries]),
        ("Cube Error (cm)", [_cell(s.cube_error_cm, ".2f") for s in summaries]),
        ("RMSE cube.a (m/s^2)", [_cell(s.rms_cube_acc, ".2f") for s in summaries]),
        ("RMSE joint.a (rad/s^2)", [_cell(s.rms_joint_acc, ".2f") for s in summaries]),
    ]
    for label, cells in rows:
        table.add_row(label, *cells)
    return table


__all__ = [
    "EpisodeMetrics",
    "MetricsSummary",
    "clear_model_cache",
    "episode_metrics",
    "report_table",
    "several_robots",
    "summarize",
]
