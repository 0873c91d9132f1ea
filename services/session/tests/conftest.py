"""Fixtures: the session service in this process (its own event loop thread, real embedded Zenoh router and
gateway), sim-workers in this process or as processes connected to that router, and operator tokens."""

from __future__ import annotations

import subprocess
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh

from vrx_session import eventloop
from vrx_session.app import App
from vrx_session.auth import LocalTokens
from vrx_session.settings import SessionSettings
from vrx_session.stack import ServiceThread, free_port, spawn_service, spawn_worker, worker_env
from vrx_sim.settings import SimWorkerSettings
from vrx_sim.worker.processes import terminate_all
from vrx_sim.worker.runtime import WorkerRuntime
from vrx_sim.worker.settings import WorkerSettings, ZenohSettings

WAIT_S = 30.0  # generous: the test machine is shared


def session_settings(tmp_path: Path, **kw: object) -> SessionSettings:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    return SessionSettings(  # type: ignore[call-arg]
        port=0, zenoh_listen=[endpoint], data_dir=tmp_path / "session", resume_wait_s=2.0, **kw
    )


@dataclass
class Service:
    thread: ServiceThread
    tokens: LocalTokens
    zenoh_endpoint: str

    @property
    def app(self) -> App:
        return self.thread.app

    @property
    def url(self) -> str:
        return self.thread.url

    @property
    def http(self) -> str:
        return self.thread.http


@pytest.fixture
def service(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[Service]:
    """The service on the default event loop, or on the one a test names (parametrize "service" indirectly)."""
    settings = session_settings(tmp_path, event_loop=getattr(request, "param", eventloop.DEFAULT))
    st = ServiceThread.start(settings)
    yield Service(st, LocalTokens(settings.tokens_path), settings.zenoh_listen[0])
    st.stop()


@dataclass
class InProcessWorker:
    runtime: WorkerRuntime
    zenoh: zenoh.Session

    def close(self) -> None:
        self.runtime.close()
        self.zenoh.close()  # type: ignore[no-untyped-call]


@pytest.fixture
def make_worker(tmp_path: Path) -> Iterator[Callable[..., InProcessWorker]]:
    made: list[InProcessWorker] = []

    def make(endpoint: str, worker_id: str, capacity: int = 4) -> InProcessWorker:
        zs = zenoh.open(ZenohSettings(connect=[endpoint], listen=["tcp/127.0.0.1:0"]).config())
        runtime = WorkerRuntime(
            SimWorkerSettings(data_dir=tmp_path / worker_id),
            zs,
            worker_id,
            capacity=capacity,
            worker_settings=WorkerSettings(worker_id=worker_id, preload=["panda/push"]),  # type: ignore[call-arg]
        )
        runtime.start()
        w = InProcessWorker(runtime, zs)
        made.append(w)
        return w

    yield make
    for w in made:
        w.close()


@dataclass
class Processes:
    """Child processes of a test, terminated (then killed) at its end."""

    procs: list[subprocess.Popen[bytes]] = field(default_factory=list)

    def worker(self, endpoint: str, worker_id: str, data_dir: Path, capacity: int = 4) -> subprocess.Popen[bytes]:
        env = worker_env(endpoint, worker_id, data_dir, capacity, VRX_WORKER_DRAIN_TIMEOUT_S="2")
        return self.add(spawn_worker(env, data_dir / f"{worker_id}.log"))

    def service(self, env: dict[str, str], log_path: Path) -> subprocess.Popen[bytes]:
        return self.add(spawn_service(env, log_path))

    def add(self, proc: subprocess.Popen[bytes]) -> subprocess.Popen[bytes]:
        self.procs.append(proc)
        return proc


@pytest.fixture
def processes() -> Iterator[Processes]:
    p = Processes()
    yield p
    terminate_all(p.procs, 30.0)
