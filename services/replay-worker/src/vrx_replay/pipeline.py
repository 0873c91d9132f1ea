"""Replay of one trajectory into an ``EpisodeData``: kinematic replay (physics off), verified, rendered.

Steps: read the file; check the carried model is the recorded one (its sha256); verify the recorded states
(below); pick the output frames (the tick nearest each multiple of 1/fps, never interpolated); per frame set the
recorded state, run kinematics, and render every camera; assemble the arrays the episode contract defines.

Verification: the file holds states, not body poses, so the poses are checked against the physics that made
them. Every recorded state is predicted by one physics step from the recorded state before it with the recorded
controls (the step is warm-started by the chain of previous steps, as it was live): on the recording's MuJoCo
build the prediction equals the recording bit for bit, and the body poses of both are compared within a
tolerance. A state that was altered after recording (or a model that is not the one recorded) fails at the tick
it was altered, naming the first body (parents first) that is off, its error and the output frame that would show it.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import queue
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from vrx_replay.cameras import CameraRig, CameraSpec, intrinsics, mat_to_quat, resolve
from vrx_replay.episode import MODALITIES, CameraFrames, EpisodeData, Float64
from vrx_replay.errors import ReplayError
from vrx_replay.randomize import RandomizationSpec, camera_jitter, randomize_model
from vrx_replay.render import FrameRenderer, Images, clip_planes, preset, render_model
from vrx_sim.errors import VrxSimError
from vrx_sim.recording import Trajectory, read_trajectory
from vrx_sim.recording.reader import TrajectoryError
from vrx_sim.replay import replay_model
from vrx_sim.robots.description import RobotDescription, recorded_description
from vrx_sim.scene import RobotIndex

Progress = Callable[[int, int], None]

INSTRUCTIONS = {
    "push": "push the red cube into the green target zone",
    "place": "pick up the blue cube and place it on the green target",
    "stack": "stack the yellow cube on top of the tower",
}


def instruction(task: str) -> str:
    return INSTRUCTIONS.get(task, f"do the {task} task")


@dataclass(frozen=True)
class ReplayConfig:
    cameras: tuple[CameraSpec, ...]
    fps: float = 30.0
    modalities: tuple[str, ...] = ("rgb", "depth")
    randomization: RandomizationSpec | None = None
    quality: str = "fast"  # render preset: "fast" (CPU: no shadows, reflections, skybox, multisampling), "high"
    verify: bool = True
    tolerance_m: float = 1e-6  # body position error beyond which a replayed pose has diverged
    tolerance_rad: float = 1e-6  # body orientation error, likewise
    render_threads: int = 0  # 0: one per core (default_render_threads)

    def __post_init__(self) -> None:
        if not self.cameras:
            raise ReplayError("a replay needs at least one camera (e.g. front)")
        if not (math.isfinite(self.fps) and self.fps > 0):
            raise ReplayError(f"output rate {self.fps} is not a positive number of frames per second")
        if unknown := [m for m in self.modalities if m not in MODALITIES]:
            raise ReplayError(f"unknown modality {', '.join(unknown)}; choose among {', '.join(MODALITIES)}")
        preset(self.quality)


class ReplayDivergenceError(ReplayError):
    """A replayed state does not reproduce the recorded body poses."""

    def __init__(self, tick: int, frame: int, body: str, error_m: float, error_rad: float) -> None:
        self.tick, self.frame, self.body = tick, frame, body
        self.error_m, self.error_rad = error_m, error_rad
        super().__init__(
            f"replay diverged at tick {tick} (output frame {frame}): body {body!r} is off by {error_m:.3g} m and "
            f"{error_rad:.3g} rad from the physics of the previous state; the trajectory was altered after "
            "recording or is replayed on another MuJoCo build (replay without verification to render it anyway)"
        )

    def __reduce__(self) -> tuple[type[ReplayDivergenceError], tuple[int, int, str, float, float]]:
        return type(self), (self.tick, self.frame, self.body, self.error_m, self.error_rad)  # crosses processes


def frame_rows(tick_times: Float64, fps: float) -> np.ndarray[Any, np.dtype[np.int64]]:
    """Row of the recorded tick nearest to each output time k / fps, k = 0.. up to the last tick's time."""
    if tick_times.size == 0:
        return np.zeros(0, dtype=np.int64)
    duration = float(tick_times[-1] - tick_times[0])
    n = math.floor(duration * fps + 1e-9) + 1
    if tick_times.size == 1:
        return np.zeros(n, dtype=np.int64)
    targets = tick_times[0] + np.arange(n) / fps
    right = np.clip(np.searchsorted(tick_times, targets), 1, tick_times.size - 1)
    left = right - 1
    rows = np.where((targets - tick_times[left]) <= (tick_times[right] - targets), left, right)
    return rows.astype(np.int64)


