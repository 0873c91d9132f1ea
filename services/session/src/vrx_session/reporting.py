"""What the session service tells the API (when it has one, VRX_SESSION_AUTH_URL): each session's assignment and
end, and every few seconds the load of each live worker, for the dashboard's live view.

Reports leave the hot path through a queue drained by one thread; a report the API cannot take is logged and
dropped: the API's view of live sessions is advisory, the session itself never waits on it.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from typing import Any

import httpx

from vrx.v1 import worker_pb2

log = logging.getLogger("vrx_session.reporting")

Report = tuple[str, str, dict[str, Any]]  # method, path, JSON body


class ApiReporter:
    def __init__(
        self,
        api_url: str,
        token: str,
        loads: Callable[[], list[worker_pb2.WorkerLoad]],
        *,
        interval_s: float = 5.0,
    ) -> None:
        self._client = httpx.Client(
            base_url=api_url.rstrip("/"), headers={"Authorization": f"Bearer {token}"}, timeout=5.0
        )
        self._loads = loads
        self._interval_s = interval_s
        self._queue: queue.Queue[Report | None] = queue.Queue(maxsize=10_000)  # None: stop
        self._stop = threading.Event()
        self._sender = threading.Thread(target=self._send_loop, name="vrx-api-reports", daemon=True)
        self._beat = threading.Thread(target=self._heartbeat_loop, name="vrx-api-heartbeat", daemon=True)

    def start(self) -> None:
        self._sender.start()
        self._beat.start()

    def close(self) -> None:
        self._stop.set()
        self._queue.put(None)
        self._sender.join(5.0)
        self._beat.join(5.0)
        self._client.close()

    # ---- what the service reports -------------------------------------------------------------------------
    def session_opened(self, session_id: str, operator_id: str, campaign_id: str, worker_id: str) -> None:
        body = {"id": session_id, "operator_id": operator_id, "worker_id": worker_id, "state": "active"}
        if campaign_id:
            body["campaign_id"] = campaign_id
        self._put(("POST", "/api/v1/sessions", body))

    def session_state(self, session_id: str, state: str) -> None:
        """state: ended (the operator left), lost (its worker died; a new session replaces it)."""
        self._put(("PATCH", f"/api/v1/sessions/{session_id}", {"state": state}))

    # ---- threads -------------------------------------------------------------------------------------------
    def _put(self, item: Report) -> None:
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            log.warning("API report queue full: report dropped", extra={"path": item[1]})

    def _send(self, method: str, path: str, body: dict[str, Any]) -> None:
        try:
            reply = self._client.request(method, path, json=body)
        except httpx.HTTPError as exc:
            log.warning("API report failed", extra={"path": path, "error": str(exc)})
            return
        if reply.status_code >= 300:
            log.warning("API refused a report", extra={"path": path, "status": reply.status_code})

    def _send_loop(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            self._send(*item)

    def _heartbeat_loop(self) -> None:
        while not self._stop.wait(self._interval_s):
            try:
                loads = self._loads()
            except Exception:
                log.warning("worker loads unavailable", exc_info=True)
                continue
            for load in loads:
                body = {
                    "robots": sorted({scene.split("/")[0] for scene in load.scenes}),
                    "scenes": list(load.scenes),
                    "sessions": load.sessions,
                    "capacity": load.capacity,
                    "tick_stats": {
                        "tick_rate_hz": round(load.tick_rate_hz, 3),
                        "late_ticks_pct": round(load.late_ticks_pct, 3),
                        "draining": load.draining,
                    },
                }
                self._send("PUT", f"/api/v1/workers/{load.worker_id}", body)
