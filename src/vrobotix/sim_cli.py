"""Commands of the simulation core: collect demonstrations with scripted operators, report their metrics."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.progress import Progress

from vrobotix.output import console, print_json_line, progress

if TYPE_CHECKING:
    from vrx_sim.metrics import MetricsSummary
    from vrx_sim.world import World


class TaskName(StrEnum):
    push = "push"
    place = "place"
    stack = "stack"


class Modality(StrEnum):
    controller = "controller"
    posture = "posture"


def _fail(message: str) -> typer.Exit:
    console.print(f"[red]error:[/red] {message}")
    return typer.Exit(code=2)


def _collect_cell(
    bar: Progress, task: str, mode: str, episodes: int, seed: int, out: Path, world: World
) -> MetricsSummary:
    """Record one (task, mode) cell with a progress bar, each episode's metrics read back from its file."""
    from vrx_sim.collect import collect as run_collect
    from vrx_sim.metrics import episode_metrics, summarize
    from vrx_sim.recording import read_trajectory

    job = bar.add_task(f"{task}/{mode}", total=episodes, status="")
    metrics = []
    for run in run_collect(task, mode, episodes, seed, out, world=world):
        assert run.path is not None
        metrics.append(episode_metrics(read_trajectory(run.path)))
        bar.update(job, advance=1, status=f"{sum(m.success for m in metrics)}/{len(metrics)} succeeded")
    return summarize(metrics)


def collect(
    task: Annotated[TaskName, typer.Option(help="The paper's task: push, place or stack.")],
    mode: Annotated[Modality, typer.Option(help="Operator modality: handheld controllers or body posture.")],
    episodes: Annotated[int, typer.Option(min=1, help="How many episodes to record.")] = 10,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the first episode; episode i uses seed + i.")] = 0,
    out: Annotated[
        Path | None,
        typer.Option(help="Folder for the trajectories (MCAP, one per episode); default from VRX_SIM_DATA_DIR."),
    ] = None,
    robot: Annotated[
        str | None,
        typer.Option(
            help="Robot description: a name (vrx_sim/robots/descriptions) or the path of a description TOML; "
            "default VRX_SIM_ROBOT."
        ),
    ] = None,
    json_line: Annotated[bool, typer.Option("--json", help="End with one JSON line of the summary.")] = False,
) -> None:
    """Record EPISODES demonstrations by scripted operators and print the paper's metrics table."""
    from vrx_sim.errors import VrxSimError
    from vrx_sim.metrics import report_table
    from vrx_sim.settings import SimWorkerSettings
    from vrx_sim.world import shared_world

    settings = SimWorkerSettings()
    robot = robot or settings.robot
    out = out or settings.trajectory_dir / f"{task.value}_{mode.value}"
    try:
        world = shared_world(robot, task.value, settings.physics)
    except VrxSimError as exc:
        raise _fail(str(exc)) from exc
    out.mkdir(parents=True, exist_ok=True)
    with progress() as bar:
        summary = _collect_cell(bar, task.value, mode.value, episodes, seed, out, world)
    console.print(report_table([summary], title=f"{robot}: {episodes} episodes in {out}"))
    if json_line:
        print_json_line(summary.to_json())


def report(
    folder: Annotated[Path, typer.Argument(help="A folder of trajectories (searched recursively).")],
    json_line: Annotated[
        bool,
        typer.Option(
            "--json",
            help="End with one JSON line per (task, mode), with the fields of collect's; where the folder holds "
            "trajectories of several robots, one per (robot, task, mode), each with a leading robot field.",
        ),
    ] = False,
) -> None:
    """Recompute the metrics table from recorded trajectories (robots, tasks and modes never pooled)."""
    from vrx_sim.metrics import EpisodeMetrics, episode_metrics, report_table, several_robots, summarize
    from vrx_sim.recording import TrajectoryError, read_trajectory

    files = sorted(folder.rglob("*.mcap"))
    if not files:
        raise _fail(f"no .mcap trajectories under {folder}")
    groups: dict[tuple[str, str, str], list[EpisodeMetrics]] = {}
    with progress() as bar:
        job = bar.add_task("reading", total=len(files), status="")
        for path in files:
            try:
                m = episode_metrics(read_trajectory(path))
            except (TrajectoryError, ValueError) as exc:
                console.print(f"[yellow]skipped[/yellow] {path}: {exc}")
            else:
                groups.setdefault((m.robot, m.task, m.mode), []).append(m)
            bar.update(job, advance=1)
    summaries = [summarize(ms) for _, ms in sorted(groups.items())]
    console.print(report_table(summaries, title=f"{len(files)} trajectories in {folder}"))
    several = several_robots(summaries)
    if json_line:
        for s in summaries:
            print_json_line({"robot": s.robot, **s.to_json()} if several else s.to_json())


def demo(
    episodes: Annotated[int, typer.Option(min=1, help="Episodes per task and modality.")] = 10,
    out: Annotated[Path, typer.Option(help="Folder for the trajectories.")] = Path("data/demo"),
    seed: Annotated[int, typer.Option(min=0)] = 0,
) -> None:
    """The main job on one machine: collect every task with both modalities, then print the paper's table."""
    from vrx_sim.metrics import report_table
    from vrx_sim.settings import SimWorkerSettings
    from vrx_sim.world import shared_world

    physics = SimWorkerSettings().physics
    cells = [(t.value, m.value) for m in Modality for t in TaskName]
    with progress() as bar:
        summaries = [
            _collect_cell(bar, task, mode, episodes, seed, out / f"{task}_{mode}", shared_world("panda", task, physics))
            for task, mode in cells
        ]
    console.print(report_table(summaries, title=f"VRobotix demo: {episodes} scripted episodes per cell, in {out}"))
    for s in summaries:
        print_json_line(s.to_json())
