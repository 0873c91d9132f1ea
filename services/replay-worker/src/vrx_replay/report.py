"""Where the replay workers report progress and results: the API (PATCH, with the service token), or only the
logs when no API is configured (the embedded command line)."""

from __future__ import annotations

import logging
import time
from typing import Any

import httpx

from vrx_replay.settings import ReplaySettings

log = logging.getLogger("vrx_replay.report")


class ReportError(Exception):
    """The API could not be told."""


class ApiRefusedError(ReportError):
    """The API answered the report with a 4xx: a bug or a stale job, not retried."""


class ApiUnreachableError(ReportError, ConnectionError):
    """The API is down or answered 5xx: the task is retried later (it is an OSError)."""


class Reporter:
    def __init__(self, api_url: str = "", token: str = "", *, attempts: int = 4, timeout_s: float = 10.0) -> None:
        self.api_url = api_url.rstrip("/")
        self.token = token
        self.attempts = attempts
        self.timeout_s = timeout_s

    @classmethod
    def from_settings(cls, settings: ReplaySettings) -> Reporter:
        return cls(settings.api_url, settings.service_token)

    def export(self, export_id: str, **fields: Any) -> None:
        self._patch(f"/api/v1/exports/{export_id}", fields, what=f"export {export_id}")

    def trajectory(self, trajectory_id: str, **fields: Any) -> None:
        self._patch(f"/api/v1/trajectories/{trajectory_id}", fields, what=f"trajectory {trajectory_id}")

    def _patch(self, path: str, body: dict[str, Any], *, what: str) -> None:
        log.info("report", extra={"what": what, **{k: v for k, v in body.items() if k != "files"}})
        if not self.api_url:
            return
        headers = {"Authorization": f"Bearer {self.token}"}
        error = ""
        for attempt in range(self.attempts):
            try:
                reply = httpx.patch(self.api_url + path, json=body, headers=headers, timeout=self.timeout_s)
            except httpx.HTTPError as exc:
                error = f"{type(exc).__name__}: {exc}"
            else:
                if reply.status_code < 300:
                    return
                if reply.status_code < 500 and reply.status_code != 429:
                    detail = f"{reply.status_code} {reply.text[:300]}"
                    raise ApiRefusedError(f"the API refused the report on {what}: {detail}")
                error = f"{reply.status_code} {reply.text[:300]}"
            time.sleep(min(0.5 * 2**attempt, 5.0))
        raise ApiUnreachableError(f"could not report on {what} to {self.api_url}: {error}")
