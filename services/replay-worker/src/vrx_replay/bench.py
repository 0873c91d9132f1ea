"""Benchmark of the replay pipeline against the bare MuJoCo renderer on the same scene, camera, size and states.

Input: one episode made by the scripted operators into a temporary folder. Baseline (``raw_render_fps``): a bare
``mujoco.Renderer`` on the same render model (same preset), rendering each output frame's state from the same
camera as RGB and then depth, the way that class offers them (two passes). Pipeline (``pipeline_fps``): the whole
job a worker runs, from the file: read, verify, kinematic replay, render, then the exporter's encode and write.
The baseline is measured before and after the pipeline and averaged, so a machine whose load changes during the
run (shared CPUs) biases neither side. ``realtime_factor``: episode seconds (frames / fps) exported per second.
A short untimed export runs first (``warmup_s``): a worker process pays the exporter's imports (lerobot pulls
torch), GL context and encoder start-up once, not per episode, so the steady state is what is measured.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import mujoco
import numpy as np

from vrx_replay.cameras import camera_spec, resolve
from vrx_replay.episode import EpisodeData
from vrx_replay.exporters import DatasetSpec, ExportError, exporter_formats, make_exporter
from vrx_replay.pipeline import ReplayConfig, Source, default_render_threads, load, replay_source, verify
from vrx_replay.render import preset, render_model
from vrx_sim.collect import collect

NULL_EXPORTER = "null"


@dataclass(frozen=True)
class ReplayBenchResult:
    task: str
    camera: str
    width: int
    height: int
    fps: float
    quality: str
    exporter: str
    frames: int
    episode_s: float
    raw_render_fps: float  # bare mujoco.Renderer, RGB pass + depth pass, same model, camera, size and states
    pipeline_fps: float  # read + verify + replay + render RGB-D + exporter encode and write
    ratio: float  # pipeline_fps / raw_render_fps
    realtime_factor: float  # episode seconds exported per wall second
    replay_s: float  # read, verify, replay and render
    export_s: float  # the exporter's add_episode + finish
    verify_s: float  # of replay_s: the physics check of every recorded state
    render_threads: int  # the pipeline's (one per core); the baseline is one bare renderer
    warmup_s: float  # the untimed first short export: imports, GL contexts, encoders (a worker's start-up)

    def to_json(self) -> dict[str, object]:
        return {k: round(v, 3) if isinstance(v, float) else v for k, v in asdict(self).items()}


class NullExporter:
    """Consumes episodes without writing (touches every pixel so nothing is skipped): the pipeline alone."""

    format = NULL_EXPORTER

    def __init__(self) -> None:
        self.checksum = 0

    def add_episode(self, episode: EpisodeData, split: str) -> None:
        for cam in episode.cameras.values():
            for array in (cam.rgb, cam.depth, cam.segmentation):
                if array is not None:
                    self.checksum ^= int(np.asarray(array).view(np.uint8).sum())

    def finish(self) -> list[str]:
        return []


def bench_trajectory(out_dir: Path, task: str = "push", seed: int = 0) -> Path:
    """One episode by a scripted operator (controller mode) into out_dir."""
    run = next(collect(task, "controller", 1, seed, out_dir))
    if run.path is None:
        raise RuntimeError("the scripted episode wrote no trajectory")
    return run.path


def raw_render_fps(source: Source, camera: str, width: int, height: int, quality: str, repeats: int = 1) -> float:
    """Bare mujoco.Renderer on the pipeline's render model: per output frame, RGB then depth."""
    q = preset(quality)
    model = render_model(source.model, q, (width, height))
    data = mujoco.MjData(model)
    renderer = mujoco.Renderer(model, height=height, width=width)
    flags = renderer.scene.flags
    flags[mujoco.mjtRndFlag.mjRND_SHADOW] = q.shadows
    flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = q.reflections
    flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = q.skybox
    cam = resolve(camera_spec(camera, width, height), model)
    free = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(model, free)
    traj = source.traj
    states = []
    for row in source.rows:  # the states are set up front: the baseline is the renderer alone
        data.qpos[:] = traj.qpos[row]
        if model.nmocap:
            data.mocap_pos[:] = traj.mocap_pos[row].reshape(-1, 3)
            data.mocap_quat[:] = traj.mocap_quat[row].reshape(-1, 4)
        mujoco.mj_kinematics(model, data)
        mujoco.mj_camlight(model, data)
        states.append(mujoco.MjData(model))
        mujoco.mj_copyData(states[-1], model, data)
    target: int | mujoco.MjvCamera = cam.index if cam.source == "camera" else free
    try:
        renderer.render()  # context warm-up
        start = time.perf_counter()
        for _ in range(repeats):
            for state in states:
                renderer.update_scene(state, camera=target)
                renderer.disable_depth_rendering()
                renderer.render()
                renderer.enable_depth_rendering()
                renderer.render()
        elapsed = time.perf_counter() - start
    finally:
        renderer.close()
    return repeats * len(states) / elapsed