# --- loading -------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Source:
    """A trajectory with what replay needs of it: its model, the robot's addresses and the output rows."""

    path: Path
    traj: Trajectory
    model: mujoco.MjModel
    robot: RobotDescription
    index: RobotIndex
    rows: np.ndarray[Any, np.dtype[np.int64]]
    fps: float

    @property
    def tick_times(self) -> Float64:
        ticks = self.traj.tick.astype(np.float64)
        return (ticks - ticks[0]) / self.traj.header.tick_hz


def load(path: Path, fps: float) -> Source:
    """Read and check a trajectory; errors name the file and what to do."""
    path = Path(path)
    if not path.is_file():
        raise ReplayError(f"{path}: no such trajectory file; give the path of a recorded .mcap episode")
    try:
        traj = read_trajectory(path)
    except (TrajectoryError, OSError) as exc:
        raise ReplayError(f"cannot replay {path}: {exc}") from exc
    if len(traj) == 0:
        raise ReplayError(f"{path}: the trajectory holds no recorded tick; nothing to replay")
    if not traj.model_mjb:
        raise ReplayError(f"{path}: the file was cut before its model attachment; it cannot be replayed")
    if not traj.model_intact:
        raise ReplayError(f"{path}: the carried model does not hash to the header's model_sha256; file corrupted")
    try:
        robot = recorded_description(traj.header.robot, traj.header.robot_description)
    except VrxSimError as exc:
        raise ReplayError(f"{path}: robot {traj.header.robot!r} has no description here: {exc}") from exc
    model = replay_model(traj)
    ticks = traj.tick.astype(np.float64)
    rows = frame_rows((ticks - ticks[0]) / traj.header.tick_hz, fps)
    return Source(path, traj, model, robot, RobotIndex.build(model, robot), rows, fps)


# --- verification --------------------------------------------------------------------------------------------


def _set_recorded(model: mujoco.MjModel, data: mujoco.MjData, traj: Trajectory, row: int) -> None:
    data.qpos[:] = traj.qpos[row]
    if model.nmocap:
        data.mocap_pos[:] = traj.mocap_pos[row].reshape(model.nmocap, 3)
        data.mocap_quat[:] = traj.mocap_quat[row].reshape(model.nmocap, 4)


def _first_diverged_body(
    a: mujoco.MjData, b: mujoco.MjData, tolerance_m: float, tolerance_rad: float
) -> tuple[int, float, float] | None:
    """The first body, in tree order (parents first, so where a change starts), whose pose differs between two
    kinematic states beyond the tolerances: id, position error (m), rotation error (rad)."""
    pos_err = np.linalg.norm(a.xpos - b.xpos, axis=1)
    dots = np.clip(np.abs(np.sum(a.xquat * b.xquat, axis=1)), 0.0, 1.0)
    rot_err = 2.0 * np.arccos(dots)
    bad = ~((pos_err <= tolerance_m) & (rot_err <= tolerance_rad))  # NaN counts as diverged
    if not bad.any():
        return None
    body = int(np.argmax(bad))
    return body, float(pos_err[body]), float(rot_err[body])


def verify(source: Source, tolerance_m: float = 1e-6, tolerance_rad: float = 1e-6) -> None:
    """Raise ReplayDivergenceError at the first recorded state that the physics of the one before does not
    reproduce (see the module docstring)."""
    traj, model = source.traj, source.model
    sim, rec = mujoco.MjData(model), mujoco.MjData(model)
    substeps = traj.header.substeps
    for row in range(1, len(traj)):
        sim.qpos[:] = traj.qpos[row - 1]
        sim.qvel[:] = traj.qvel[row - 1]
        sim.act[:] = traj.act[row - 1]
        sim.time = traj.time[row - 1]
        if model.nmocap:
            sim.mocap_pos[:] = traj.mocap_pos[row - 1].reshape(model.nmocap, 3)
            sim.mocap_quat[:] = traj.mocap_quat[row - 1].reshape(model.nmocap, 4)
        sim.ctrl[:] = traj.ctrl[row]
        mujoco.mj_step(model, sim, substeps)
        if np.array_equal(sim.qpos, traj.qpos[row]):
            continue
        mujoco.mj_kinematics(model, sim)
        _set_recorded(model, rec, traj, row)
        rec.mocap_pos[:], rec.mocap_quat[:] = sim.mocap_pos, sim.mocap_quat  # compare bodies, not mocap inputs
        mujoco.mj_kinematics(model, rec)
        diverged = _first_diverged_body(sim, rec, tolerance_m, tolerance_rad)
        if diverged is not None:
            body, err_m, err_rad = diverged
            frame = int(np.searchsorted(source.rows, row))
            raise ReplayDivergenceError(int(traj.tick[row]), frame, model.body(body).name, err_m, err_rad)


