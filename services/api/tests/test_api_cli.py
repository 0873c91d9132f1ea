"""The CLI functions: `bench api` ends with its JSON line (a small run on real PostgreSQL and Redis), and
`api serve` refuses to start without secrets outside development mode."""

from __future__ import annotations

import json

import pytest
import typer
from typer.testing import CliRunner

from vrobotix.api_cli import bench_api, serve_api


def _app() -> typer.Typer:
    app = typer.Typer()
    app.command("bench-api")(bench_api)
    app.command("serve")(serve_api)
    return app


def test_bench_api_prints_one_json_line() -> None:
    result = CliRunner().invoke(
        _app(),
        ["bench-api", "--rows", "2000", "--registrations", "40", "--list-requests", "20", "--dashboard-requests", "5"],
    )
    assert result.exit_code == 0, result.output
    line = json.loads(result.stdout.strip().splitlines()[-1])
    assert line["rows"] == 2000 and line["registrations"] == 40
    assert line["registrations_per_s"] > 0
    assert 0 < line["list_baseline_p50_ms"] <= line["list_p99_ms"]
    assert line["dashboard_p99_ms"] >= line["dashboard_p50_ms"] > 0


def test_serve_refuses_without_secrets(monkeypatch: pytest.MonkeyPatch) -> None:
    for var in ("VRX_API_ADMIN_TOKEN", "VRX_API_SERVICE_TOKEN", "VRX_API_DEV_MODE"):
        monkeypatch.delenv(var, raising=False)
    result = CliRunner().invoke(_app(), ["serve", "--port", "1"])
    assert result.exit_code == 2
    assert "VRX_API_ADMIN_TOKEN is not set" in result.output
