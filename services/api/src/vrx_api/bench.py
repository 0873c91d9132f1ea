"""``vrobotix bench api``: registration throughput, a filtered page of trajectories on a large table and the
dashboard's summary, each against its bare-SQL baseline measured in the same run.

The API runs as its own process (``python -m vrx_api``, as deployed) on a scratch PostgreSQL database. Phases:
1. ``registrations`` records POSTed to /api/v1/trajectories by ``clients`` threads with keep-alive
   connections (the sim-workers' path: auth, validation, QA, outbox row, commit);
2. the table is filled to ``rows`` with a bulk insert (SQLAlchemy core: setup, not measured) and analysed;
3. ``list_requests`` GETs of a 50-row page filtered by campaign and task, following next_cursor, against the
   same SELECT through bare psycopg; 4. ``dashboard_requests`` GETs of /api/v1/stats against its GROUP BY.
"""

from __future__ import annotations

import hashlib
import os
import random
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

import httpx
import numpy as np
import psycopg
import redis
import sqlalchemy as sa

from vrx_api.server import free_port
from vrx_api.testing import ADMIN_SECRET, SERVICE_SECRET, postgres_database, record
from vrx_schemas.db.models import Trajectory
from vrx_schemas.tasks import REPLAY_QUEUE
from vrx_sim.quantiles import percentile

PAGE = 50
TASKS = ("push", "place", "stack")
MODES = ("controller", "posture")

BENCH_BROKER = "redis://127.0.0.1:6379/15"  # a Redis database of the bench's own
GOALS = {"registrations_per_s": 200.0, "list_p99_ms": 50.0, "dashboard_p99_ms": 200.0}


@dataclass(frozen=True)
class ApiBenchResult:
    rows: int
    clients: int
    registrations: int
    registrations_per_s: float
    registration_p50_ms: float
    registration_p99_ms: float
    list_p50_ms: float
    list_p99_ms: float
    list_baseline_p50_ms: float
    list_baseline_p99_ms: float
    list_ratio_p99: float
    dashboard_p50_ms: float
    dashboard_p99_ms: float
    dashboard_baseline_p50_ms: float
    dashboard_baseline_p99_ms: float
    dashboard_ratio_p99: float
    goals_met: bool

    def to_json(self) -> dict[str, object]:
        return asdict(self)


def _ms(samples: list[float], q: float) -> float:
    return round(percentile(np.asarray(samples) * 1000.0, q), 3)


@contextmanager
def api_process(database_url: str, data_dir: Path, broker_url: str) -> Iterator[str]:
    """``python -m vrx_api`` on a free port, until the block ends; yields its base URL once it is ready."""
    port = free_port()
    env = os.environ | {
        "VRX_API_DATABASE_URL": database_url,
        "VRX_API_DATA_DIR": str(data_dir),
        "VRX_API_ADMIN_TOKEN": ADMIN_SECRET,
        "VRX_API_SERVICE_TOKEN": SERVICE_SECRET,
        "VRX_API_PORT": str(port),
        "VRX_API_LOG_LEVEL": "WARNING",
        "VRX_API_BROKER_URL": broker_url,
    }
    proc = subprocess.Popen([sys.executable, "-m", "vrx_api"], env=env, stderr=subprocess.PIPE, text=True)
    base_url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"the API exited during start-up: {proc.stderr.read() if proc.stderr else ''}")
            try:
                if httpx.get(f"{base_url}/readyz", timeout=1).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                raise TimeoutError("the API did not become ready within 60 s")
            time.sleep(0.1)
        yield base_url
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@contextmanager
def _drained(broker_url: str) -> Iterator[None]:
    try:
        yield
    finally:
        if broker_url == BENCH_BROKER:
            conn = redis.Redis.from_url(broker_url)
            conn.delete(REPLAY_QUEUE)
            conn.close()


def _register_all(base_url: str, registrations: int, clients: int, prefix: str = "bench") -> tuple[float, list[float]]:
    latencies: list[float] = []
    lock = threading.Lock()
    errors: list[str] = []

    def worker(k: int) -> None:
        mine: list[float] = []
        headers = {"Authorization": f"Bearer {SERVICE_SECRET}"}
        with httpx.Client(base_url=base_url, headers=headers, timeout=30) as client:
            for i in range(k, registrations, clients):
                body = record(f"{prefix}-{i:07d}", operator_id=f"op-{i % 20:02d}", campaign_id=f"cmp-{i % 5}")
                t0 = time.perf_counter()
                reply = client.post("/api/v1/trajectories", json=body)
                mine.append(time.perf_counter() - t0)
                if reply.status_code != 201:
                    errors.append(f"{reply.status_code}: {reply.text[:200]}")
        with lock:
            latencies.extend(mine)

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(clients)]
    start = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    elapsed = time.perf_counter() - start
    if errors:
        raise RuntimeError(f"{len(errors)} registrations failed, first: {errors[0]}")
    return registrations / elapsed, latencies


