"""`vrobotix replay TRAJ ...` and the body of `vrobotix bench replay`: regenerate camera data from a trajectory."""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Annotated

import typer

from vrobotix.output import console, print_json_line, progress

_SIZE = re.compile(r"^(\d+)x(\d+)$")


def _fail(message: str) -> typer.Exit:
    console.print(f"[red]error:[/red] {message}")
    return typer.Exit(2)


def _parse_size(text: str) -> tuple[int, int]:
    match = _SIZE.match(text.strip())
    if not match:
        raise _fail(f"size {text!r} is not WIDTHxHEIGHT (e.g. 256x256)")
    return int(match[1]), int(match[2])


def replay(
    traj: Annotated[Path, typer.Argument(help="A trajectory file (.mcap) recorded by a session.")],
    out: Annotated[Path, typer.Option("--out", help="Folder to write the cameras' files and cameras.json into.")],
    cameras: Annotated[
        str, typer.Option(help="Cameras: scene ones (front, overhead, side) or wrist; NAME@WxH sets one's size.")
    ] = "front,wrist",
    fps: Annotated[float, typer.Option(help="Output rate; each frame is the recorded tick nearest its time.")] = 30.0,
    size: Annotated[str, typer.Option(help="Default image size, WIDTHxHEIGHT.")] = "256x256",
    modalities: Annotated[str, typer.Option(help="Any of rgb, depth, segmentation, comma-separated.")] = "rgb,depth",
    randomize_seed: Annotated[
        int | None, typer.Option(help="Domain randomisation (lights, colours, camera jitter) from this seed.")
    ] = None,
    quality: Annotated[str, typer.Option(help="Render preset: fast (CPU) or high (shadows, multisampling).")] = "fast",
    verify: Annotated[bool, typer.Option(help="Check every recorded state against the physics first.")] = True,
    camera_config: Annotated[
        Path | None, typer.Option(help="JSON file of cameras added by configuration (vrx_replay.cameras).")
    ] = None,
) -> None:
    """Replay a trajectory kinematically and render RGB, metric depth and segmentation from any cameras."""
    from vrx_replay.cameras import camera_config as read_camera_config
    from vrx_replay.cameras import parse_cameras
    from vrx_replay.errors import ReplayError
    from vrx_replay.outputs import write_replay_dir
    from vrx_replay.pipeline import ReplayConfig, load, replay_source
    from vrx_replay.randomize import RandomizationSpec

    start = time.perf_counter()
    try:
        width, height = _parse_size(size)
        wanted = tuple(m.strip() for m in modalities.split(",") if m.strip())
        if not fps > 0:
            raise _fail(f"--fps {fps} is not a positive rate; give frames per second, e.g. 30")
        source = load(traj, fps)
        scene_cameras = [source.model.camera(i).name for i in range(source.model.ncam)]
        configured = {}
        if camera_config is not None:
            if not camera_config.is_file():
                raise _fail(f"{camera_config}: no such camera configuration file")
            configured = read_camera_config(camera_config.read_text())
        specs = parse_cameras(cameras, (width, height), scene_cameras, configured)
        randomization = RandomizationSpec(randomize_seed) if randomize_seed is not None else None
        config = ReplayConfig(
            cameras=specs, fps=fps, modalities=wanted, randomization=randomization, quality=quality, verify=verify
        )
        with progress() as bar:
            task = bar.add_task(f"replay {traj.name}", total=len(source.rows), status="")
            episode = replay_source(source, config, progress=lambda done, _n: bar.update(task, completed=done))
        with console.status(f"writing {out}"):
            files = write_replay_dir(episode, out)
    except ReplayError as exc:
        raise _fail(str(exc)) from None
    elapsed = time.perf_counter() - start
    typer.echo(
        f"replayed {len(episode)} frames ({episode.duration_s:.2f} s at {fps:g} Hz) of {episode.task} episode "
        f"{episode.episode_id[:8]} from {len(specs)} camera(s) [{', '.join(c.name for c in specs)}] "
        f"({', '.join(wanted)}) into {out}: {len(files)} files in {elapsed:.1f} s"
    )


def bench_replay(
    task: Annotated[str, typer.Option(help="Task of the scripted episode that is replayed.")] = "push",
    camera: Annotated[str, typer.Option(help="The one camera rendered.")] = "front",
    size: Annotated[str, typer.Option(help="Image size, WIDTHxHEIGHT.")] = "256x256",
    fps: Annotated[float, typer.Option(help="Output rate.")] = 30.0,
    exporter: Annotated[str, typer.Option(help="Exporter that encodes and writes (null: none).")] = "lerobot",
    quality: Annotated[str, typer.Option(help="Render preset: fast or high.")] = "fast",
) -> None:
    """Replay + render + encode + write against the bare mujoco.Renderer on the same scene, camera and size."""
    from vrx_replay.bench import run_replay_bench
    from vrx_replay.errors import ReplayError
    from vrx_replay.exporters import ExportError

    width, height = _parse_size(size)
    try:
        with console.status("replay benchmark") as status:
            result = run_replay_bench(
                task=task,
                width=width,
                height=height,
                fps=fps,
                camera=camera,
                exporter=exporter,
                quality=quality,
                status=lambda msg: status.update(msg),
            )
    except (ReplayError, ExportError) as exc:
        raise _fail(str(exc)) from None
    console.print(
        f"{result.frames} frames ({result.episode_s:.1f} s) {width}x{height} RGB-D from {camera}: pipeline "
        f"{result.pipeline_fps:.1f} fps vs bare renderer {result.raw_render_fps:.1f} fps (ratio {result.ratio:.2f}),"
        f" {result.realtime_factor:.2f}x real time ({result.exporter} export {result.export_s:.1f} s)"
    )
    print_json_line(result.to_json())
