"""The `vrobotix` command line: one entry point for every service's user-facing jobs."""

from __future__ import annotations

import typer

from vrobotix import api_cli, bench_cli, export_cli, replay_cli, sim_cli, up_cli

app = typer.Typer(
    name="vrobotix",
    help="Crowd teleoperation of simulated robots, turned into datasets and policies.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.command("collect")(sim_cli.collect)
app.command("report")(sim_cli.report)
app.command("demo")(sim_cli.demo)
app.command("replay")(replay_cli.replay)
app.command("export")(export_cli.export)
app.command("up")(up_cli.up)
app.command("api")(api_cli.serve_api)
app.add_typer(bench_cli.bench, name="bench")