WARMUP_FPS = 1.0


def _export(
    exporter: str, out: Path, spec: DatasetSpec, path: Path, config: ReplayConfig, fps: float
) -> tuple[EpisodeData, float]:
    """The measured job: replay the file, hand the episode to the exporter, finish. Returns the episode and the
    time the replay ended (perf_counter)."""
    episode = replay_source(load(path, fps), dataclasses.replace(config, fps=fps))
    replayed = time.perf_counter()
    sink = (
        NullExporter()
        if exporter == NULL_EXPORTER
        else make_exporter(exporter, out, dataclasses.replace(spec, robot=episode.robot))
    )
    sink.add_episode(episode, "train")
    sink.finish()
    return episode, replayed


def run_replay_bench(
    task: str = "push",
    width: int = 256,
    height: int = 256,
    fps: float = 30.0,
    camera: str = "front",
    exporter: str = "lerobot",
    quality: str = "fast",
    seed: int = 0,
    work_dir: Path | None = None,
    status: Callable[[str], None] | None = None,
    trajectory: Path | None = None,
) -> ReplayBenchResult:
    """The benchmark on one scripted episode of ``task`` (or on ``trajectory`` where given)."""
    say = status or (lambda _msg: None)
    if exporter != NULL_EXPORTER and exporter not in exporter_formats():
        known = ", ".join((*exporter_formats(), NULL_EXPORTER))
        raise ExportError(f"unknown export format {exporter!r}; known formats: {known}")
    with tempfile.TemporaryDirectory(dir=work_dir) as tmp:
        root = Path(tmp)
        if trajectory is None:
            say(f"recording one scripted {task} episode")
            path = bench_trajectory(root / "trajectories", task, seed)
        else:
            path = trajectory
        spec = DatasetSpec(name="bench", robot="", fps=fps, cameras=(camera,), modalities=("rgb", "depth"))
        config = ReplayConfig(cameras=(camera_spec(camera, width, height),), fps=fps, quality=quality)
        say("warm-up: one short export (imports, GL contexts, encoders), as a running worker has them")
        warm_start = time.perf_counter()
        _export(exporter, root / "warmup", dataclasses.replace(spec, fps=WARMUP_FPS), path, config, WARMUP_FPS)
        warmup_s = time.perf_counter() - warm_start
        source = load(path, fps)
        say("bare renderer baseline")
        raw_before = raw_render_fps(source, camera, width, height, quality)
        say("pipeline: replay, render, export")
        start = time.perf_counter()
        episode, replayed = _export(exporter, root / "export", spec, path, config, fps)
        done = time.perf_counter()
        say("bare renderer baseline, again")
        raw_after = raw_render_fps(source, camera, width, height, quality)
        verify_start = time.perf_counter()  # its share of replay_s, timed alone
        verify(source)
        verify_s = time.perf_counter() - verify_start
    frames = len(episode)
    wall = done - start
    raw = 0.5 * (raw_before + raw_after)
    pipeline = frames / wall
    return ReplayBenchResult(
        task=episode.task,
        camera=camera,
        width=width,
        height=height,
        fps=fps,
        quality=quality,
        exporter=exporter,
        frames=frames,
        episode_s=frames / fps,
        raw_render_fps=raw,
        pipeline_fps=pipeline,
        ratio=pipeline / raw,
        realtime_factor=(frames / fps) / wall,
        replay_s=replayed - start,
        export_s=done - replayed,
        verify_s=verify_s,
        render_threads=config.render_threads or default_render_threads(),
        warmup_s=warmup_s,
    )
