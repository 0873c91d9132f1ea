"""`vrobotix bench api` and `vrobotix api serve`: the API's benchmark (one JSON line) and the API server."""

from __future__ import annotations

from typing import Annotated

import typer

from vrobotix.output import console, print_json_line


def bench_api(
    rows: Annotated[int, typer.Option(min=1000, help="Trajectories in the table for the list and stats phases.")] = (
        100_000
    ),
    registrations: Annotated[int, typer.Option(min=10, help="Registrations POSTed over HTTP.")] = 1000,
    clients: Annotated[int, typer.Option(min=1, help="Concurrent registering clients (sim-workers).")] = 4,
    list_requests: Annotated[int, typer.Option(min=10, help="Timed GETs of a page of 50 trajectories.")] = 200,
    dashboard_requests: Annotated[int, typer.Option(min=5, help="Timed GETs of /api/v1/stats.")] = 30,
    broker_url: Annotated[str, typer.Option(help="Broker of the verification tasks (nobody consumes them).")] = (
        "redis://127.0.0.1:6379/15"
    ),
) -> None:
    """Registrations/s, a filtered page and the dashboard summary on PostgreSQL, each against bare SQL."""
    from vrx_api.bench import run_api_bench

    with console.status(f"{registrations} registrations, then {rows} rows: pages and stats vs bare SQL"):
        result = run_api_bench(
            rows=rows, registrations=registrations, clients=clients, list_requests=list_requests,
            dashboard_requests=dashboard_requests, broker_url=broker_url,
        )  # fmt: skip
    console.print(
        f"{result.registrations_per_s:.0f} registrations/s (p99 {result.registration_p99_ms:.1f} ms); page of 50 "
        f"p99 {result.list_p99_ms:.1f} ms (bare SQL {result.list_baseline_p99_ms:.1f} ms); stats p99 "
        f"{result.dashboard_p99_ms:.1f} ms (bare SQL {result.dashboard_baseline_p99_ms:.1f} ms)"
    )
    print_json_line(result.to_json())


def serve_api(
    host: Annotated[str | None, typer.Option(help="Listen address (default VRX_API_HOST or 127.0.0.1).")] = None,
    port: Annotated[int | None, typer.Option(help="Port (default VRX_API_PORT or 8000).")] = None,
    dev: Annotated[bool, typer.Option(help="Development mode: fixed, documented dev tokens where none is set.")] = (
        False
    ),
) -> None:
    """The API under uvicorn (settings from VRX_API_*; migrates the database to head at start)."""
    import uvicorn

    from vrx_api.app import create_app
    from vrx_api.logs import configure
    from vrx_api.settings import ApiSettings, SettingsError

    overrides: dict[str, object] = {"dev_mode": True} if dev else {}
    if host is not None:
        overrides["host"] = host
    if port is not None:
        overrides["port"] = port
    settings = ApiSettings(**overrides)  # type: ignore[arg-type]
    configure(settings.log_level)
    try:
        app = create_app(settings)
    except SettingsError as exc:
        console.print(f"[red]{exc}")
        raise typer.Exit(2) from exc
    uvicorn.run(app, host=settings.host, port=settings.port, log_config=None, access_log=False)
