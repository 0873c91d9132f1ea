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
