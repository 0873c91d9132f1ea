"""Every route fuzzed from the OpenAPI schema (schemathesis) against a real uvicorn server on PostgreSQL:
whatever the input (valid, malformed, out of range, odd characters), the answer is never a server error.

One database serves the whole fuzz run, so data created by one operation (campaigns, trajectories) can be hit
by the next ones. Each case runs as the admin and, where the admin is refused, as the service.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error

from vrx_api.app import create_app
from vrx_api.server import running_server
from vrx_api.testing import ADMIN, SERVICE, postgres_database, settings_for

# The schema the server serves, read from the app without a database (the routes do not depend on one).
_schema_app = create_app(
    settings_for("postgresql+psycopg://unused/unused", Path("/nonexistent"), store_url="memory://")
)
schema = schemathesis.openapi.from_dict(_schema_app.openapi())


@pytest.fixture(scope="module")
def base_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    data_dir: Path = tmp_path_factory.mktemp("fuzz")
    with postgres_database("vrx_test_fuzz") as url:
        app = create_app(settings_for(url, data_dir), sender=lambda name, payload: None)
        with running_server(app) as served:
            yield served


@schema.parametrize()
@settings(max_examples=12, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_server_errors(case: schemathesis.Case, base_url: str) -> None:
    response = case.call(base_url=base_url, headers=ADMIN)
    if response.status_code == 403:
        response = case.call(base_url=base_url, headers=SERVICE)
    case.validate_response(response, checks=[not_a_server_error])
