"""Launching the single-machine stack: the session service (in this process on its own event loop thread, or as
a process) and sim-worker processes connected to its embedded router. Used by `vrobotix up`, the load
benchmark through the gateway, and the tests."""

from __future__ import annotations

import asyncio
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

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
        loop = asyncio.new_event_loop()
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

    def __post_init__(self) -> None:
        self.data_dir = self.data_dir.resolve()
        self.service: subprocess.Popen[bytes] | None = None
        self.worker_procs: dict[str, subprocess.Popen[bytes]] = {}
        self.restarts = 0

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.zenoh_port}"

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    @property
    def logs(self) -> Path:
        return self.data_dir / "logs"

    def service_env(self) -> dict[str, str]:
        return {
            **os.environ,
            "VRX_SESSION_HOST": self.host,
            "VRX_SESSION_PORT": str(self.port),
            "VRX_SESSION_ZENOH_LISTEN": self.endpoint,
            "VRX_SESSION_DATA_DIR": str(self.data_dir / "session"),
        }

    def worker_ids(self) -> list[str]:
        return [f"up-{i}" for i in range(self.workers)]

    def _spawn_worker(self, worker_id: str) -> subprocess.Popen[bytes]:
        from vrx_sim.storage import default_store_url

        env = worker_env(
            self.endpoint,
            worker_id,
            self.data_dir / "workers" / worker_id,
            self.capacity,
            self.preload,
            VRX_SIM_STORE_URL=default_store_url(self.data_dir),
        )
        return spawn_worker(env, self.logs / f"{worker_id}.log")

    def start(self, timeout_s: float = 60.0) -> None:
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
        restarted = []
        for wid, proc in list(self.worker_procs.items()):
            if proc.poll() is not None:
                self.worker_procs[wid] = self._spawn_worker(wid)
                self.restarts += 1
                restarted.append(wid)
        return restarted

    def stop(self, timeout_s: float = 90.0) -> None:
        """Workers first (they drain and upload), then the service."""
        procs = list(self.worker_procs.values())
        for proc in procs:
            if proc.poll() is None:
                proc.terminate()
        for proc in procs:
            _wait_or_kill(proc, timeout_s)
        if self.service is not None:
            if self.service.poll() is None:
                self.service.terminate()
            _wait_or_kill(self.service, 30.0)


def _wait_or_kill(proc: subprocess.Popen[bytes], timeout_s: float) -> None:
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
