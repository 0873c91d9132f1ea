"""`vrobotix export`: a folder of trajectories becomes a dataset in the formats asked for, on this machine.

The same code as the queued export (``vrx_replay.export.run_export``), with a local folder as the object store:
``OUT/<format>/...`` plus ``OUT/<format>/MANIFEST.json``, written last. Members are the successful trajectories
of the folder (``--include-failed`` for all), split into train/validation by ``vrx_schemas.tasks.assign_split``.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import Annotated

import typer

from vrobotix.output import console, print_json_line, progress


def _size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise typer.BadParameter(f"{text!r} is not WIDTHxHEIGHT (e.g. 256x256)") from None
    if not (8 <= width <= 4096 and 8 <= height <= 4096):
        raise typer.BadParameter(f"{text!r}: width and height must be within 8..4096")
    return width, height


def _trajectory_files(dataset: Path) -> list[Path]:
    if dataset.is_file():
        return [dataset]
    if not dataset.is_dir():
        raise typer.BadParameter(f"{dataset} is neither a trajectory file nor a folder of them", param_hint="DATASET")
    files = sorted(dataset.rglob("*.mcap"))
    if not files:
        raise typer.BadParameter(f"{dataset} holds no trajectory (*.mcap) files", param_hint="DATASET")
    return files


def export(
    dataset: Annotated[Path, typer.Argument(help="A folder of trajectories (*.mcap, e.g. from `vrobotix collect`).")],
    formats: Annotated[
        str, typer.Option("--format", "-f", help="Comma-separated: lerobot, rlds, hdf5, rosbag.")
    ] = "lerobot",
    out: Annotated[Path | None, typer.Option(help="Output folder; default exports/<dataset folder name>.")] = None,
    cameras: Annotated[str, typer.Option(help="Comma-separated camera names; default: the robot's defaults.")] = "",
    fps: Annotated[float, typer.Option(min=1.0, max=500.0, help="Output frame rate (state and video).")] = 30.0,
    size: Annotated[str, typer.Option(help="Image size WIDTHxHEIGHT of every camera.")] = "256x256",
    validation: Annotated[float, typer.Option(min=0.0, max=1.0, help="Fraction of members in validation.")] = 0.1,
    seed: Annotated[int, typer.Option(help="Seed of the train/validation assignment.")] = 0,
    include_failed: Annotated[bool, typer.Option(help="Export failed and interrupted episodes too.")] = False,
    name: Annotated[str | None, typer.Option(help="Dataset name; default the folder name.")] = None,
) -> None:
    """Replay trajectories into RGB-D and write them as LeRobot, RLDS, robomimic HDF5 and/or ROS 2 bag datasets."""
    from vrx_replay.cameras import CameraError
    from vrx_replay.errors import ReplayError
    from vrx_replay.export import ExportProgress, ExportRequest, Member, export_cameras, run_export
    from vrx_replay.exporters import ExportError
    from vrx_replay.pipeline import ReplayConfig
    from vrx_schemas.tasks import assign_split
    from vrx_sim.recording import TrajectoryError, read_outline
    from vrx_sim.storage.store import open_store

    width, height = _size(size)
    files = _trajectory_files(dataset)
    dataset_name = name or (dataset.stem if dataset.is_file() else dataset.resolve().name)
    out_dir = (out or Path("exports") / dataset_name).resolve()
    members: list[Member] = []
    skipped = 0
    for path in files:
        # A closed file's summary names its episode and outcome (~1 ms); only files cut short are read whole here.
        # Each member is read whole once, by its replay.
        try:
            header, outcome, _ = read_outline(path)
        except TrajectoryError as exc:
            console.print(f"[yellow]skipping {path}: {exc}[/]")
            skipped += 1
            continue
        if not include_failed and not outcome.success:
            skipped += 1
            continue
        members.append(Member(header.episode_id, path, assign_split(header.episode_id, seed, validation)))
    if not members:
        console.print(f"[red]no episode of {dataset} to export[/] ({skipped} skipped; --include-failed exports all)")
        raise typer.Exit(2)
    try:
        request = ExportRequest(
            name=dataset_name,
            formats=tuple(f.strip() for f in formats.split(",") if f.strip()),
            replay=ReplayConfig(
                cameras=export_cameras([c.strip() for c in cameras.split(",") if c.strip()], width, height), fps=fps
            ),
            export_prefix="",
        )
    except (ExportError, ReplayError, ValueError) as exc:
        console.print(f"[red]{exc}[/]")
        raise typer.Exit(2) from None

    out_dir.mkdir(parents=True, exist_ok=True)
    work_dir = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}-work-", dir=out_dir.parent))
    try:
        with progress() as bar:
            task = bar.add_task("export", total=len(members), status="replaying")

            def report(p: ExportProgress) -> None:
                status = f"{p.stage} {p.detail}".strip()
                bar.update(task, completed=p.members_done, status=status)

            manifests = run_export(request, members, open_store(out_dir.as_uri()), work_dir, progress=report)
    except CameraError as exc:  # a camera the scene does not have: the command line's mistake
        console.print(f"[red]{exc}[/]")
        raise typer.Exit(2) from None
    except (ExportError, ReplayError) as exc:
        console.print(f"[red]export failed: {exc}[/]")
        raise typer.Exit(1) from None
    finally:
        shutil.rmtree(work_dir, ignore_errors=True)
    splits = {s: sum(m.split == s for m in members) for s in ("train", "validation")}
    for fmt, manifest in manifests.items():
        console.print(f"{fmt}: {out_dir / fmt} ({len(manifest.files)} files, {manifest.size_bytes / 1e6:.1f} MB)")
    print_json_line(
        {
            "dataset": dataset_name,
            "out": str(out_dir),
            "episodes": len(members),
            "skipped": skipped,
            "splits": splits,
            "formats": {fmt: {"files": len(m.files), "bytes": m.size_bytes} for fmt, m in manifests.items()},
        }
    )
