"""The worker directory: which sim-workers are alive (Zenoh liveliness), how loaded they are (their load
queryables), and the choice of a worker for a session request.

rank_workers is pure: from WorkerLoad answers it orders the workers a session may go to (least loaded first,
scenes already compiled before those that would compile on demand, workers whose ticks leave little of each
second after the others; full and draining workers are left out) or raises NoWorker saying why none fits.
Reservations counts the sessions being opened that a load answer may not hold yet, so that requests assigned at
the same moment (40 operators connecting at once) spread as if they had come one after another without waiting
for each other. WorkerDirectory is the thin Zenoh adapter around it.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import zenoh

from vrx.v1 import episode_pb2, worker_pb2
from vrx_schemas import keys
from vrx_sim.worker import protocol

log = logging.getLogger("vrx_session.assign")


# A worker whose ticks take more of each second than this (WorkerLoad.tick_busy_pct) goes after every worker with
# room to spare, whatever its session count: the sessions it hosts cost more than their number says (stacking
# costs twice a push's tick), or the machine it shares is busy, and one more session would start its ticks late.
SATURATED_BUSY_PCT = 80.0


class NoWorker(Exception):
    """No live worker can take the session; the message says what was found."""


def rank_workers(
    loads: Iterable[worker_pb2.WorkerLoad],
    robot: str,
    task: str,
    exclude: Iterable[str] = (),
    pending: Mapping[str, int] | None = None,
) -> list[str]:
    """Worker ids that can host a (robot, task) session, best first; `pending`: sessions each worker is taking
    that its load does not count yet (Reservations.pending)."""
    more = pending or {}
    scene = f"{robot}/{task}"
    skip = set(exclude)
    fits: list[tuple[bool, bool, float, float, int, str]] = []
    full = draining = 0
    seen = 0
    for ld in loads:
        if ld.worker_id in skip:
            continue
        seen += 1
        if ld.draining:
            draining += 1
            continue
        sessions = ld.sessions + more.get(ld.worker_id, 0)
        if ld.capacity and sessions >= ld.capacity:
            full += 1
            continue
        compiled = scene in ld.scenes
        saturated = ld.tick_busy_pct >= SATURATED_BUSY_PCT
        fill = sessions / max(ld.capacity, 1)
        fits.append((not compiled, saturated, fill, ld.tick_busy_pct, sessions, ld.worker_id))
    if not fits:
        if not seen:
            raise NoWorker("no sim-worker is running: start one (python -m vrx_sim.worker or vrobotix up)")
        raise NoWorker(f"no sim-worker can take a session: {full} full, {draining} draining of {seen}; try later")
    return [wid for *_rest, wid in sorted(fits)]


class Reservations:
    """Sessions being opened on each worker. A reservation counts against its worker until the loads a ranking
    uses were asked for after the worker answered the open: a load asked for before that may not hold it yet.
    Thread-safe; the clock is monotonic seconds."""

    KEEP_S = 60.0  # answered reservations older than this are forgotten (no load query waits that long)

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self._lock = threading.Lock()
        self._ids = itertools.count()
        self._taken: dict[int, tuple[str, float | None]] = {}  # id -> (worker, when it answered; None: not yet)

    def reserve(self, worker_id: str) -> int:
        with self._lock:
            rid = next(self._ids)
            self._taken[rid] = (worker_id, None)
            return rid

    def answered(self, rid: int) -> None:
        """The worker took the session: loads asked for from now on count it."""
        now = self.clock()
        with self._lock:
            worker_id, _ = self._taken[rid]
            self._taken[rid] = (worker_id, now)
            for old in [r for r, (_, at) in self._taken.items() if at is not None and at < now - self.KEEP_S]:
                del self._taken[old]

    def cancel(self, rid: int) -> None:
        """The worker refused the session (or never answered): it holds nothing."""
        with self._lock:
            self._taken.pop(rid, None)

    def pending(self, loads_asked_at: float) -> Counter[str]:
        """Per worker, the sessions that loads asked for at `loads_asked_at` may not count."""
        with self._lock:
            return Counter(w for w, at in self._taken.values() if at is None or at >= loads_asked_at)


class WorkerDirectory:
    """Live workers from liveliness tokens, loads and session open/close/probe over Zenoh (blocking calls: run
    them off an event loop)."""

    def __init__(self, session: zenoh.Session, timeout_s: float = 10.0) -> None:
        self.zenoh = session
        self.timeout_s = timeout_s
        self._live: set[str] = set()
        self._lock = threading.Lock()
        self._joined = threading.Condition(self._lock)
        self.on_lost: list[Callable[[str], None]] = []
        self.on_joined: list[Callable[[str], None]] = []
        self._sub: Any = None

    def start(self) -> None:
        self._sub = self.zenoh.liveliness().declare_subscriber(keys.ALL_WORKERS, self._on_token, history=True)

    def close(self) -> None:
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None

    def _on_token(self, sample: zenoh.Sample) -> None:
        try:
            wid = keys.worker_id_of(str(sample.key_expr))
        except ValueError:
            return
        gone = sample.kind == zenoh.SampleKind.DELETE
        with self._lock:
            if gone:
                self._live.discard(wid)
            else:
                self._live.add(wid)
                self._joined.notify_all()
        log.info("worker lost" if gone else "worker joined", extra={"worker_id": wid})
        for callback in self.on_lost if gone else self.on_joined:
            try:
                callback(wid)
            except Exception:
                log.exception("worker callback failed", extra={"worker_id": wid})

    def live(self) -> set[str]:
        with self._lock:
            return set(self._live)

    def is_live(self, worker_id: str) -> bool:
        with self._lock:
            return worker_id in self._live

    def wait_live(self, worker_id: str, timeout_s: float) -> bool:
        with self._joined:
            return self._joined.wait_for(lambda: worker_id in self._live, timeout_s)

    def loads(self) -> list[worker_pb2.WorkerLoad]:
        """The load of every live worker (one get on all load queryables; not consolidated, since workers answer
        on the query's own key and consolidation would keep one of them)."""
        live = self.live()
        out = []
        for reply in self.zenoh.get(
            keys.ALL_WORKER_LOADS, timeout=min(self.timeout_s, 2.0), consolidation=zenoh.ConsolidationMode.NONE
        ):
            if reply.ok is None:
                continue
            try:
                ld = worker_pb2.WorkerLoad.FromString(reply.ok.payload.to_bytes())
            except Exception:
                log.warning("malformed worker load ignored", extra={"key": str(reply.ok.key_expr)})
                continue
            if ld.worker_id in live:
                out.append(ld)
        return out

    def _query(self, selector: str, payload: bytes | None = None, timeout_s: float | None = None) -> Any:
        for reply in self.zenoh.get(selector, payload=payload, timeout=timeout_s or self.timeout_s):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
            if reply.err is not None:
                return None
        return None

    def open_session(self, worker_id: str, session_id: str, operator_id: str) -> episode_pb2.ControlReply:
        raw = self._query(protocol.session_selector(worker_id, "open", session_id, operator_id))
        if raw is None:
            return episode_pb2.ControlReply(ok=False, error=f"worker {worker_id} did not answer the open")
        return episode_pb2.ControlReply.FromString(raw)

    def close_session(self, worker_id: str, session_id: str) -> None:
        self._query(protocol.session_selector(worker_id, "close", session_id), timeout_s=3.0)

    def hosts(self, session_id: str) -> bool:
        """Whether some worker hosts session_id now: its control queryable answers (an empty request, which a
        worker refuses without side effects)."""
        return self._query(keys.session_control(session_id), b"", timeout_s=2.0) is not None

    def control(self, session_id: str, request: bytes, timeout_s: float) -> bytes | None:
        """Forward a serialized ControlRequest; the serialized ControlReply, or None if nobody answered."""
        return self._query(keys.session_control(session_id), request, timeout_s=timeout_s)  # type: ignore[no-any-return]