# --- rendering -----------------------------------------------------------------------------------------------


def default_render_threads() -> int:
    """Kinematic replay makes frames independent, so they render in parallel: one thread per core (Mesa's
    llvmpipe rasterises on many threads but processes vertices on one, and these scenes are vertex-bound)."""
    return max(1, min(os.cpu_count() or 1, 8))


class Scene:
    """The render side of one replay, shared by the render threads: a visual copy of the model (render preset,
    randomisation) and each camera bound to it (with its randomised jitter)."""

    def __init__(self, model: mujoco.MjModel, config: ReplayConfig) -> None:
        width = max(c.width for c in config.cameras)
        height = max(c.height for c in config.cameras)
        self.quality = preset(config.quality)
        self.model = render_model(model, self.quality, (width, height))
        if config.randomization is not None:
            randomize_model(self.model, config.randomization)
        self.rigs: list[CameraRig] = []
        for spec in config.cameras:
            jitter = camera_jitter(config.randomization, spec.name) if config.randomization else None
            self.rigs.append(resolve(spec, self.model, jitter))
        self.modalities = config.modalities
        # A multisampled buffer resolves colour but not depth, and would blend geom ids (drawn as colours) along
        # edges: a multisampled preset reads depth and segmentation from a copy without multisampling.
        self.plain_model = self.model
        if self.quality.offsamples and {"depth", "segmentation"} & set(self.modalities):
            self.plain_model = copy.copy(self.model)
            self.plain_model.vis.quality.offsamples = 0


class SceneView:
    """What one thread renders with: its own MjData and one renderer per image size (GL contexts are used by
    the thread that made them)."""

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self.data = mujoco.MjData(scene.model)
        self.renderers: dict[tuple[int, int, bool], FrameRenderer] = {}

    def renderer(self, width: int, height: int, plain: bool = False) -> FrameRenderer:
        model = self.scene.plain_model if plain else self.scene.model
        key = (width, height, model is not self.scene.model)
        if key not in self.renderers:
            self.renderers[key] = FrameRenderer(model, width, height, self.scene.quality)
        return self.renderers[key]

    def set_state(self, traj: Trajectory, row: int) -> None:
        _set_recorded(self.scene.model, self.data, traj, row)
        mujoco.mj_kinematics(self.scene.model, self.data)
        mujoco.mj_camlight(self.scene.model, self.data)

    def render(self, rig: CameraRig) -> tuple[Float64, Float64, Images]:
        """Camera position, rotation and images of the current state."""
        pos, mat = rig.pose(self.data)
        width, height = rig.spec.width, rig.spec.height
        renderer = self.renderer(width, height)
        renderer.set_scene(self.data, pos, mat, rig.fovy)
        rgb, depth, seg = (m in self.scene.modalities for m in ("rgb", "depth", "segmentation"))
        if self.scene.plain_model is self.scene.model:
            images = renderer.render(rgb=rgb, depth=depth, segmentation=seg)
        else:
            images = renderer.render(rgb=rgb, depth=False, segmentation=False) if rgb else Images()
            plain = self.renderer(width, height, plain=True)
            plain.set_scene(self.data, pos, mat, rig.fovy)
            exact = plain.render(rgb=False, depth=depth, segmentation=seg)
            images.depth, images.segmentation = exact.depth, exact.segmentation
        return pos.copy(), mat.copy(), images

    def close(self) -> None:
        for renderer in self.renderers.values():
            renderer.close()
        self.renderers.clear()


@dataclass(frozen=True)
class Frame:
    """One output frame as it is rendered (for streaming consumers): camera name -> pose and images."""

    index: int
    row: int
    cameras: dict[str, tuple[Float64, Float64, Images]]


