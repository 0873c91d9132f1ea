"""Launching the single-machine stack: the session service (in this process on its own event loop thread, or as
a process) and sim-worker processes connected to its embedded router; with the API, also the API server and a
replay worker, all on the embedded defaults of one data folder (SQLite database, local object store, SQLite
queue). Used by `vrobotix up`, the load benchmark through the gateway, and the tests."""

from __future__ import annotations

import asyncio
import json
import os
import secrets
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import httpx

from vrx_session import eventloop
from vrx_session.app import App, build
from vrx_session.auth import TokenVerifier
from vrx_session.settings import SessionSettings


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def port_open(port: int, host: str = "127.0.0.1") -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.5):
            return True
    except OSError:
        return False


def wait_for(what: str, cond: Callable[[], object], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(0.02)


@dataclass
class ServiceThread:
    """The service's App on an event loop of its own thread (embedding, tests, the gateway benchmark)."""

    app: App
    loop: asyncio.AbstractEventLoop
    thread: threading.Thread

    @classmethod
    def start(cls, settings: SessionSettings, verifier: TokenVerifier | None = None) -> ServiceThread:
        app = build(settings, verifier)
        loop = eventloop.new_loop(settings.event_loop)
        thread = threading.Thread(target=loop.run_forever, name="vrx-session-loop", daemon=True)
        thread.start()
        asyncio.run_coroutine_threadsafe(app.start(), loop).result(30.0)
        return cls(app, loop, thread)

    @property
    def url(self) -> str:
        return f"ws://{self.app.settings.host}:{self.app.gateway.port}"

    @property
    def http(self) -> str:
        return f"http://{self.app.settings.host}:{self.app.gateway.port}"

    def stop(self) -> None:
        asyncio.run_coroutine_threadsafe(self.app.stop(), self.loop).result(30.0)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(30.0)


def worker_env(
    endpoint: str, worker_id: str, data_dir: Path, capacity: int, preload: str = "panda/push", **extra: str
) -> dict[str, str]:
    """Environment of a sim-worker process joining the router at endpoint, with its own spool in data_dir."""
    return {
        **os.environ,
        "VRX_ZENOH_MODE": "peer",
        "VRX_ZENOH_CONNECT": endpoint,
        "VRX_ZENOH_LISTEN": "tcp/127.0.0.1:0",
        "VRX_WORKER_WORKER_ID": worker_id,
        "VRX_WORKER_CAPACITY": str(capacity),
        "VRX_WORKER_PRELOAD": preload,
        "VRX_SIM_DATA_DIR": str(data_dir),
        **extra,
    }


def spawn(argv: list[str], env: dict[str, str], log_path: Path | None) -> subprocess.Popen[bytes]:
    """A child process whose output goes to log_path (appended) or nowhere."""
    if log_path is None:
        return subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with log_path.open("ab") as log:
        return subprocess.Popen(argv, env=env, stdout=log, stderr=subprocess.STDOUT)


def spawn_worker(env: dict[str, str], log_path: Path | None = None) -> subprocess.Popen[bytes]:
    return spawn([sys.executable, "-m", "vrx_sim.worker"], env, log_path)


def spawn_service(env: dict[str, str], log_path: Path | None = None) -> subprocess.Popen[bytes]:
    return spawn([sys.executable, "-m", "vrx_session"], env, log_path)


def stack_secrets(path: Path) -> dict[str, str]:
    """The admin and service secrets of an embedded stack: made once, kept in a file only its owner reads."""
    if path.exists():
        data: dict[str, str] = json.loads(path.read_text())
        return data
    data = {"admin": secrets.token_urlsafe(32), "service": secrets.token_urlsafe(32)}
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        json.dump(data, f)
    return data


@dataclass
class UpStack:
    """`vrobotix up`: the session service (embedded router + gateway) and N sim-workers as processes on this
    machine, sharing one object store folder (data_dir/objects); each worker has its own spool and registry
    under data_dir/workers/<id> and a stable id, so a restarted worker recovers its predecessor's spool. A worker
    that exits unexpectedly is restarted."""

    data_dir: Path
    workers: int = 2
    host: str = "127.0.0.1"
    port: int = 8765
    zenoh_port: int = 7447
    capacity: int = 20
    preload: str = "panda/push,panda/place,panda/stack"
    api_port: int | None = None  # with a port: the API and a replay worker too (tokens and registration via the API)

    def __post_init__(self) -> None:
        self.data_dir = self.data_dir.resolve()
        self.service: subprocess.Popen[bytes] | None = None
        self.worker_procs: dict[str, subprocess.Popen[bytes]] = {}
        self.api: subprocess.Popen[bytes] | None = None
        self.replay: subprocess.Popen[bytes] | None = None
        self.restarts = 0
        self.secrets = stack_secrets(self.data_dir / "secrets.json") if self.api_port is not None else {}
        # Each worker's /healthz, /readyz and /metrics (vrx_sim.worker.observe), on a port kept across restarts.
        self.metrics_ports = {wid: free_port() for wid in self.worker_ids()}

    @property
    def api_url(self) -> str:
        return f"http://127.0.0.1:{self.api_port}" if self.api_port is not None else ""

    def api_env(self) -> dict[str, str]:
        from vrx_sim.storage import default_store_url

        return {
            **os.environ,
            "VRX_API_DATA_DIR": str(self.data_dir),
            "VRX_API_STORE_URL": default_store_url(self.data_dir),
            "VRX_API_PORT": str(self.api_port),
            "VRX_API_ADMIN_TOKEN": self.secrets.get("admin", ""),
            "VRX_API_SERVICE_TOKEN": self.secrets.get("service", ""),
        }

    def replay_env(self) -> dict[str, str]:
        return {
            **os.environ,
            "VRX_REPLAY_DATA_DIR": str(self.data_dir),
            "VRX_REPLAY_API_URL": self.api_url,
            "VRX_REPLAY_SERVICE_TOKEN": self.secrets.get("service", ""),
        }

    def _spawn_replay(self) -> subprocess.Popen[bytes]:
        return spawn(
            [sys.executable, "-m", "vrx_replay", "--pool", "solo"], self.replay_env(), self.logs / "replay.log"
        )

    def operator_token(self, name: str) -> str:
        """A token of the operator `name` from the API (made once, then reused while the API accepts it)."""
        path = self.data_dir / "operators.json"
        known: dict[str, str] = json.loads(path.read_text()) if path.exists() else {}
        service = {"Authorization": f"Bearer {self.secrets['service']}"}
        if name in known:
            reply = httpx.post(f"{self.api_url}/api/v1/auth/verify", json={"token": known[name]}, headers=service)
            if reply.status_code == 200:
                return known[name]
        admin = {"Authorization": f"Bearer {self.secrets['admin']}"}
        reply = httpx.post(f"{self.api_url}/api/v1/operators", json={"name": name, "role": "operator"}, headers=admin)
        reply.raise_for_status()
        known[name] = str(reply.json()["token"]["secret"])
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            json.dump(known, f)
        return known[name]

    @property
    def endpoint(self) -> str:
        """Where processes on this machine reach the router (it listens on the gateway's host too, so that
        headsets and load benchmarks elsewhere reach it when that host is not the loopback)."""
        return f"tcp/{self._local_host}:{self.zenoh_port}"

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    @property
    def _local_host(self) -> str:
        """The address processes of this machine use for what listens on `host`."""
        return "127.0.0.1" if self.host in ("0.0.0.0", "127.0.0.1", "localhost") else self.host

    def worker_metrics_urls(self) -> dict[str, str]:
        """Each worker's Prometheus /metrics (its /healthz and /readyz beside it)."""
        return {wid: f"http://{self._local_host}:{port}/metrics" for wid, port in self.metrics_ports.items()}

    @property
    def logs(self) -> Path:
        return self.data_dir / "logs"

    def service_env(self) -> dict[str, str]:
        return {
            **os.environ,
            "VRX_SESSION_HOST": self.host,
            "VRX_SESSION_PORT": str(self.port),
            "VRX_SESSION_ZENOH_LISTEN": f"tcp/{self.host}:{self.zenoh_port}",
            "VRX_SESSION_DATA_DIR": str(self.data_dir / "session"),
            **(
                {"VRX_SESSION_AUTH_URL": self.api_url, "VRX_SESSION_AUTH_SERVICE_TOKEN": self.secrets["service"]}
                if self.api_url
                else {}
            ),
        }

    def worker_ids(self) -> list[str]:
        return [f"up-{i}" for i in range(self.workers)]

    def worker_process_env(self, worker_id: str) -> dict[str, str]:
        """The environment of one of this stack's workers: its own spool, the shared store, its tick phase."""
        from vrx_sim.storage import default_store_url
        from vrx_sim.worker.settings import spread_phase

        return worker_env(
            self.endpoint,
            worker_id,
            self.data_dir / "workers" / worker_id,
            self.capacity,
            self.preload,
            VRX_SIM_STORE_URL=default_store_url(self.data_dir),
            VRX_WORKER_TICK_PHASE=spread_phase(self.worker_ids().index(worker_id), self.workers),
            VRX_WORKER_METRICS_HOST=self.host,
            VRX_WORKER_METRICS_PORT=str(self.metrics_ports[worker_id]),
            **(
                {"VRX_WORKER_API_URL": self.api_url, "VRX_WORKER_SERVICE_TOKEN": self.secrets["service"]}
                if self.api_url
                else {}
            ),
        )

    def _spawn_worker(self, worker_id: str) -> subprocess.Popen[bytes]:
        return spawn_worker(self.worker_process_env(worker_id), self.logs / f"{worker_id}.log")

    def _start_api(self, timeout_s: float) -> None:
        self.api = spawn([sys.executable, "-m", "vrx_api"], self.api_env(), self.logs / "api.log")
        api = self.api

        def ready() -> bool:
            if api.poll() is not None:
                return True
            try:
                return httpx.get(f"{self.api_url}/readyz", timeout=1.0).status_code == 200
            except httpx.HTTPError:
                return False

        wait_for(f"the API on port {self.api_port} (log: {self.logs / 'api.log'})", ready, timeout_s)
        if api.poll() is not None:
            raise RuntimeError(f"the API exited ({api.returncode}): see {self.logs / 'api.log'}")
        self.replay = self._spawn_replay()

    def start(self, timeout_s: float = 60.0) -> None:
        if self.api_port is not None:
            self._start_api(timeout_s)
        self.service = spawn_service(self.service_env(), self.logs / "session.log")
        service = self.service
        wait_for(
            f"the session service on port {self.port} (log: {self.logs / 'session.log'})",
            lambda: service.poll() is not None or port_open(self.port, self.host),
            timeout_s,
        )
        if service.poll() is not None:
            raise RuntimeError(f"the session service exited ({service.returncode}): see {self.logs / 'session.log'}")
        for wid in self.worker_ids():
            self.worker_procs[wid] = self._spawn_worker(wid)

    def supervise(self) -> list[str]:
        """Restart workers that exited; the ids restarted. Raises if the service itself exited."""
        if self.service is not None and self.service.poll() is not None:
            raise RuntimeError(f"the session service exited ({self.service.returncode}): see {self.logs}")
        if self.api is not None and self.api.poll() is not None:
            raise RuntimeError(f"the API exited ({self.api.returncode}): see {self.logs / 'api.log'}")
        restarted = []
        if self.replay is not None and self.replay.poll() is not None:
            self.replay = self._spawn_replay()
            self.restarts += 1
            restarted.append("replay")
        for wid, proc in list(self.worker_procs.items()):
            if proc.poll() is not None:
                self.worker_procs[wid] = self._spawn_worker(wid)
                self.restarts += 1
                restarted.append(wid)
        return restarted

    def stop(self, timeout_s: float = 90.0) -> None:
        """Workers first (they drain and upload), then the service."""
        from vrx_sim.worker.processes import terminate_all

        terminate_all(self.worker_procs.values(), timeout_s)
        for other in (self.service, self.replay, self.api):  # the API last: the others report to it
            if other is not None:
                terminate_all([other], 30.0)