def fill(database_url: str, rows: int, seed: int = 0, batch: int = 10_000) -> None:
    """Bulk-inserts synthetic trajectories (20 operators, 5 campaigns, 3 tasks x 2 modes, 30 days)."""
    rng = random.Random(seed)
    engine = sa.create_engine(database_url, poolclass=sa.pool.NullPool)
    start = datetime.now(UTC) - timedelta(days=30)
    with engine.begin() as conn:
        done = 0
        while done < rows:
            chunk = []
            for i in range(done, min(rows, done + batch)):
                ok = rng.random() < 0.85
                ident = f"fill-{i:07d}"
                task = TASKS[i % 3]
                chunk.append({
                    "id": ident, "campaign_id": f"cmp-{i % 5}", "operator_id": f"op-{i % 20:02d}", "robot": "panda",
                    "task": task, "seed": i, "control_mode": MODES[(i // 3) % 2],
                    "status": "succeeded" if ok else "failed", "reason": "", "ticks": 1000,
                    "duration_s": rng.uniform(6, 25), "success": ok, "grasped": ok,
                    "sha256": hashlib.sha256(ident.encode()).hexdigest(), "size_bytes": 12_000_000,
                    "object_key": f"trajectories/cmp-{i % 5}/{task}/{ident}.mcap", "truncated": False,
                    "registered_at": start + timedelta(seconds=rng.uniform(0, 30 * 86400)),
                    "qa_auto": "passed", "qa_problems": [], "replay_state": "pending",
                })  # fmt: skip
            conn.execute(sa.insert(Trajectory), chunk)
            done += len(chunk)
        conn.execute(sa.text("ANALYZE trajectories"))
    engine.dispose()


def _timed(n: int, call: Callable[[int], Any]) -> list[float]:
    samples = []
    for i in range(n):
        t0 = time.perf_counter()
        call(i)
        samples.append(time.perf_counter() - t0)
    return samples


LIST_SQL = (
    "SELECT * FROM trajectories WHERE campaign_id = %s AND task = %s ORDER BY registered_at DESC, id DESC LIMIT %s"
)
STATS_SQL = (
    "SELECT task, control_mode, operator_id, count(*), sum(CASE WHEN success THEN 1 ELSE 0 END), "
    "avg(CASE WHEN success THEN duration_s END) FROM trajectories GROUP BY task, control_mode, operator_id "
    "ORDER BY task, control_mode, operator_id"
)


def run_api_bench(
    *,
    rows: int = 100_000,
    registrations: int = 1000,
    clients: int = 4,
    list_requests: int = 200,
    dashboard_requests: int = 30,
    broker_url: str = BENCH_BROKER,
) -> ApiBenchResult:
    """See the module docstring. `broker_url` receives the verification tasks of the registrations (nobody
    consumes them); on the default, the bench's own Redis database, its queue is deleted afterwards."""
    with (
        TemporaryDirectory(prefix="vrx-bench-api-") as tmp,
        postgres_database("vrx_bench_api") as url,
        _drained(broker_url),
        api_process(url, Path(tmp), broker_url) as base_url,
    ):
        _register_all(base_url, 20, clients, prefix="warmup")  # connections, caches
        per_s, reg_latencies = _register_all(base_url, registrations, clients)
        fill(url, max(0, rows - registrations))
        admin = {"Authorization": f"Bearer {ADMIN_SECRET}"}
        with httpx.Client(base_url=base_url, headers=admin, timeout=30) as client:
            cursor: list[str | None] = [None]

            def page(i: int) -> None:
                params: dict[str, Any] = {"campaign_id": f"cmp-{(i // 10) % 5}", "task": "place", "limit": PAGE}
                if cursor[0] and i % 10:
                    params["cursor"] = cursor[0]
                reply = client.get("/api/v1/trajectories", params=params)
                reply.raise_for_status()
                cursor[0] = reply.json()["next_cursor"]

            def dashboard(_: int) -> None:
                client.get("/api/v1/stats").raise_for_status()

            _timed(10, page)
            list_samples = _timed(list_requests, page)
            _timed(2, dashboard)
            dash_samples = _timed(dashboard_requests, dashboard)
        pg = url.replace("postgresql+psycopg://", "postgresql://")
        with psycopg.connect(pg) as conn:
            bare_list = _timed(
                list_requests, lambda i: conn.execute(LIST_SQL, (f"cmp-{i % 5}", "place", PAGE)).fetchall()
            )
            bare_stats = _timed(dashboard_requests, lambda i: conn.execute(STATS_SQL).fetchall())
    result = ApiBenchResult(
        rows=rows,
        clients=clients,
        registrations=registrations,
        registrations_per_s=round(per_s, 1),
        registration_p50_ms=_ms(reg_latencies, 50),
        registration_p99_ms=_ms(reg_latencies, 99),
        list_p50_ms=_ms(list_samples, 50),
        list_p99_ms=_ms(list_samples, 99),
        list_baseline_p50_ms=_ms(bare_list, 50),
        list_baseline_p99_ms=_ms(bare_list, 99),
        list_ratio_p99=round(_ms(list_samples, 99) / max(_ms(bare_list, 99), 1e-3), 2),
        dashboard_p50_ms=_ms(dash_samples, 50),
        dashboard_p99_ms=_ms(dash_samples, 99),
        dashboard_baseline_p50_ms=_ms(bare_stats, 50),
        dashboard_baseline_p99_ms=_ms(bare_stats, 99),
        dashboard_ratio_p99=round(_ms(dash_samples, 99) / max(_ms(bare_stats, 99), 1e-3), 2),
        goals_met=False,
    )
    met = (
        result.registrations_per_s >= GOALS["registrations_per_s"]
        and result.list_p99_ms <= GOALS["list_p99_ms"]
        and result.dashboard_p99_ms <= GOALS["dashboard_p99_ms"]
    )
    return ApiBenchResult(**{**asdict(result), "goals_met": met})