def iter_frames(source: Source, scene: Scene) -> Iterator[Frame]:
    """The frames in order, rendered on the calling thread (replay_episode renders on several)."""
    view = SceneView(scene)
    try:
        for k, row in enumerate(source.rows):
            view.set_state(source.traj, int(row))
            yield Frame(k, int(row), {rig.spec.name: view.render(rig) for rig in scene.rigs})
    finally:
        view.close()


@dataclass
class _CameraBuffers:
    rig: CameraRig
    position: Float64
    quaternion: Float64
    arrays: dict[str, np.ndarray[Any, Any]]

    @classmethod
    def allocate(cls, rig: CameraRig, n: int, modalities: tuple[str, ...]) -> _CameraBuffers:
        h, w = rig.spec.height, rig.spec.width
        shapes = {"rgb": (n, h, w, 3), "depth": (n, h, w), "segmentation": (n, h, w)}
        dtypes = {"rgb": np.uint8, "depth": np.float32, "segmentation": np.int32}
        arrays = {m: np.empty(shapes[m], dtype=dtypes[m]) for m in modalities}
        return cls(rig, np.empty((n, 3)), np.empty((n, 4)), arrays)

    def store(self, k: int, pos: Float64, mat: Float64, images: Images) -> None:
        self.position[k] = pos
        self.quaternion[k] = mat_to_quat(mat)
        for modality, array in self.arrays.items():
            array[k] = getattr(images, modality)


def render_frames(
    source: Source, scene: Scene, threads: int, progress: Progress | None = None
) -> dict[str, _CameraBuffers]:
    """Render every output frame into preallocated arrays, contiguous chunks of frames per thread. Each frame
    depends only on its recorded state, so the pixels do not depend on the number of threads."""
    n = len(source.rows)
    buffers = {rig.spec.name: _CameraBuffers.allocate(rig, n, scene.modalities) for rig in scene.rigs}
    threads = max(1, min(threads, n))
    bounds = np.linspace(0, n, threads + 1).astype(int)
    events: queue.SimpleQueue[int | BaseException | None] = queue.SimpleQueue()
    stop = threading.Event()

    def work(frames: range) -> None:
        view = None
        try:
            view = SceneView(scene)
            for k in frames:
                if stop.is_set():
                    return
                view.set_state(source.traj, int(source.rows[k]))
                for rig in scene.rigs:
                    buffers[rig.spec.name].store(k, *view.render(rig))
                events.put(k)
        except BaseException as exc:  # handed to the calling thread, which raises it
            events.put(exc)
        finally:
            if view is not None:
                view.close()
            events.put(None)

    workers = [
        threading.Thread(target=work, args=(range(bounds[i], bounds[i + 1]),), name=f"replay-render-{i}", daemon=True)
        for i in range(threads)
    ]
    for worker in workers:
        worker.start()
    done, finished, error = 0, 0, None
    try:
        while finished < len(workers):
            event = events.get()
            if event is None:
                finished += 1
            elif isinstance(event, BaseException):
                error = error or event
                stop.set()
            else:
                done += 1
                if progress is not None:
                    progress(done, n)
    finally:
        stop.set()
        for worker in workers:
            worker.join()
    if error is not None:
        raise error
    return buffers


def replay_episode(path: Path, config: ReplayConfig, *, progress: Progress | None = None) -> EpisodeData:
    """Replay, verify and render one trajectory file at the config's rate and cameras."""
    return replay_source(load(path, config.fps), config, progress=progress)


def replay_source(source: Source, config: ReplayConfig, *, progress: Progress | None = None) -> EpisodeData:
    """replay_episode on a loaded trajectory (its rows must be those of config.fps)."""
    if config.verify:
        verify(source, config.tolerance_m, config.tolerance_rad)
    scene = Scene(source.model, config)
    threads = config.render_threads or default_render_threads()
    buffers = render_frames(source, scene, threads, progress)
    near, far = clip_planes(scene.model)
    cameras = {
        name: CameraFrames(
            name=name,
            intrinsics=intrinsics(b.rig.spec.width, b.rig.spec.height, b.rig.fovy, near, far),
            position=b.position,
            quaternion=b.quaternion,
            rgb=b.arrays.get("rgb"),
            depth=b.arrays.get("depth"),
            segmentation=b.arrays.get("segmentation"),
        )
        for name, b in buffers.items()
    }
    return episode_data(source, cameras)


