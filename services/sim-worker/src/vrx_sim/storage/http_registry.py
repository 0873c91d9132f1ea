"""The trajectory registry over HTTP: ``POST /api/v1/trajectories`` of the API, with a service token.

Answers map onto the registry contract (vrx_sim.storage.registry): 201 -> True (new), 200 -> False (already
registered with the same content), 409 -> RegistrationConflictError (never retried), connection errors,
timeouts and 5xx -> UnavailableError (the uploader retries with back-off). Anything else (401/403: a wrong
token, 422: a record the API refuses) is a RegistryError naming the status and the API's detail; the uploader
retries it too, so a fixed configuration resumes without losing the spool.
"""

from __future__ import annotations

from types import TracebackType
from typing import Any

import httpx

from vrx_sim.storage.layout import TrajectoryRecord
from vrx_sim.storage.registry import RegistrationConflictError, RegistryError, UnavailableError

REGISTER_PATH = "/api/v1/trajectories"


class HttpRegistry:
    def __init__(self, base_url: str, token: str, *, timeout_s: float = 10.0, client: httpx.Client | None = None):
        if not token:
            raise ValueError("HttpRegistry needs a service token (VRX_API_SERVICE_TOKEN of the API)")
        self.base_url = base_url.rstrip("/")
        self._client = client or httpx.Client(base_url=self.base_url, timeout=timeout_s)
        self._headers = {"Authorization": f"Bearer {token}"}

    def register(self, record: TrajectoryRecord) -> bool:
        try:
            reply = self._client.post(REGISTER_PATH, json=record.to_dict(), headers=self._headers)
        except httpx.TransportError as exc:  # connect errors, timeouts, broken connections
            raise UnavailableError(f"registry {self.base_url}: {type(exc).__name__}: {exc}") from exc
        if reply.status_code == 201:
            return True
        if reply.status_code == 200:
            return False
        detail = _detail(reply)
        if reply.status_code == 409:
            raise RegistrationConflictError(f"registry {self.base_url}: {detail}", record.episode_id, record.sha256)
        if reply.status_code >= 500:
            raise UnavailableError(f"registry {self.base_url} answered {reply.status_code}: {detail}")
        raise RegistryError(
            f"registry {self.base_url} refused episode {record.episode_id} with {reply.status_code}: {detail}"
        )

    def close(self) -> None:
        self._client.close()

    def __enter__(self) -> HttpRegistry:
        return self

    def __exit__(self, *exc: type[BaseException] | BaseException | TracebackType | None) -> None:
        self.close()


def _detail(reply: httpx.Response) -> Any:
    try:
        return reply.json().get("detail", reply.text)
    except ValueError:
        return reply.text[:500]
