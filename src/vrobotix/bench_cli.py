"""`vrobotix bench ...`: each benchmark measures its own baseline in the same run and ends with one JSON line."""

from __future__ import annotations

from typing import Annotated

import typer

from vrobotix import api_cli, replay_cli, up_cli
from vrobotix.output import console, print_json_line

bench = typer.Typer(help="Benchmarks; each prints one JSON object as its last line.", no_args_is_help=True)


@bench.command("sim")
def sim(
    task: Annotated[str, typer.Option(help="Task scene (stack: Panda + table + 6 cubes).")] = "stack",
    mode: Annotated[str, typer.Option(help="Control modality of the scripted operators.")] = "controller",
    sessions: Annotated[int, typer.Option(min=1, help="Sessions ticked together, as a worker does.")] = 30,
    ticks: Annotated[
        int | None, typer.Option(min=10, help="Measured ticks per session (default: until every episode ends).")
    ] = None,
    substeps: Annotated[
        int | None, typer.Option(min=1, max=50, help="Physics steps a tick (default: VRX_SIM_SUBSTEPS, else 4).")
    ] = None,
    paced: Annotated[
        bool,
        typer.Option(
            help="Tick on the tick rate's grid and sleep between rounds, as a worker does (its caches go cold): "
            "the simulation's cost on a worker's core, not on one ticking back to back."
        ),
    ] = False,
) -> None:
    """Full session tick (mapping + IK + physics + task + recording) against bare mj_step of the same scene."""
    from vrx_sim.bench import run_sim_bench
    from vrx_sim.scene import PhysicsOptions
    from vrx_sim.settings import SimWorkerSettings

    physics = PhysicsOptions(substeps=substeps) if substeps is not None else SimWorkerSettings().physics
    how = ", paced at the tick rate" if paced else ""
    with console.status(f"ticking {sessions} {task} sessions, then bare MuJoCo on the same states{how}"):
        result = run_sim_bench(task=task, mode=mode, sessions=sessions, ticks=ticks, physics=physics, paced=paced)
    console.print(
        f"session tick {result.session_tick_us:.0f} us (control {result.control_us:.0f}, physics "
        f"{result.physics_us:.0f}, task {result.task_us:.0f}, record {result.record_us:.0f}) vs bare "
        f"{result.raw_tick_us:.0f} us: ratio {result.ratio:.2f} (worst second {result.worst_second_ratio:.2f}), "
        f"{result.sessions_per_core:.1f} sessions per core"
        + (f" (paced: {result.paced_rounds_pct:.0f} % of rounds on their deadline)" if paced else "")
    )
    print_json_line(result.to_json())


bench.command("replay")(replay_cli.bench_replay)
bench.command("load")(up_cli.bench_load)
bench.command("api")(api_cli.bench_api)