# --- the episode's arrays ------------------------------------------------------------------------------------


def _gripper_opening(values: Float64, robot: RobotDescription) -> Float64:
    span = robot.gripper_open - robot.gripper_closed
    return np.clip((values.mean(axis=1) - robot.gripper_closed) / span, 0.0, 1.0)


def _robot_joints(model: mujoco.MjModel, robot: RobotDescription) -> list[int]:
    """Hinge and slide joints of the robot's body tree."""
    root = int(model.body_rootid[model.jnt_bodyid[model.joint(robot.arm_joints[0]).id]])
    slide_hinge = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    return [
        j
        for j in range(model.njnt)
        if int(model.jnt_type[j]) in slide_hinge and int(model.body_rootid[model.jnt_bodyid[j]]) == root
    ]


def _kinematic_arrays(source: Source) -> tuple[Float64, Float64]:
    """End-effector poses (T, 7) and body poses (T, nbody - 1, 7) of the output frames."""
    model, traj = source.model, source.traj
    data = mujoco.MjData(model)
    site = source.index.ee_site
    n = len(source.rows)
    ee = np.empty((n, 7))
    bodies = np.empty((n, model.nbody - 1, 7))
    for k, row in enumerate(source.rows):
        _set_recorded(model, data, traj, int(row))
        mujoco.mj_kinematics(model, data)
        ee[k, :3] = data.site_xpos[site]
        ee[k, 3:] = mat_to_quat(data.site_xmat[site].reshape(3, 3))
        bodies[k, :, :3] = data.xpos[1:]
        bodies[k, :, 3:] = data.xquat[1:]
    return ee, bodies


def episode_data(source: Source, cameras: dict[str, CameraFrames]) -> EpisodeData:
    traj, model, index, robot, rows = source.traj, source.model, source.index, source.robot, source.rows
    header = traj.header
    last = len(traj) - 1
    # The action of a frame is the command that follows its observation: the targets applied in the next tick
    # (the recorded ctrl of a tick is the one that produced that tick's state).
    action_rows = np.minimum(rows + 1, last)
    qpos, ctrl = traj.qpos[rows], traj.ctrl[action_rows]
    state = np.column_stack([qpos[:, index.arm_qpos], _gripper_opening(qpos[:, index.gripper_qpos], robot)])
    action = np.column_stack([ctrl[:, index.arm_ctrl], _gripper_opening(ctrl[:, index.gripper_ctrl], robot)])
    status_of = {int(s.tick): s for s in traj.statuses}
    statuses = [status_of.get(int(traj.tick[r])) for r in rows]
    phase = np.array([s.phase if s is not None else 0 for s in statuses], dtype=np.int32)
    success_now = np.array([bool(s.success) if s is not None else False for s in statuses])
    reward = np.maximum.accumulate(success_now).astype(np.float32) if len(rows) else np.zeros(0, np.float32)
    joints = _robot_joints(model, robot)
    ee_pose, body_pose = _kinematic_arrays(source)
    outcome = traj.effective_outcome
    return EpisodeData(
        episode_id=header.episode_id,
        campaign_id=header.campaign_id,
        operator_id=header.operator_id,
        robot=header.robot,
        task=header.task,
        instruction=instruction(header.task),
        control_mode=header.control_mode,
        seed=header.seed,
        success=outcome.success,
        interrupted=traj.interrupted,
        fps=source.fps,
        source_hz=header.tick_hz,
        timestamps=np.arange(len(rows), dtype=np.float64) / source.fps,
        source_ticks=traj.tick[rows].astype(np.int64),
        state=state.astype(np.float32),
        action=action.astype(np.float32),
        state_names=(*robot.arm_joints, "gripper"),
        qpos=qpos.copy(),
        qvel=traj.qvel[rows].copy(),
        phase=phase,
        reward=reward,
        ee_pose=ee_pose,
        body_names=tuple(model.body(b).name for b in range(1, model.nbody)),
        body_pose=body_pose,
        joint_names=tuple(model.joint(j).name for j in joints),
        joint_position=qpos[:, [int(model.jnt_qposadr[j]) for j in joints]].copy(),
        joint_velocity=traj.qvel[rows][:, [int(model.jnt_dofadr[j]) for j in joints]].copy(),
        model_xml=traj.model_xml,
        header=dataclasses.asdict(header),
        cameras=cameras,
    )
